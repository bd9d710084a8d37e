"""The monitor on the sample site: its sensors, its known motion, its one anomaly.

`quick_site` has four epochs (too few for a seasonal model of the pairs: fixed
limits judge them) and a year of hourly sensors (seasonal model with thermal lag
and level changes). Marker maps are made here from the ground-truth pair measures
with the markers step's target noise, so the test checks the monitor alone; the
slow test runs the whole chain on `processed_site`.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from fortezza.io import read_json
from fortezza.site import SiteFolder
from overlays.markers.io import EpochMarkers, PairEntry, write_epoch
from overlays.monitoring.pipeline import run

MARKER_NOISE_MM = 0.1
ROTATION_NOISE_DEG = 0.01


def monitor_with_truth_maps(src: SiteFolder, dst: Path, *, seed: int = 0) -> SiteFolder:
    """A copy of `src` without photos, whose markers/<epoch>.json are the true pair
    measures plus noise; monitored."""
    rng = np.random.default_rng(seed)
    dst.mkdir(parents=True)
    shutil.copy2(src.config_path, dst / "site.toml")
    shutil.copytree(src.sensors_dir, dst / "sensors")
    (dst / "ground_truth").mkdir()
    for name in ("epochs.json", "sensors.json", "scene.json"):
        if (src.ground_truth_dir / name).exists():
            shutil.copy2(src.ground_truth_dir / name, dst / "ground_truth" / name)
    pairs = read_json(src.ground_truth_dir / "pairs.json")
    (dst / "markers").mkdir()
    for i, (epoch, recs) in enumerate(sorted(pairs.items())):
        (dst / "photos" / epoch).mkdir(parents=True)
        out = []
        for r in recs:
            noisy = {
                k: float(r[k]) + (float(rng.normal(0, MARKER_NOISE_MM)) if i else 0.0)
                for k in ("opening_mm", "sliding_mm", "out_of_plane_mm", "delta_distance_mm")
            }
            rot = np.asarray(r["rotation_deg"], float) + (
                rng.normal(0, ROTATION_NOISE_DEG, 3) if i else 0.0
            )
            out.append(
                PairEntry(
                    id=r["id"],
                    crack=r["crack"],
                    markers=tuple(r["markers"]),
                    distance_mm=float(r["distance_mm"]),
                    distance_sigma_mm=MARKER_NOISE_MM,
                    delta_distance_sigma_mm=None,
                    displacement_sigma_mm=(MARKER_NOISE_MM,) * 3,
                    rotation_deg=(float(rot[0]), float(rot[1]), float(rot[2])),
                    rotation_sigma_deg=(ROTATION_NOISE_DEG,) * 3,
                    **noisy,
                )
            )
        rec = EpochMarkers(
            epoch=epoch, status="ok", reason=None, n_images=0, n_images_used=0, pairs=tuple(out)
        )
        write_epoch(SiteFolder(dst), rec)
    site = SiteFolder(dst)
    run(site, show_progress=False)
    return site


def _check(result: dict) -> None:
    assert result["pairs_flagged_at_anomaly"] == result["pairs"], result
    assert result["false_pair_alerts"] == 0, result.get("false_pair_alert_list")
    assert result["false_sensor_alerts"] == 0, result["sensors"]
    assert result["false_rate_alerts"] == 0, result["sensors"]
    # CM1 creeps (the sample's trend is 0.6–1.2 mm/year): a rate alert, rightly.
    assert all(row["rate_alert_correct"] for row in result["sensors"].values()), result["sensors"]
    creep = result["creep_scenario"]
    assert creep["alerts_before_creep"] == 0, creep
    assert creep["rate_alert_days_after_start"] is not None
    assert 0 <= creep["rate_alert_days_after_start"] <= 180, creep
    assert creep["true_limit_crossing"] is not None
    assert 0 <= creep["limit_alert_days_after_crossing"] <= 60, creep


def test_sample_site_alerts_match_the_ground_truth(quick_site, tmp_path):
    from sample_site.evaluate_monitoring import evaluate

    site = monitor_with_truth_maps(quick_site, tmp_path / "site")
    result = evaluate(site)
    _check(result)
    cm = result["sensors"]["CM1.opening"]
    assert cm["alerts"] == 1 and abs(cm["alert_time_error_h"]) <= 36
    assert cm["fitted_jump"] == pytest.approx(cm["true_jump"], rel=0.05)
    assert cm["baseline_rms"] < 0.05  # mm: the seasonal model follows the true daily motion
    assert result["thermal_lag_days"] == pytest.approx(result["true_thermal_tau_days"], abs=1.01)


@pytest.mark.slow
def test_processed_sample_site_alerts(processed_site):
    from sample_site.evaluate_monitoring import evaluate

    _check(evaluate(processed_site))
