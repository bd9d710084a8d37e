"""`fortezza monitor` on a synthetic site with known motion, and on bad input."""

from __future__ import annotations

import dataclasses
import datetime as dt
import shutil

import pytest

from fortezza.errors import UserError
from fortezza.io import read_json
from overlays.markers.io import epoch_path, read_epoch, write_epoch
from overlays.monitoring.pipeline import MonitorConfig, run
from overlays.monitoring.store import open_store
from tests.overlays.monitoring.synthetic import make_site


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A year of monthly epochs, 3-hourly sensors, a 2.5 mm level change; monitored once."""
    root = tmp_path_factory.mktemp("synthetic") / "site"
    site, truth = make_site(root)
    result = run(site, show_progress=False)
    return site, truth, result


def test_alerts_flag_the_anomaly_and_nothing_else(synthetic):
    site, truth, result = synthetic
    with open_store(site) as store:
        alerts = store.alerts()
        by_subject = {(a.kind, a.subject_id, a.quantity, a.method): a for a in alerts}
        assert len(alerts) == len(by_subject) == 6, [a.message for a in alerts]
        for pid in ("27-20", "3-4"):
            a = by_subject[("pair", pid, "opening_mm", "seasonal")]
            assert a.time.date().isoformat() == truth.anomaly_epoch
            assert "level change" in a.message and "beyond the alert limit 1 mm" in a.message
            assert a.residual == pytest.approx(2.5, abs=0.3)
            # The 0.8 mm/year creep is an alert of its own, once a rate is known.
            r = by_subject[("pair", pid, "opening_mm", "rate")]
            assert r.time > a.time and r.finding("rate").measure == pytest.approx(0.8, abs=0.25)
        cm = by_subject[("sensor", "CM1", "opening", "seasonal")]
        assert abs((cm.time - truth.step_time).total_seconds()) <= 1.5 * 86400
        cm_rate = by_subject[("sensor", "CM1", "opening", "rate")]
        assert cm_rate.time < cm.time  # the creep, seen before the jump
        # After the change: beyond the opening limit and creeping, so still in
        # alert; the crack rolls up its pairs.
        assert store.status("pair", "27-20") == "alert"
        assert store.status("crack", "C1") == "alert"
        assert store.status("crack", "C2") == "normal"
        # The seasonal model found the thermal coefficient and creep of the truth.
    report = read_json(site.report_path("monitor"))
    model = report["models"]["series"]["sensor/CM1/opening"]["model"]
    assert model["coef"]["per_degc"] == pytest.approx(-truth.k_mm_per_degc, rel=0.1)
    assert model["coef"]["trend_per_year"] == pytest.approx(truth.trend_mm_per_year, rel=0.1)
    assert report["models"]["thermal_lag_days"] == pytest.approx(3.0, abs=1.01)
    assert report["n_alerts"] == 6 and report["status"]["crack"]["C1"] == "alert"
    assert report["counts"]["epochs"] == 12 and set(report["seconds"]) >= {"read", "load", "assess"}


def test_rerun_is_idempotent_and_new_epochs_append(synthetic, tmp_path):
    site0, truth, _ = synthetic
    root = tmp_path / "site"
    shutil.copytree(site0.root, root)
    from fortezza.site import SiteFolder

    site = SiteFolder(root)
    assert run(site, show_progress=False).skipped  # a copied site keeps its fingerprints
    again = run(site, force=True, show_progress=False)
    assert again.counts["new_measurements"] == 0
    n0 = again.counts["measurements"]
    # A new epoch arrives: only its values are added.
    last = read_epoch(epoch_path(site, truth.epochs[-1]))
    new_day = (dt.date.fromisoformat(truth.epochs[-1]) + dt.timedelta(days=30)).isoformat()
    write_epoch(site, dataclasses.replace(last, epoch=new_day))
    third = run(site, show_progress=False)
    assert not third.skipped
    with open_store(site) as store:
        assert store.epochs()[-1] == new_day and len(store.epochs()) == 13
        assert len(store.series("pair", "27-20", "opening_mm")) == 13
    # 2 pairs × 9 series + 4 markers × 3 coordinates = 30 new values
    assert third.counts["measurements"] - n0 == 30


def test_malformed_csv_stops_with_file_and_line_and_keeps_the_store(tmp_path):
    site, _ = make_site(
        tmp_path / "site", n_epochs=4, anomaly_index=None, sensor_hours=12, with_cracks=False
    )
    root = site.root
    run(site, show_progress=False)
    with open_store(site) as store:
        before = store.counts()
    with open(root / "sensors" / "CM1.csv", "a", encoding="utf-8") as f:
        f.write("2026-02-30T00:00:00Z,123\n")
    with pytest.raises(
        UserError, match=r"CM1\.csv:\d+: '2026-02-30T00:00:00Z' is not an ISO 8601 time"
    ):
        run(site, show_progress=False)
    with open_store(site) as store:
        assert store.counts() == before
    lenient = run(site, config=MonitorConfig(strict=False), show_progress=False)
    assert lenient.counts["measurements"] == before["measurements"]
    assert any("CM1.csv" in w for w in read_json(site.report_path("monitor"))["warnings"])


def test_missing_and_unknown_csv_are_reported_not_fatal(tmp_path):
    site, _ = make_site(tmp_path / "site", n_epochs=4, anomaly_index=None, with_cracks=False)
    (site.sensors_dir / "CM1.csv").unlink()
    (site.sensors_dir / "XX9.csv").write_text("time,opening [mm]\n2025-01-01T00:00:00Z,1\n")
    result = run(site, show_progress=False)
    warnings = read_json(site.report_path("monitor"))["warnings"]
    assert any("sensor CM1" in w and "not found" in w for w in warnings)
    assert any("XX9.csv" in w and "unknown sensor" in w for w in warnings)
    with open_store(site) as store:
        assert store.series("sensor", "CM1", "opening") == []
        assert len(store.series("sensor", "TH1", "temperature")) > 100
    # Four epochs within a year: fixed limits judge the pairs.
    assert result.statuses["pair"]["27-20"] in ("normal", "watch")


def test_empty_site_gives_an_empty_store(tmp_path):
    root = tmp_path / "empty"
    root.mkdir()
    (root / "site.toml").write_text('[site]\nname = "Empty"\n')
    from fortezza.site import SiteFolder

    result = run(SiteFolder(root), show_progress=False)
    assert result.counts["measurements"] == 0 and result.n_alerts == 0
    assert read_json(SiteFolder(root).report_path("monitor"))["alerts"] == []


def test_the_same_pipeline_on_each_backend(store_url, tmp_path):
    site, truth = make_site(tmp_path / "site", n_epochs=12, sensor_hours=12, with_cracks=False)
    result = run(site, config=MonitorConfig(store_url=store_url), show_progress=False)
    assert result.store_url.split("://")[0] == store_url.split("://")[0]
    with open_store(store_url, site_key="Synthetic bastion") as store:
        pairs = [a for a in store.alerts() if a.kind == "pair" and a.method != "rate"]
        assert {a.time.date().isoformat() for a in pairs} == {truth.anomaly_epoch}
        assert not site.monitoring_db.exists()  # nothing written beside the site


def test_a_damaged_marker_map_is_skipped_with_a_warning(tmp_path):
    site, truth = make_site(
        tmp_path / "site", n_epochs=4, anomaly_index=None, with_sensors=False, with_cracks=False
    )
    (site.markers_dir / f"{truth.epochs[1]}.json").write_text('{"epoch": "2025-02-14", "pairs": [')
    result = run(site, show_progress=False)
    assert result.counts["epochs"] == 3
    warnings = read_json(site.report_path("monitor"))["warnings"]
    assert any(truth.epochs[1] in w and "not valid JSON" in w for w in warnings)
