"""The tone curve measured on the markers' borders (reconstruct.tone), on exact renders.

A picture-style contrast curve on top of sRGB makes blurred black squares look
small; `estimate_contrast` must find the curve from the border widths alone and
take the size bias away, leave plain sRGB alone, and still help for a curve that
is not in its family (a plain gamma).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from reconstruct.detect import aruco_dictionary, detect_markers, estimate_response
from reconstruct.edges import intersect
from reconstruct.tone import linear_lut
from tests.reconstruct.test_detect import (
    _size_ratio,
    pose_homography,
    render_markers,
    scene,
    true_corners,
)

DICT = "DICT_4X4_50"
SIDES_PX = (26, 30, 36, 44, 52, 64, 76, 92)


def _srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def _u8(s: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.clip(s, 0, 1) * 255), 0, 255).astype(np.uint8)


CURVES = {
    "srgb": lambda x: _u8(_srgb(x)),
    "srgb+contrast": lambda x: _u8((lambda s: s + 0.12 * s * (1 - s) * (2 * s - 1))(_srgb(x))),
    "gamma 2.0": lambda x: _u8(np.clip(x, 0, 1) ** 0.5),
}


def _views(encode, n: int = 3):
    f = 2000.0
    K = np.array([[f, 0, 319.5], [0, f, 209.5], [0, 0, 1]])
    ids = (3, 4, 7, 9, 20, 23, 26, 27)
    out = []
    for seed in range(n):
        rng = np.random.default_rng(seed)
        ms = []
        for k, side in enumerate(SIDES_PX):
            z = f * 0.1 / side
            cx, cy = 80 + (k % 4) * 150, 110 + (k // 4) * 200
            rv = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.4, 0.4), rng.uniform(-0.5, 0.5)])
            R = cv2.Rodrigues(rv)[0] @ np.diag([1.0, -1, -1])
            t = np.array([(cx - 320) * z / f, (cy - 210) * z / f, z])
            ms.append((ids[k], pose_homography(K, R, t, 0.1)))
        img = render_markers(
            (420, 640),
            ms,
            ss=6,
            blur_px=0.6,
            noise=0.006,
            seed=seed,
            jpeg_quality=92,
            encode=encode,
        )
        out.append((img, dict(ms)))
    return out


def _size_bias(views, response) -> float:
    """Mean relative size error of the markers under 40 px (where it matters)."""
    errs = []
    for img, truth in views:
        for d in detect_markers(img, DICT, response=response):
            tc = true_corners(truth[d.id])
            if d.refined and np.linalg.norm(tc[1] - tc[0]) < 40:
                errs.append(_size_ratio(d.corners_px, tc) - 1)
    return float(np.mean(errs))


@pytest.mark.parametrize("curve", list(CURVES))
def test_contrast_is_measured_and_removes_the_size_bias(curve: str) -> None:
    views = _views(CURVES[curve])
    dets = [(img, detect_markers(img, DICT), None, None) for img, _ in views]
    est = estimate_response(dets, aruco_dictionary(DICT), edge_floor_px=0.045)
    assert est.n_samples > 40
    before, after = _size_bias(views, 0.0), _size_bias(views, est.response)
    # the edge shift the curve may still leave is reported, and honest: what is left of
    # the size bias (markers of ~33 px) is an edge shift within it (measured: 0.0096 px
    # allowed; 0.001, 0.0006 and 0.011 px left)
    assert est.edge_shift_sigma_px is not None and est.edge_shift_sigma_px < 0.02, est
    assert abs(after) * 33 / 2 < 2.5 * est.edge_shift_sigma_px, (after, est)
    if curve == "srgb":
        # nothing to correct: c stays near 0 and the corners stay unbiased
        assert est.response.gamma is None and abs(est.response.contrast) < 0.1, est
        assert abs(after) < 3e-4, after
    elif curve == "srgb+contrast":
        assert est.response.gamma is None and abs(est.response.contrast - 0.12) < 0.08, est
        assert before < -5e-4  # the black square looks small with sRGB alone
        assert abs(after) < 0.25 * abs(before), (before, after)
    else:  # not in the family: much better all the same
        assert abs(after) < 0.4 * abs(before), (before, after)


def test_linear_lut() -> None:
    lut0, lut1 = linear_lut(0.0), linear_lut(0.1)
    assert lut0[0] == 0 and abs(lut0[255] - 1) < 1e-6 and abs(lut0[128] - 0.2159) < 1e-3
    assert np.all(np.diff(lut1) > 0) and lut1[0] == 0 and abs(lut1[255] - 1) < 1e-6
    # undoing extra contrast darkens the light greys and lightens the dark ones
    assert lut1[200] < lut0[200] and lut1[60] > lut0[60]


@pytest.mark.parametrize("gain", [1.3, 2.2])
def test_clipped_whites_are_corrected_by_the_border_width(gain: float) -> None:
    """An overexposed photo (the white 1.3× and 2.2× over the clip level): the plain
    edge fit makes the square small; the border-width correction takes it away, and a
    marker too small to measure its border is flagged, not silently biased."""
    plain_enc = CURVES["srgb"]
    sizes, plain_sizes = [], []
    for side in (44.0, 64.0, 120.0):
        for seed in range(3):
            H = scene(side, seed=seed, shape=(300, 360))
            img = render_markers(
                (300, 360),
                [(7, H)],
                seed=seed,
                jpeg_quality=92,
                encode=lambda x: plain_enc(x * gain),
            )
            (d,) = detect_markers(img, DICT)
            assert d.clipped > 0.5 and d.clip_shift_px is not None and d.clip_shift_px > 0.02
            tc = true_corners(H)
            sizes.append(_size_ratio(d.corners_px, tc) - 1)
            # the same marker without the correction: its uncorrected side lines
            lines = d.side_lines.copy()
            lines[:, 2] -= d.clip_shift_px
            plain = np.array([intersect(lines[(k - 1) % 4], lines[k]) for k in range(4)])
            plain_sizes.append(_size_ratio(plain, tc) - 1)
            # the correction's uncertainty is in the corners' covariance
            assert np.all(np.linalg.eigvalsh(d.corners_cov8_px2) > -1e-12)
    assert np.mean(plain_sizes) < -1.5e-3  # the square looks 0.15 %+ small
    assert abs(np.mean(sizes)) < 0.15 * abs(np.mean(plain_sizes)), (sizes, plain_sizes)
    assert np.max(np.abs(sizes)) < 1.5e-3
    # 28 px: cells of 4.7 px, too small for the border to be measured
    H = scene(28.0, seed=0, shape=(300, 360))
    img = render_markers(
        (300, 360), [(7, H)], jpeg_quality=92, encode=lambda x: plain_enc(x * gain)
    )
    (d,) = detect_markers(img, DICT)
    assert d.clipped > 0.5 and d.clip_shift_px is None
    assert any("clipped" in n for n in d.notes)


def test_whites_just_under_the_clip_are_left_alone() -> None:
    H = scene(64.0, seed=1, shape=(300, 360))
    img = render_markers(
        (300, 360), [(7, H)], jpeg_quality=92, encode=lambda x: CURVES["srgb"](x * 1.1)
    )
    (d,) = detect_markers(img, DICT)
    assert d.clipped < 0.5 and d.clip_shift_px is None
    assert abs(_size_ratio(d.corners_px, true_corners(H)) - 1) < 3e-4
