"""Widths measured on rendered close-ups against their truth; bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fortezza.errors import UserError
from overlays.cracks.measure import measure_photo
from overlays.cracks.pipeline import record
from overlays.cracks.reference import find_reference
from sample_site.evaluate_cracks import score_image


def _check_targets(rows, *, tol_3px=5.0, tol_1p5px=10.0) -> int:
    n = 0
    for r in rows:
        if r["width_px"] >= 3.0:
            assert abs(r["error_pct"]) <= tol_3px, r
            n += 1
        elif r["width_px"] >= 1.5:
            assert abs(r["error_pct"]) <= tol_1p5px, r
            n += 1
    return n


def test_fronto_closeup_widths_within_targets(closeup_2m, artifacts_dir) -> None:
    """f = 50 mm at 2 m (GSD 0.15 mm/px): 0.308 mm is ~2 px, 0.227 mm 1.5 px."""
    image, truth = closeup_2m
    m = measure_photo(image, marker_size_mm=40.0)
    assert m.gsd_mm_per_px == pytest.approx(truth["gsd_mm_per_px"], rel=0.005)
    assert m.floor_from == "resolved stations"
    rec = record(m, photo="x.jpg", epoch="", crack="H1", limit_mm=0.3, overlay=None)
    assert rec.max_width_mm == pytest.approx(1.0, rel=0.05)  # the 1 mm segment
    assert rec.exceeds_limit is True
    rows = score_image(image, truth, rec)
    assert _check_targets(rows) >= 6
    # The baseline, on the same photo, is much worse below 3 px.
    thin = [r for r in rows if 1.5 <= r["width_px"] < 3.0]
    assert max(abs(r["baseline_error_pct"]) for r in thin) > 2 * max(
        abs(r["error_pct"]) for r in thin
    )
    from overlays.cracks.measure import draw_overlay

    cv2.imwrite(str(artifacts_dir / "cracks_overlay_2m.png"), draw_overlay(image, m, limit_mm=0.3))


def test_oblique_closeup_is_rectified(closeup_2m_oblique) -> None:
    """35° oblique: the homography gives widths on the wall, not in the image."""
    image, truth = closeup_2m_oblique
    m = measure_photo(image, marker_size_mm=40.0)
    assert m.reference.obliquity_deg == pytest.approx(35.0, abs=4.0)
    rec = record(m, photo="x.jpg", epoch="", crack="H1", limit_mm=0.3, overlay=None)
    rows = score_image(image, truth, rec)
    assert _check_targets(rows) >= 5


def test_chessboard_reference(closeup_2m) -> None:
    image, truth = closeup_2m
    ref = find_reference(image, marker_size_mm=20.0, chessboard=True)
    true = np.array(truth["chessboard"]["inner_corners_px"])
    d = np.linalg.norm(ref.corners_px[:, None] - true[None], axis=2).min(axis=1)
    assert d.max() < 0.3  # sub-pixel
    m = measure_photo(image, marker_size_mm=20.0, chessboard=True)
    assert m.gsd_mm_per_px == pytest.approx(truth["gsd_mm_per_px"], rel=0.01)


# --- bad input: a clear message and no width ----------------------------------------


def test_no_marker(closeup_2m) -> None:
    image, truth = closeup_2m
    img = image.copy()
    c = np.array(truth["aruco"]["corners_px"])
    x0, y0 = (c.min(axis=0) - 20).astype(int)
    x1, y1 = (c.max(axis=0) + 20).astype(int)
    img[y0:y1, x0:x1] = np.median(img[y0:y1, x0:x1].reshape(-1, 3), axis=0)
    with pytest.raises(UserError, match="no DICT_4X4_50 marker"):
        measure_photo(img, marker_size_mm=40.0)


def test_marker_too_small(closeup_2m) -> None:
    image, _ = closeup_2m
    small = cv2.resize(image, None, fx=1 / 7, fy=1 / 7, interpolation=cv2.INTER_AREA)
    with pytest.raises(UserError, match=r"(only \d+ px wide|no DICT_4X4_50 marker)"):
        measure_photo(small, marker_size_mm=40.0)


def test_too_oblique(closeup_2m_oblique) -> None:
    image, _ = closeup_2m_oblique
    with pytest.raises(UserError, match="oblique"):
        find_reference(image, marker_size_mm=40.0, max_obliquity_deg=20.0)


def test_saturated(closeup_2m) -> None:
    image, _ = closeup_2m
    over = np.clip(image.astype(np.float32) * 3.0, 0, 255).astype(np.uint8)
    with pytest.raises(UserError, match="(saturated|no crack)"):
        measure_photo(over, marker_size_mm=40.0)


def test_no_crack(closeup_2m) -> None:
    image, truth = closeup_2m
    img = image.copy()
    cl = np.vstack([np.array(s["centerline_px"]) for s in truth["segments"]])
    x0, x1 = int(cl[:, 0].min() - 25), int(cl[:, 0].max() + 25)
    band = img[:, x0:x1].astype(np.float32)
    img[:, x0:x1] = cv2.GaussianBlur(
        np.median(band, axis=1, keepdims=True).repeat(x1 - x0, 1), (0, 0), 3
    )
    with pytest.raises(UserError, match="no crack found"):
        measure_photo(img, marker_size_mm=40.0)


def test_unreadable_photo() -> None:
    with pytest.raises(UserError, match="could not be read"):
        measure_photo(np.zeros((0, 0, 3), np.uint8), marker_size_mm=40.0)


def test_out_of_focus_is_refused(closeup_2m) -> None:
    """Defocus σ = 4 px (the marker's edges read 3.5 px, the sharp photo's 0.56):
    refused with the reason, no width."""
    image, _ = closeup_2m
    with pytest.raises(UserError, match="out of focus"):
        measure_photo(cv2.GaussianBlur(image, (0, 0), 4.0), marker_size_mm=40.0)
