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
    cal, report = calibrate_charuco(
        photos, BoardConfig(), measure_response=False, show_progress=False
    )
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


def _render_board(out, response: str, *, seed: int = 0, n: int = 4) -> list:
    """ChArUco board photos drawn exactly (4× supersampled, area-averaged), blurred
    in linear light (Gaussian 0.9–1.6 px), with noise, through a camera response
    (tests/overlays/markers/world.RESPONSES) and JPEG q92."""
    from reconstruct.detect import aruco_dictionary
    from tests.overlays.markers.world import RESPONSES

    rng = np.random.default_rng(seed)
    cfg = BoardConfig()
    board = cv2.aruco.CharucoBoard(
        (cfg.squares_x, cfg.squares_y), cfg.square_m, cfg.marker_m, aruco_dictionary(cfg.dictionary)
    )
    ss, ppm, (W, H), f = 4, 4000, (960, 720), 850.0
    bw, bh = cfg.squares_x * cfg.square_m, cfg.squares_y * cfg.square_m
    pat = board.generateImage((int(bw * ppm), int(bh * ppm)), marginSize=0) / 255.0
    paths = []
    for k in range(n):
        R = cv2.Rodrigues(np.radians(rng.uniform(-35, 35, 3) * [1, 1, 0.3]))[0]
        t = np.array([0, 0, rng.uniform(0.45, 0.6)]) - R @ np.array([bw / 2, bh / 2, 0])
        Kss = np.array([[f * ss, 0, W * ss / 2 - 0.5], [0, f * ss, H * ss / 2 - 0.5], [0, 0, 1]])
        S = np.array([[1 / ppm, 0, 0.5 / ppm], [0, 1 / ppm, 0.5 / ppm], [0, 0, 1]])
        Hm = Kss @ np.c_[R[:, 0], R[:, 1], t] @ S
        big = np.full((H * ss, W * ss), 0.3, np.float32)
        cv2.warpPerspective(
            (0.04 + 0.81 * pat).astype(np.float32), Hm, (W * ss, H * ss), dst=big,
            flags=cv2.INTER_AREA, borderMode=cv2.BORDER_TRANSPARENT,
        )  # fmt: skip
        img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA) * rng.uniform(0.85, 1.05)
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.9, 1.6))
        img = img + rng.standard_normal(img.shape) * 0.004 * np.sqrt(0.3 + 1.4 * img.clip(0, 1))
        enc = np.clip(np.round(RESPONSES[response](img) * 255), 0, 255).astype(np.uint8)
        paths.append(out / f"board_{k}.jpg")
        cv2.imwrite(str(paths[-1]), enc, [cv2.IMWRITE_JPEG_QUALITY, 92])
    return paths


def test_response_measured_on_the_board(tmp_path) -> None:
    """Board photos in linear light (a RAW conversion): the board's black squares
    would look 0.4–0.8 px large per side through sRGB; the response measured on them
    is linear light and is written as a curve file site.toml's `response` reads."""
    from reconstruct.tone import linear_lut, parse_response

    photos = _render_board(tmp_path, "linear")
    cal, report = calibrate_charuco(photos, BoardConfig(), show_progress=False)
    rep = report["response"]
    assert rep["measured"] and rep["fits"], rep
    assert rep["srgb_edge_shift_px"] < -0.3
    assert abs(rep["gamma"] - 1.0) < 0.1 and abs(rep["edge_shift_px"]) < 0.02, rep
    from overlays.markers.calibrate import save_response_curve

    curve = save_response_curve(tmp_path / "cam.json", report)
    assert curve is not None and rep["curve_file"] == "cam.response.txt"
    lut = linear_lut(parse_response(str(curve)))
    assert abs(lut[128] - 128 / 255) < 0.03  # linear light, not sRGB's 0.22


def test_board_that_cannot_tell_the_response(caplog) -> None:
    """The real tutorial webcam sharpens: its black squares look small by ~0.16 px
    per side whatever the curve (the curves move them by 0.03 px at most), so the
    response is not measured from them, and the warning says so."""
    root = shared_data("aruco_tutorial", "tutorials", "aruco_calibration", "images")
    _, report = calibrate_charuco(sorted(root.glob("img_0*.jpg")), show_progress=False)
    assert not report["response"]["measured"]
    assert any("whatever the response" in r.message for r in caplog.records)
