"""The closed loop: the planned reinspection, rendered by the sample-site renderer,
re-measured by the markers step (docs/missions.md)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from overlays.missions.acquisition import marker_corners, project
from overlays.missions.viewpoints import marker_poses
from sample_site.reinspect import OPENING_TOL_MM, WIDTH_TOL_PCT, plan


def test_a_planned_shot_sees_what_the_plan_says(processed_site):
    """One planned shot of an alerted pair, rendered: the detector finds the markers
    the plan framed, where the plan's camera model puts them (a few px: distortion)."""
    import cv2

    from reconstruct.detect import detect_markers
    from sample_site.camera import Shot, look_at
    from sample_site.generate import build_scene, render_photo

    site = processed_site
    cfg = site.load_config()
    pair_shots, _ = plan(site, crack=False)
    assert pair_shots and {v.kind for v in pair_shots} == {"pair"}
    v = next(s for s in pair_shots if "6.5m,az+0" in s.id)
    model = build_scene("quick", 0)
    cam_id, intr = model.cameras[0]
    alert = len(model.layout.epochs) - 1
    shot = Shot(
        name="mission/x.JPG", epoch=alert, camera_id=cam_id, intrinsics=intr,
        T_site_camera=look_at(np.asarray(v.position), np.asarray(v.look_at)),
        time=model.layout.epochs[alert].start, group="d6.5m", distance_m=v.standoff_m,
        blur_sigma_px=0.6, iso=100, seed=1,
    )  # fmt: skip
    rgb, _ = render_photo(model, shot, ideal=False)
    dets = {
        d.id: d
        for d in detect_markers(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), cfg.markers.dictionary)
    }
    pair = next(p for p in cfg.pairs if p.id == v.subject_id)
    assert set(pair.markers) <= set(dets)
    camera = next(c for c in cfg.cameras if c.id == cam_id)
    poses = marker_poses(site, cfg)
    size = {m.id: m.size_m for m in cfg.markers.list}
    for m in pair.markers:
        planned = project(
            marker_corners(poses[m], size[m]), np.asarray(v.position), np.asarray(v.look_at), camera
        )
        seen = np.asarray(dets[m].corners_px)
        assert np.linalg.norm(planned.mean(0) - seen.mean(0)) < 15.0  # px, of 2074


@pytest.mark.slow
def test_the_planned_reinspection_re_measures_the_alerted_pair(processed_site, tmp_path):
    from fortezza.site import SiteFolder
    from sample_site.reinspect import run_loop

    root = tmp_path / "site"
    shutil.copytree(processed_site.root, root)
    report = run_loop(SiteFolder(root), crack=True)
    planned = [r for r in report["opening"] if r["photos"] == "planned reinspection"]
    assert {r["pair"] for r in planned} == set(report["pairs"])
    for r in planned:
        assert abs(r["opening_error_mm"]) <= OPENING_TOL_MM, r
    # the hairline crack's width: its widest segment, in every planned shot
    assert report["crack"]
    for photo in {r["photo"] for r in report["crack"]}:
        rows = [r for r in report["crack"] if r["photo"] == photo]
        widest = max(rows, key=lambda r: r["width_mm"])
        assert abs(widest["error_pct"]) <= WIDTH_TOL_PCT, widest
