"""The markers step on real photos: OpenCV's ChArUco tutorial board (DICT_6X6_250,
0.02 m markers, four webcam photos 640×480), calibrated by `fortezza calibrate` on
the same photos, and uncalibrated (a nominal focal length only, self-calibrated in
the marker adjustment). Every marker seen in two or more photos must be mapped, and
the mapped board must have its printed geometry (0.04 m squares)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from fortezza.config import Camera, Marker, Markers, Site, SiteConfig, save_config
from fortezza.site import SiteFolder
from overlays.markers.calibrate import BoardConfig, calibrate_charuco, save_calibration
from overlays.markers.io import load_epoch
from overlays.markers.pipeline import run
from reconstruct.detect import detect_markers
from tests.conftest import shared_data

EPOCH = "2026-02-01"


def _board_site(root: Path, camera: Camera) -> tuple[SiteFolder, dict[int, int]]:
    src = shared_data("aruco_tutorial")
    photos = sorted((src / "tutorials/aruco_calibration/images").glob("img_0*.jpg"))
    site = SiteFolder(root)
    (site.photos_dir / EPOCH).mkdir(parents=True)
    seen: dict[int, int] = {}
    import cv2

    for p in photos:
        shutil.copy(p, site.photos_dir / EPOCH / p.name)
        for d in detect_markers(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), "DICT_6X6_250"):
            seen[d.id] = seen.get(d.id, 0) + 1
    cfg = SiteConfig(
        site=Site(name="ChArUco tutorial board", reference_epoch=EPOCH),
        cameras=(camera,),
        markers=Markers(
            dictionary="DICT_6X6_250",
            list=tuple(Marker(id=i, size_m=0.02, stable=True) for i in sorted(seen)),
        ),
    )
    save_config(cfg, site.config_path)
    return site, seen


def _check(site: SiteFolder, seen: dict[int, int]) -> None:
    e = load_epoch(site, EPOCH)
    assert e.status == "ok", e.reason
    mapped = {m.id for m in e.markers}
    assert mapped == {i for i, n in seen.items() if n >= 2}, (sorted(seen), e.warnings)
    # the board's markers sit on a 0.04 m grid: neighbours 0.04 m apart (ids 0..16
    # in rows of 3 / 2 alternately: compare each pair of centres with the grid)
    c = {m.id: m.center_site_m for m in e.markers}
    d = np.array([np.linalg.norm(c[a] - c[b]) for a in c for b in c if a < b])
    near = d[d < 0.06]
    assert len(near) > 10 and np.all(np.abs(near - 0.04 * np.sqrt(2)) < 0.0015), near


def test_board_photos_calibrated(tmp_path: Path) -> None:
    src = shared_data("aruco_tutorial")
    photos = sorted((src / "tutorials/aruco_calibration/images").glob("img_0*.jpg"))
    cal, report = calibrate_charuco(
        photos, BoardConfig(), measure_response=False, show_progress=False
    )
    site, seen = _board_site(
        tmp_path / "site",
        Camera(id="webcam", width=640, height=480, calibration="calibration/webcam.json"),
    )
    (site.root / "calibration").mkdir()
    save_calibration(site.root / "calibration/webcam.json", cal, report)
    run(site, force=True, show_progress=False)
    _check(site, seen)


@pytest.mark.slow
def test_board_photos_uncalibrated(tmp_path: Path) -> None:
    # a nominal focal 5 % off the calibrated 466 px, no distortion
    site, seen = _board_site(
        tmp_path / "site",
        Camera(id="webcam", width=640, height=480, focal_length_mm=4.9, sensor_width_mm=6.4),
    )
    run(site, force=True, show_progress=False)
    _check(site, seen)
    e = load_epoch(site, EPOCH)
    assert any("self-calibrated on the markers" in w for w in e.warnings), e.warnings
