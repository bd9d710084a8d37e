"""Close-ups are undistorted when their camera has a lens calibration, and say so when not."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from overlays.cracks.pipeline import undistort_closeup
from overlays.markers.calibrate import CameraCalibration, from_colmap


class _Resolver:
    def __init__(self, cal: CameraCalibration | str) -> None:
        self.cal = cal

    def resolve(self, path: Path, width: int, height: int) -> CameraCalibration | str:
        return self.cal


def _grid(w: int, h: int) -> np.ndarray:
    img = np.full((h, w, 3), 200, np.uint8)
    for x in range(20, w, 40):
        cv2.line(img, (x, 0), (x, h - 1), (30, 30, 30), 2)
    for y in range(20, h, 40):
        cv2.line(img, (0, y), (w - 1, y), (30, 30, 30), 2)
    return img


def test_distorted_closeup_is_straightened() -> None:
    w, h = 640, 480
    cal = from_colmap(
        "OPENCV", (600.0, 600.0, 320.0, 240.0, -0.25, 0.08, 0.001, -0.001), w, h, "test lens"
    )
    ideal = _grid(w, h)
    # The photo as the lens makes it: distorted pixel (u, v) sees the ideal point
    # that undistortPoints maps it to.
    uv = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 1, 2).astype(np.float64)
    und = cv2.undistortPoints(uv, cal.camera_matrix, cal.dist_coeffs, P=cal.camera_matrix).reshape(
        h, w, 2
    )
    photo = cv2.remap(
        ideal, und[..., 0].astype(np.float32), und[..., 1].astype(np.float32), cv2.INTER_LINEAR
    )
    out, done, note = undistort_closeup(photo, Path("x.jpg"), _Resolver(cal))  # type: ignore[arg-type]
    assert done and "test lens" in note
    inner = (slice(60, h - 60), slice(80, w - 80))
    before = np.abs(photo[inner].astype(int) - ideal[inner]).mean()
    after = np.abs(out[inner].astype(int) - ideal[inner]).mean()
    assert after < 0.3 * before, (before, after)


def test_no_calibration_is_reported() -> None:
    photo = _grid(64, 48)
    out, done, note = undistort_closeup(photo, Path("x.jpg"), _Resolver("unknown camera (x)"))  # type: ignore[arg-type]
    assert not done and out is photo and note.startswith("not undistorted: unknown camera")
    pin = from_colmap(
        "PINHOLE", (60.0, 60.0, 32.0, 24.0), 64, 48, "nominal focal of camera c (uncalibrated)"
    )
    out, done, note = undistort_closeup(photo, Path("x.jpg"), _Resolver(pin))  # type: ignore[arg-type]
    assert not done and "no lens calibration" in note
