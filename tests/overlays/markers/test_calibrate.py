"""ChArUco calibration on the real tutorial photos, against the shipped calibration."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from fortezza.errors import UserError
from overlays.markers.calibrate import (
    BoardConfig,
    calibrate_charuco,
    from_colmap,
    load_calibration,
    save_calibration,
)
from tests.conftest import shared_data


def test_calibration_matches_shipped_one(tmp_path) -> None:
    root = shared_data("aruco_tutorial")
    photos = sorted((root / "tutorials/aruco_calibration/images").glob("img_0*.jpg"))
    cal, report = calibrate_charuco(photos, BoardConfig(), show_progress=False)
    fs = cv2.FileStorage(str(root / "samples/tutorial_camera_charuco.yml"), cv2.FILE_STORAGE_READ)
    K_ref = fs.getNode("camera_matrix").mat()
    assert report["n_images"] == 4 and report["n_corners"] == 96
    assert cal.rms_px < 0.3
    # the shipped calibration (free k3, free aspect) is within 1.5 σ of ours
    sig_f = report["std_params"][1]
    assert abs(cal.camera_matrix[0, 0] - K_ref[0, 0]) < 1.5 * sig_f
    assert abs(cal.camera_matrix[0, 2] - K_ref[0, 2]) < 3 * report["std_params"][2] + 2
    save_calibration(tmp_path / "cal.json", cal, report)
    back = load_calibration(tmp_path / "cal.json")
    np.testing.assert_allclose(back.camera_matrix, cal.camera_matrix)
    # COLMAP params round-trip (+0.5 principal point)
    again = from_colmap("OPENCV", cal.colmap_params, cal.width, cal.height, "x")
    np.testing.assert_allclose(again.camera_matrix, cal.camera_matrix)
    half = cal.scaled_to(320, 240)
    assert half.camera_matrix[0, 0] == pytest.approx(cal.camera_matrix[0, 0] / 2)
    assert half.camera_matrix[0, 2] == pytest.approx((cal.camera_matrix[0, 2] + 0.5) / 2 - 0.5)


def test_calibration_bad_input(tmp_path) -> None:
    with pytest.raises(UserError, match="no such file"):
        calibrate_charuco(tmp_path / "nope", show_progress=False)
    (tmp_path / "a.jpg").write_bytes(b"x")
    with pytest.raises(UserError, match="only 0 photo"):
        calibrate_charuco(tmp_path, show_progress=False)
    with pytest.raises(UserError, match="not found"):
        load_calibration(tmp_path / "missing.json")


def test_cli_help_and_calibrate(tmp_path) -> None:
    from fortezza.cli import app

    runner = CliRunner()
    for cmd in ("markers", "calibrate"):
        r = runner.invoke(app, [cmd, "--help"])
        assert r.exit_code == 0 and "Example" in r.output
    root = shared_data("aruco_tutorial", "tutorials", "aruco_calibration", "images")
    out = tmp_path / "cal.json"
    r = runner.invoke(app, ["calibrate", str(root), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert load_calibration(out).width == 640
