"""`fortezza cracks SITE` on a small site folder; the CLI; the loader."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from fortezza.config import Camera, Crack, Marker, Markers, Site, SiteConfig, save_config
from fortezza.site import SiteFolder
from overlays.cracks.io import load_all
from overlays.cracks.pipeline import run


@pytest.fixture(scope="module")
def tiny_site(tmp_path_factory, closeup_2m):
    image, truth = closeup_2m
    root = tmp_path_factory.mktemp("cracksite")
    cfg = SiteConfig(
        site=Site(name="panel"),
        cameras=(Camera(id="a7r4", width=9504, height=6336),),
        markers=Markers(list=(Marker(id=40, size_m=0.04),)),
        cracks=(Crack(id="H1", kind="hairline", width_limit_mm=0.3),),
    )
    save_config(cfg, root / "site.toml")
    d = root / "closeups" / "2026-03-01"
    d.mkdir(parents=True)
    cv2.imwrite(str(d / "panel_2m.jpg"), image)
    blank = np.full_like(image, 128)
    cv2.imwrite(str(d / "no_marker.jpg"), blank)
    return SiteFolder(root), truth


def test_step_writes_records_and_skips_unchanged(tiny_site) -> None:
    site, truth = tiny_site
    res = run(site, show_progress=False)
    assert (res.n_photos, res.n_ok, res.n_failed) == (2, 1, 1)
    ok = json.loads((site.cracks_dir / "2026-03-01" / "panel_2m.json").read_text())
    assert ok["status"] == "ok" and ok["crack"] == "H1"
    assert ok["exceeds_limit"] is True  # the panel's crack has a 1 mm segment
    assert ok["max_width_mm"] == pytest.approx(1.0, rel=0.05)
    assert ok["gsd_mm_per_px"] == pytest.approx(truth["gsd_mm_per_px"], rel=0.01)
    assert (site.root / ok["overlay"]).is_file()
    bad = json.loads((site.cracks_dir / "2026-03-01" / "no_marker.json").read_text())
    assert bad["status"] == "failed" and "marker" in bad["reason"]
    assert bad["max_width_mm"] is None and bad["width_profile"] == []
    rep = site.read_report("cracks")
    assert rep["n_ok"] == 1 and "measure" in rep["seconds"]
    again = run(site, show_progress=False)
    assert again.n_skipped == 2
    recs = load_all(site)
    assert [r.status for r in recs] == ["failed", "ok"]
    assert recs[1].width_profile[0].width_mm > 0


def test_no_closeups(tmp_path) -> None:
    save_config(SiteConfig(site=Site(name="x")), tmp_path / "site.toml")
    res = run(SiteFolder(tmp_path), show_progress=False)
    assert res.n_photos == 0
    assert SiteFolder(tmp_path).read_report("cracks")["status"] == "no close-ups"


def test_cli(tiny_site, tmp_path, capsys) -> None:
    from fortezza.cli import main

    site, _ = tiny_site
    photo = site.closeups_dir / "2026-03-01" / "panel_2m.jpg"
    assert main(["cracks", "--help"]) == 0
    assert "marker-size-mm" in capsys.readouterr().out
    assert (
        main(["cracks", "measure", str(photo), "--marker-size-mm", "40", "--out", str(tmp_path)])
        == 0
    )
    assert (tmp_path / "panel_2m.json").is_file() and (tmp_path / "panel_2m.png").is_file()
    assert main(["cracks", "measure", str(photo)]) == 2
    assert "--marker-size-mm is required" in capsys.readouterr().err
    blank = site.closeups_dir / "2026-03-01" / "no_marker.jpg"
    assert main(["cracks", "measure", str(blank), "--marker-size-mm", "40"]) == 2
    assert "no DICT_4X4_50 marker" in capsys.readouterr().err


def test_sample_site_closeups(processed_site) -> None:
    """The quick sample site's close-ups (f = 50 mm, 0.8–2 m, one 30° oblique) after
    `fortezza process`, scored by `fortezza evaluate`'s cracks topic."""
    from sample_site.evaluate_cracks import evaluate

    res = evaluate(processed_site)
    assert res["n_images"] >= 4 and res["n_not_measured"] == 0
    assert res["worst_error_pct_ge_3px"] <= 5.0
    assert res["worst_error_pct_1p5_to_3px"] <= 10.0
    assert res["n_missed_ge_1p5px"] == 0
    assert res["oblique_worst_error_pct_ge_3px"] <= 5.0
    assert res["min_effective_distance_ratio"] >= 2.0
    assert res["baseline_worst_error_pct_1p5_to_3px"] > 2 * res["worst_error_pct_1p5_to_3px"]
    recs = load_all(processed_site)
    assert recs and all(r.status == "ok" and r.crack == "H1" for r in recs)
