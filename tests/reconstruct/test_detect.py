"""Marker detection: corners against an exact renderer (area coverage, blur, noise).

`render_marker` is the independent truth: a planar marker warped by an exact
homography, each pixel the average of ss×ss sub-samples of the ideal pattern (area
coverage), Gaussian blur in linear light, noise, sRGB encoding, optional JPEG.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fortezza.errors import UserError
from reconstruct.detect import MarkerDetection, aruco_dictionary, detect_markers

DICT = "DICT_4X4_50"


def srgb_encode(lin: np.ndarray) -> np.ndarray:
    lin = np.clip(lin, 0, 1)
    s = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    return np.clip(np.round(s * 255), 0, 255).astype(np.uint8)


def pose_homography(K: np.ndarray, R: np.ndarray, t: np.ndarray, size_m: float) -> np.ndarray:
    """H mapping marker-plane (u, v) ∈ [0,1]² (TL=(0,0), u right, v down) to pixels."""
    S = np.array([[size_m, 0, -size_m / 2], [0, -size_m, size_m / 2], [0, 0, 1.0]])
    return K @ np.c_[R[:, 0], R[:, 1], t] @ S


def look_at_R(cam_pos: np.ndarray, target: np.ndarray, up=(0, 1, 0)) -> np.ndarray:
    """R_cam_world for a camera at cam_pos looking at target (world y up)."""
    z = target - cam_pos
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x = -x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.array([x, y, z])


def render_markers(
    shape: tuple[int, int],
    markers: list[tuple[int, np.ndarray]],
    *,
    dictionary: str = DICT,
    blur_px: float = 0.6,
    noise: float = 0.005,
    ss: int = 8,
    margin: float = 0.3,
    background: float = 0.3,
    jpeg_quality: int | None = None,
    seed: int = 0,
    encode=None,
) -> np.ndarray:
    """Grey uint8 image of markers [(id, H)], H from `pose_homography`. encode:
    linear light → uint8 (default `srgb_encode`), e.g. a camera's tone curve."""
    d = aruco_dictionary(dictionary)
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    acc = np.zeros(shape)
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    pats = {}
    for mid, _ in markers:
        cells = d.markerSize + 2
        pats[mid] = cv2.aruco.generateImageMarker(d, mid, cells).astype(np.float64) / 255.0
    acc[:] = background * ss**2
    for mid, H in markers:
        # only the pixels of the marker's paper (with its white margin)
        q = (
            np.array(
                [
                    [-margin, -margin, 1],
                    [1 + margin, -margin, 1],
                    [1 + margin, 1 + margin, 1],
                    [-margin, 1 + margin, 1],
                ]
            )
            @ H.T
        )
        q = q[:, :2] / q[:, 2:]
        x0, y0 = np.clip(np.floor(q.min(0)).astype(int) - 2, 0, None)
        x1, y1 = np.minimum(np.ceil(q.max(0)).astype(int) + 2, [w - 1, h - 1])
        if x1 <= x0 or y1 <= y0:
            continue
        sx, sy = xs[y0 : y1 + 1, x0 : x1 + 1], ys[y0 : y1 + 1, x0 : x1 + 1]
        Hi = np.linalg.inv(H)
        pat = pats[mid]
        cells = pat.shape[0]
        part = np.zeros(sx.shape)
        for oy in offs:
            for ox in offs:
                X = Hi[0, 0] * (sx + ox) + Hi[0, 1] * (sy + oy) + Hi[0, 2]
                Y = Hi[1, 0] * (sx + ox) + Hi[1, 1] * (sy + oy) + Hi[1, 2]
                Z = Hi[2, 0] * (sx + ox) + Hi[2, 1] * (sy + oy) + Hi[2, 2]
                u, v = X / Z, Y / Z
                val = np.full(sx.shape, background)
                paper = (u > -margin) & (u < 1 + margin) & (v > -margin) & (v < 1 + margin)
                val[paper] = 0.85
                inside = (u >= 0) & (u < 1) & (v >= 0) & (v < 1)
                ci = np.clip((v[inside] * cells).astype(int), 0, cells - 1)
                cj = np.clip((u[inside] * cells).astype(int), 0, cells - 1)
                val[inside] = 0.03 + 0.82 * pat[ci, cj]
                part += val
        region = acc[y0 : y1 + 1, x0 : x1 + 1]
        covered = part != background * ss**2
        region[covered] = part[covered]
    lin = acc / ss**2
    if blur_px > 0:
        lin = cv2.GaussianBlur(lin, (0, 0), blur_px)
    rng = np.random.default_rng(seed)
    lin = lin + rng.normal(0, noise, lin.shape)
    img = (encode or srgb_encode)(lin)
    if jpeg_quality:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return img


def true_corners(H: np.ndarray) -> np.ndarray:
    uv = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    p = uv @ H.T
    return p[:, :2] / p[:, 2:]


def scene(side_px: float, *, tilt_deg: float = 20.0, shape=(260, 320), seed=0):
    """One marker of `side_px` pixels, tilted, at a random sub-pixel position."""
    rng = np.random.default_rng(seed)
    f = 2800.0
    K = np.array(
        [[f, 0, shape[1] / 2 - 0.5 + rng.uniform(-3, 3)], [0, f, shape[0] / 2 - 0.5], [0, 0, 1]]
    )
    size = 0.1
    dist = f * size / side_px
    a = np.deg2rad(tilt_deg)
    # marker z towards the camera, marker y up = image up
    R = cv2.Rodrigues(np.array([0.3 * a, a, rng.uniform(-0.3, 0.3)]))[0] @ np.diag([1.0, -1, -1])
    t = np.array([rng.uniform(-0.002, 0.002), rng.uniform(-0.002, 0.002), dist])
    return pose_homography(K, R, t, size)


def _size_ratio(c: np.ndarray, ref: np.ndarray) -> float:
    per = lambda q: np.linalg.norm(q - np.roll(q, -1, 0), axis=1).sum()  # noqa: E731
    return per(c) / per(ref)


@pytest.mark.parametrize("side_px", [30.0, 60.0, 150.0])
def test_edge_corners_are_unbiased(side_px: float) -> None:
    errs, sizes, sizes_sub = [], [], []
    for seed in range(3):
        H = scene(side_px, seed=seed)
        img = render_markers((260, 320), [(7, H)], seed=seed, jpeg_quality=92)
        truth = true_corners(H)
        det = detect_markers(img, DICT)
        assert [m.id for m in det] == [7]
        assert det[0].refined, det[0].notes
        errs.append(det[0].corners_px - truth)
        sizes.append(_size_ratio(det[0].corners_px, truth))
        sub = detect_markers(img, DICT, refine="subpix")[0]
        sizes_sub.append(_size_ratio(sub.corners_px, truth))
    e = np.array(errs).reshape(-1, 2)
    # no offset (pixel convention) and no size bias, a few hundredths of a pixel
    assert np.all(np.abs(e.mean(0)) < 0.03), e.mean(0)
    assert np.sqrt((e**2).mean()) < 0.06
    assert abs(np.mean(sizes) - 1) < 1.5e-3 * 60 / side_px
    # the study baseline (SUBPIX) is measurably small; we are much better
    assert abs(np.mean(sizes) - 1) < abs(np.mean(sizes_sub) - 1)


def test_covariance_matches_scatter() -> None:
    H = scene(60.0, seed=5)
    truth = true_corners(H)
    errs, sig = [], []
    for seed in range(8):
        img = render_markers((260, 320), [(3, H)], noise=0.02, seed=100 + seed)
        m = detect_markers(img, DICT, edge_floor_px=0.0)[0]
        errs.append(m.corners_px - truth)
        sig.append(np.sqrt(np.trace(m.corners_cov_px2, axis1=1, axis2=2) / 2))
    spread = np.sqrt(np.mean(np.square(errs)))
    # lossless render, no floor: the fit's σ is the corners' scatter
    assert 0.5 < spread / np.mean(sig) < 2.0
    # the default adds the JPEG floor (never below it)
    m = detect_markers(img, DICT)[0]
    assert np.all(np.sqrt(np.diagonal(m.corners_cov_px2, axis1=1, axis2=2)) > 0.045)


def test_distortion_aware_fit() -> None:
    H = scene(120.0, seed=2)
    img = render_markers((260, 320), [(1, H)], seed=2)
    K = np.array([[2800.0, 0, 159.5], [0, 2800.0, 129.5], [0, 0, 1]])
    zero = detect_markers(img, DICT, camera_matrix=K, dist_coeffs=np.zeros(5))[0]
    plain = detect_markers(img, DICT)[0]
    np.testing.assert_allclose(zero.corners_px, plain.corners_px, atol=1e-9)


def test_subpix_and_none_and_colour() -> None:
    H = scene(60.0, seed=1)
    img = render_markers((260, 320), [(2, H)], seed=1)
    bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    for refine in ("edges", "subpix", "none"):
        det = detect_markers(bgr, DICT, refine=refine)
        assert len(det) == 1 and isinstance(det[0], MarkerDetection)
        assert det[0].corners_px.shape == (4, 2)
        assert np.abs(det[0].corners_px - true_corners(H)).max() < 1.5


def test_unknown_dictionary_is_a_user_error() -> None:
    with pytest.raises(UserError, match="DICT_4X4_50"):
        detect_markers(np.zeros((10, 10), np.uint8), "DICT_NOPE")


def test_nothing_to_detect() -> None:
    assert detect_markers(np.full((100, 100), 128, np.uint8), DICT) == []


def test_real_photo_markers() -> None:
    from tests.conftest import shared_data

    root = shared_data("aruco_tutorial", "tutorials")
    n, n_refined, diffs = 0, 0, []
    for rel in (
        "aruco_detection/images/singlemarkersoriginal.jpg",
        "charuco_detection/images/choriginal.jpg",
    ):
        img = cv2.imread(str(root / rel))
        det = detect_markers(img, "DICT_6X6_250")
        sub = {m.id: m.corners_px for m in detect_markers(img, "DICT_6X6_250", refine="subpix")}
        n += len(det)
        n_refined += sum(m.refined for m in det)
        diffs += [np.abs(m.corners_px - sub[m.id]).max() for m in det if m.id in sub]
    assert n == 23 and n_refined == n
    # real JPEGs of printed markers: the refined corners stay near OpenCV's
    assert np.median(diffs) < 1.0


def test_blur_is_measured_and_occlusion_is_flagged() -> None:
    H = scene(120.0, seed=3)
    blurred = render_markers((260, 320), [(5, H)], blur_px=2.5, seed=3)
    m = detect_markers(blurred, DICT)[0]
    assert m.refined and abs(m.blur_px - 2.5) < 0.4  # what observe.py reports as blurred
    img = render_markers((260, 320), [(5, H)], seed=3)
    c = true_corners(H)
    # a dark stain over the middle of the top side's white margin
    mid = ((c[0] + c[1]) / 2).astype(int)
    occluded = img.copy()
    cv2.rectangle(occluded, tuple(mid - [12, 10]), tuple(mid + [12, 2]), 40, -1)
    det = detect_markers(occluded, DICT)
    # observe.py drops markers whose edges fit worse than EDGE_RMS_MAX (0.25)
    assert det == [] or not det[0].refined or det[0].edge_rms > 0.25
