"""ArUco detection with bias-free sub-pixel corners (shared by scale and monitoring).

OpenCV finds the markers and decodes their ids; its corner refinements are biased
(SUBPIX / CONTOUR / none return the square 0.4–2.4 % too small, APRILTAG shifts
every corner by +0.5 px). `refine="edges"` (the default) replaces them: each of the
four sides is fitted, directly on the pixels of a band around it, with the model of
a blurred straight step edge

    I(p) = A + B · Φ((n·p − d) / σ)

(Φ the normal CDF, n the outward unit normal, d the line offset, σ the blur), the
corner neighbourhoods excluded, and the corners are the intersections of adjacent
lines. A symmetric point-spread function (pixel area + lens blur) leaves the fitted
line exactly on the edge, whatever the marker's size in pixels, so the size bias is
gone. Intensities are linearised from sRGB first (`linearize=True`), because a tone
curve applied after the blur makes the edge profile asymmetric.

Pixel convention (hard, whole project): OpenCV's — the centre of the top-left pixel
is (0, 0). Corners are in ArUco order TL, TR, BR, BL of the black square's outer
boundary as seen facing the marker.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np
from scipy.special import ndtr

from fortezza.errors import UserError
from reconstruct.tone import MarkerPatches, linear_lut

logger = logging.getLogger(__name__)

Refine = Literal["edges", "subpix", "none"]

_SQRT2PI = np.sqrt(2.0 * np.pi)
_PIXEL_VAR = 1.0 / 12.0

CLIPPED_LINEAR = 0.975
"""Linear level (code 252 in sRGB) at or above which a white pixel counts as clipped:
an overexposed white reads 252–255 after JPEG."""
CLIPPED_FRACTION = 0.5
"""A marker is clipped when more than this fraction of one side's white pixels are.
A clipped white flattens the edge profile and moves the fitted line into the black
(on exact renders the square is 0.16–0.43 % small at 1.3× overexposure, 0.7–2.2 %
at 2.2×, for 120–40 px markers);
whites that only touch the clip level (gain 1.15) leave no bias."""

EDGE_OFFSET_FLOOR_PX = 0.045
"""σ added to every fitted edge's offset, × √(50 px / side) for sides under 50 px
(and σ = 2·floor / length to its angle):
the fit's own σ assumes independent pixel noise, but JPEG compression shifts a whole
edge coherently. On exact renders (JPEG q92) corners are off by 0.045 px RMS for
90 px markers, 0.05 px at 40 px, 0.06 px at 30 px, where the pixel-noise σ says
0.008–0.017 px."""


@dataclass(frozen=True, kw_only=True)
class MarkerDetection:
    """One detected square marker in one image."""

    id: int
    """Marker id in the dictionary."""
    corners_px: np.ndarray
    """(4, 2) float64, pixels, OpenCV convention (centre of top-left pixel = (0, 0)),
    ArUco order TL, TR, BR, BL."""
    corners_cov_px2: np.ndarray | None = None
    """(4, 2, 2) covariance of each corner, px², from the edge-line fits (None when
    the corners were not edge-refined)."""
    corners_cov8_px2: np.ndarray | None = None
    """(8, 8) joint covariance of the corners [x0, y0, x1, y1, ...], px²: corners that
    share a fitted side are correlated (a side's offset moves both)."""
    refined: bool = False
    """True when all four sides were edge-fitted; False means OpenCV's corners."""
    blur_px: float | None = None
    """Median fitted edge blur σ, pixels (large values flag a blurred photo)."""
    edge_rms: float | None = None
    """RMS residual of the edge fits relative to the edge contrast (0–1; a high
    value flags occlusion or a damaged marker)."""
    notes: tuple[str, ...] = field(default=())
    """Why a side could not be refined, if any."""
    corners0_px: np.ndarray | None = None
    """(4, 2) OpenCV's unrefined corners (the start of the edge fits)."""
    side_lines: np.ndarray | None = None
    """(4, 3) fitted side k (corner k → k+1) as n·p = d, n the outward unit normal,
    in undistorted pixels."""
    side_blur_px: np.ndarray | None = None
    """(4,) fitted lens blur σ of each side, pixels."""
    side_cov_d_px2: np.ndarray | None = None
    """(4,) variance of each side's offset at the centre of its fitted pixels, px²."""
    contrast: float = 0.0
    """Tone-curve contrast term the edges were fitted with (`reconstruct.tone`)."""
    clipped: float = 0.0
    """Largest fraction, over the four sides, of the white-side pixels that are
    clipped (overexposed); over CLIPPED_FRACTION the corners are corrected by the
    border width (`reconstruct.tone.correct_clipped`)."""
    clip_shift_px: float | None = None
    """Edge shift into the black measured on the border of a clipped marker and
    removed from its corners, pixels (None: not clipped, or too small to measure —
    then noted in `notes` and the corners are biased small)."""


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """`cv2.aruco.Dictionary` from its predefined name, e.g. "DICT_4X4_50"."""
    code = getattr(cv2.aruco, name, None)
    if not name.startswith("DICT_") or not isinstance(code, int):
        known = ", ".join(sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_")))
        raise UserError(f"unknown ArUco dictionary {name!r}; use one of: {known}")
    return cv2.aruco.getPredefinedDictionary(code)


def _marker_bits(dictionary: cv2.aruco.Dictionary) -> int:
    return int(dictionary.markerSize)


def _to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        if image.shape[2] == 4:
            return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim != 2:
        raise ValueError(f"detect_markers: expected (H, W) or (H, W, 3), got {image.shape}")
    return image


def _linear(gray: np.ndarray, contrast: float = 0.0) -> np.ndarray:
    """sRGB-encoded uint8 → linear light in [0, 1] (float32), after undoing a
    picture-style contrast term (`reconstruct.tone.linear_lut`)."""
    if isinstance(gray, MarkerPatches):
        return gray.mapped(linear_lut(contrast))
    if gray.dtype == np.uint8:
        return linear_lut(contrast)[gray]
    return gray.astype(np.float32)


def _detector(dictionary: cv2.aruco.Dictionary, refine: Refine) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = (
        cv2.aruco.CORNER_REFINE_SUBPIX if refine == "subpix" else cv2.aruco.CORNER_REFINE_NONE
    )
    return cv2.aruco.ArucoDetector(dictionary, params)


def detect_markers(
    image: np.ndarray,
    dictionary: str,
    *,
    refine: Refine = "edges",
    camera_matrix: np.ndarray | None = None,
    dist_coeffs: np.ndarray | None = None,
    linearize: bool = True,
    edge_floor_px: float = EDGE_OFFSET_FLOOR_PX,
    contrast: float | Literal["estimate"] = 0.0,
) -> list[MarkerDetection]:
    """Detect ArUco markers; corners of the black square's outer boundary.

    image: (H, W) uint8 grey or (H, W, 3) BGR. dictionary: OpenCV predefined name.
    refine: "edges" (fitted edge lines, unbiased — default), "subpix" (OpenCV
    CORNER_REFINE_SUBPIX, biased small, kept as the study baseline) or "none".
    camera_matrix / dist_coeffs (OpenCV convention): when given, the edges are fitted
    as straight lines in undistorted pixel coordinates, so lens distortion does not
    bend them; the corners are returned in the original (distorted) image.
    linearize: treat uint8 intensities as sRGB and fit in linear light.
    contrast: the camera's tone-curve contrast term (`reconstruct.tone`): a number
    (0 = plain sRGB, e.g. one measured on a whole epoch by
    `reconstruct.tone.estimate_contrast`), or "estimate" to measure it on this
    image's well-resolved markers (kept at 0 when they cannot tell).
    edge_floor_px: σ floor of each edge's offset in the corner covariance (JPEG
    errors; 0 for lossless images, to get the pixel-noise covariance alone).

    Several detections may share an id (a duplicated marker); callers decide.
    """
    d = aruco_dictionary(dictionary)
    gray = _to_gray(image)
    if gray.dtype != np.uint8:
        gray8 = cv2.normalize(gray, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    else:
        gray8 = gray
    corners, ids, _ = _detector(d, refine).detectMarkers(gray8)
    if ids is None:
        return []
    out: list[MarkerDetection] = []
    c0s = [np.asarray(c, dtype=np.float64).reshape(4, 2) for c in corners]
    if refine != "edges":
        return [
            MarkerDetection(id=int(i), corners_px=c0)
            for c0, i in zip(c0s, ids.ravel(), strict=True)
        ]
    out = [
        MarkerDetection(id=int(i), corners_px=c0, corners0_px=c0)
        for c0, i in zip(c0s, ids.ravel(), strict=True)
    ]
    if not linearize or gray.dtype != np.uint8:
        lin = gray.astype(np.float32) / (255.0 if gray.dtype == np.uint8 else 1.0)
        return refine_detections(lin, out, d, camera_matrix, dist_coeffs, edge_floor_px)
    if contrast == "estimate":
        from reconstruct.tone import estimate_contrast

        contrast = estimate_contrast(
            [(gray, out, camera_matrix, dist_coeffs)], d, edge_floor_px=edge_floor_px
        ).contrast
    lin = _linear(gray, float(contrast))
    out = refine_detections(lin, out, d, camera_matrix, dist_coeffs, edge_floor_px)
    return [replace(o, contrast=float(contrast)) for o in out]


def refine_detections(
    lin: np.ndarray,
    dets: list[MarkerDetection],
    dictionary: cv2.aruco.Dictionary,
    camera_matrix: np.ndarray | None,
    dist_coeffs: np.ndarray | None,
    edge_floor_px: float = EDGE_OFFSET_FLOOR_PX,
) -> list[MarkerDetection]:
    """Edge-refine detections again from OpenCV's corners (`corners0_px`), on an
    image already in linear light (float, 0–1), e.g. with another tone curve."""
    from reconstruct.tone import correct_clipped

    bits = _marker_bits(dictionary)
    out = []
    for det in dets:
        c0 = det.corners0_px if det.corners0_px is not None else det.corners_px
        r = _refine_edges(lin, det.id, c0, bits, camera_matrix, dist_coeffs, edge_floor_px)
        if r.refined and r.clipped > CLIPPED_FRACTION:
            r = correct_clipped(lin, r, dictionary, camera_matrix, dist_coeffs)
        out.append(r)
    return out


# --- edge-line refinement ----------------------------------------------------------


def _undistort(pts: np.ndarray, K: np.ndarray | None, dist: np.ndarray | None) -> np.ndarray:
    if K is None or dist is None or not np.any(np.asarray(dist)):
        return pts
    u = cv2.undistortPoints(pts.reshape(-1, 1, 2).astype(np.float64), K, dist, P=K)
    return u.reshape(-1, 2)


def _distort(pts: np.ndarray, K: np.ndarray | None, dist: np.ndarray | None) -> np.ndarray:
    if K is None or dist is None or not np.any(np.asarray(dist)):
        return pts
    Kinv = np.linalg.inv(K)
    h = np.c_[pts, np.ones(len(pts))] @ Kinv.T
    obj = np.c_[h[:, :2] / h[:, 2:], np.ones(len(pts))]
    p, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K, dist)
    return p.reshape(-1, 2)


def _fit_side(
    img: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    inside: np.ndarray,
    half_width_px: float,
    K: np.ndarray | None,
    dist: np.ndarray | None,
    fixed_blur: float | None = None,
    floor_px: float = EDGE_OFFSET_FLOOR_PX,
    intervals: list[tuple[float, float]] | None = None,
) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray, float] | str:
    """Fit one side's edge line. a, b: side end points (undistorted px); inside: a
    point on the dark side. Returns (line [nx, ny, d], cov(θ, d) 2×2, σ, rel. rms,
    centroid of the fitted pixels, fraction of its white-side pixels that are clipped)
    with n·p = d in undistorted pixel coordinates, or a reason string on failure.
    fixed_blur: hold the lens blur at this value (a side whose band is too narrow for
    blur, contrast and position to be told apart).
    intervals: fit only the pixels whose position along a→b (px from a) lies in one
    of these intervals, instead of the side less its corner margins."""
    h, w = img.shape
    L = float(np.linalg.norm(b - a))
    if L < 8:
        return "side shorter than 8 px"
    t = (b - a) / L
    n = np.array([t[1], -t[0]])
    if n @ (inside - a) > 0:
        n = -n
    margin = max(0.12 * L, half_width_px + 2.0)
    theta = float(np.arctan2(n[1], n[0]))
    dd = float(n @ a)
    params = None
    for it in range(2):
        # pixels of the band |n·p - d| < hw, margin away from the corners (distorted
        # image coordinates are sampled; their undistorted positions are fitted)
        hw = half_width_px + (1.0 if it == 0 else 0.0)
        nn = np.array([np.cos(theta), np.sin(theta)])
        if intervals is None:
            ends = np.array([a + t * margin, b - t * margin])
        else:
            ends = np.array(
                [a + t * min(i[0] for i in intervals), a + t * max(i[1] for i in intervals)]
            )
        box_pts = np.r_[ends + nn * (hw + 1), ends - nn * (hw + 1)]
        box_pts = _distort(box_pts, K, dist)
        x0, y0 = np.floor(box_pts.min(0)).astype(int) - 1
        x1, y1 = np.ceil(box_pts.max(0)).astype(int) + 1
        if x0 < 0 or y0 < 0 or x1 >= w or y1 >= h:
            return "side touches the image border"
        ys, xs = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
        raw = np.c_[xs.ravel(), ys.ravel()].astype(np.float64)
        und = _undistort(raw, K, dist)
        s_along = (und - a) @ t
        s_norm = und @ nn - dd
        if intervals is None:
            along = (s_along > margin) & (s_along < L - margin)
        else:
            along = np.zeros(len(s_along), bool)
            for s0, s1 in intervals:
                along |= (s_along > s0) & (s_along < s1)
        sel = (np.abs(s_norm) < hw) & along
        if sel.sum() < 12:
            return "too few edge pixels"
        xy = und[sel]
        val = img[ys.ravel()[sel], xs.ravel()[sel]].astype(np.float64)
        if params is None:
            lo, hi = np.percentile(val, 5), np.percentile(val, 95)
            params = np.array([theta, dd, lo, hi - lo, 0.6])
        else:
            params[0], params[1] = theta, dd
        p0 = xy.mean(0)  # centre the line offset for conditioning
        x0_ = params.copy()
        x0_[1] = params[1] - np.array([np.cos(theta), np.sin(theta)]) @ p0
        xc = xy - p0

        # q[4] is the lens blur; the pixel's own area adds 1/12 px² (box ⊗ Gaussian ≈
        # Gaussian), which also keeps a perfectly sharp synthetic edge well-posed.
        def resid(q, xc=xc, val=val):
            nq = np.array([np.cos(q[0]), np.sin(q[0])])
            sig = np.sqrt(q[4] ** 2 + _PIXEL_VAR)
            return q[2] + q[3] * ndtr((xc @ nq - q[1]) / sig) - val

        def jac(q, xc=xc):
            c, s_ = np.cos(q[0]), np.sin(q[0])
            sig = np.sqrt(q[4] ** 2 + _PIXEL_VAR)
            z = (xc[:, 0] * c + xc[:, 1] * s_ - q[1]) / sig
            g = q[3] * np.exp(-0.5 * z * z) / _SQRT2PI / sig
            J = np.empty((len(xc), 5))
            J[:, 0] = g * (-xc[:, 0] * s_ + xc[:, 1] * c)
            J[:, 1] = -g
            J[:, 2] = 1.0
            J[:, 3] = ndtr(z)
            J[:, 4] = -g * z * q[4] / sig
            return J

        if fixed_blur is not None:
            x0_[4] = fixed_blur
            w_prior = 1e3

            def resid_p(q, resid=resid, w_prior=w_prior):
                return np.r_[resid(q), w_prior * (q[4] - fixed_blur)]

            def jac_p(q, jac=jac, w_prior=w_prior):
                row = np.zeros((1, 5))
                row[0, 4] = w_prior
                return np.r_[jac(q), row]

            fun, fjac = resid_p, jac_p
        else:
            fun, fjac = resid, jac
        try:
            r = _small_lm(fun, fjac, x0_)
        except (ValueError, np.linalg.LinAlgError) as e:
            return f"edge fit failed ({e})"
        q = r.x
        q[4] = abs(q[4])
        if not q[4] < 6.0 or q[3] <= 0:
            return f"implausible edge (blur {q[4]:.2f} px, contrast {q[3]:.3f})"
        theta = float(q[0])
        nq = np.array([np.cos(theta), np.sin(theta)])
        dd = float(q[1] + nq @ p0)
        params = np.array([theta, dd, q[2], q[3], q[4]])
    # covariance of (θ, d_centred), then of (θ, d) at p0
    J = r.jac
    res_img = r.fun[: len(val)]
    dof = max(len(val) - (4 if fixed_blur is not None else 5), 1)
    s2 = float(res_img @ res_img) / dof
    try:
        cov = np.linalg.inv(J.T @ J)[:2, :2] * s2
    except np.linalg.LinAlgError:
        return "singular edge fit"
    # Floor: JPEG blocks and quantisation shift a whole edge together (errors that the
    # independent-pixel fit does not see); measured on exact JPEG renders, see
    # EDGE_OFFSET_FLOOR_PX. Offset and a matching tilt over the fitted length.
    used = max(L - 2 * margin, 1.0) if intervals is None else max(np.ptp(xy @ t), 1.0)
    floor = floor_px * max(1.0, np.sqrt(50.0 / L))  # shorter edges: fewer blocks
    cov = cov + np.diag([(2 * floor / used) ** 2, floor**2])
    # d = d_c + n(θ)·p0 → ∂d/∂θ = n'(θ)·p0
    Jd = np.array([[1.0, 0.0], [np.array([-np.sin(theta), np.cos(theta)]) @ p0, 1.0]])
    cov = Jd @ cov @ Jd.T
    rel_rms = float(np.sqrt(s2) / max(q[3], 1e-9))
    line = np.array([np.cos(theta), np.sin(theta), dd])
    white = val > q[2] + 0.5 * q[3]
    clipped = float(np.mean(val[white] >= CLIPPED_LINEAR)) if white.any() else 0.0
    return line, cov, float(q[4]), rel_rms, p0, clipped


@dataclass
class _Fit:
    x: np.ndarray
    fun: np.ndarray
    jac: np.ndarray


def _small_lm(fun, jac, x0: np.ndarray, *, max_iter: int = 40) -> _Fit:
    """Levenberg–Marquardt for a handful of parameters (Marquardt scaling); ~5× faster
    than scipy's general solver on these 5-parameter edge fits."""
    x = x0.astype(np.float64).copy()
    r = fun(x)
    cost = float(r @ r)
    J = jac(x)
    lam = 1e-3
    for _ in range(max_iter):
        H = J.T @ J
        g = J.T @ r
        D = np.maximum(np.diag(H), 1e-12)
        accepted = False
        for _ in range(12):
            step = -np.linalg.solve(H + lam * np.diag(D), g)
            r_new = fun(x + step)
            cost_new = float(r_new @ r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                accepted = True
                break
            lam *= 10
        if not accepted:
            break
        gain = cost - cost_new
        x, r, cost = x + step, r_new, cost_new
        lam = max(lam * 0.1, 1e-10)
        J = jac(x)
        if gain <= 1e-12 * max(cost, 1e-30) or np.max(np.abs(step)) < 1e-9:
            break
    return _Fit(x=x, fun=r, jac=J)


def _intersect(l1: np.ndarray, l2: np.ndarray) -> np.ndarray:
    A = np.array([l1[:2], l2[:2]])
    return np.linalg.solve(A, np.array([l1[2], l2[2]]))


def _corners_from_lines(q: np.ndarray) -> np.ndarray:
    """(8,) [θ0, d0, ..., θ3, d3] → (4, 2) corners; corner k = side k-1 ∩ side k."""
    L = [np.array([np.cos(q[2 * k]), np.sin(q[2 * k]), q[2 * k + 1]]) for k in range(4)]
    return np.array([_intersect(L[(k - 1) % 4], L[k]) for k in range(4)])


def _corners_cov(lines: list[np.ndarray], covs: list[np.ndarray]) -> np.ndarray:
    """(8, 8) covariance of the 4 corners from the 4 independent line fits."""
    q = np.concatenate([[np.arctan2(l_[1], l_[0]), l_[2]] for l_ in lines])
    base = _corners_from_lines(q).ravel()
    J = np.empty((8, 8))
    for k in range(8):
        h = 1e-6 if k % 2 == 0 else 1e-4
        dq = np.zeros(8)
        dq[k] = h
        J[:, k] = (_corners_from_lines(q + dq).ravel() - base) / h
    C = np.zeros((8, 8))
    for k in range(4):
        C[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = covs[k]
    return J @ C @ J.T


def _refine_edges(
    img: np.ndarray,
    marker_id: int,
    corners0: np.ndarray,
    bits: int,
    K: np.ndarray | None,
    dist: np.ndarray | None,
    floor_px: float = EDGE_OFFSET_FLOOR_PX,
) -> MarkerDetection:
    und0 = _undistort(corners0, K, dist)
    centre = und0.mean(0)
    side_px = float(np.mean(np.linalg.norm(und0 - np.roll(und0, -1, 0), axis=1)))
    cell_px = side_px / (bits + 2)
    # The band must stay clear of the next edge inside the marker (one cell in) and of
    # whatever lies outside the white margin; 0.4 cell, at most 4 px.
    hw = float(np.clip(0.4 * cell_px, 1.2, 4.0))
    fits: list = [
        _fit_side(img, und0[k], und0[(k + 1) % 4], centre, hw, K, dist, floor_px=floor_px)
        for k in range(4)
    ]
    # The lens blur is the same along the four sides of a small square: a side whose
    # fitted blur stands out (its band too narrow to separate blur from position, or
    # disturbed) is fitted again with the blur of the others.
    good = [f[2] for f in fits if not isinstance(f, str)]
    if len(good) >= 2:
        b_ref = float(np.median(good))
        for k, f in enumerate(fits):
            if isinstance(f, str) or abs(f[2] - b_ref) > 0.3 * b_ref + 0.1:
                fits[k] = _fit_side(
                    img,
                    und0[k],
                    und0[(k + 1) % 4],
                    centre,
                    hw,
                    K,
                    dist,
                    fixed_blur=b_ref,
                    floor_px=floor_px,
                )
    lines, covs, blurs, rmss, notes, var_d, clips = [], [], [], [], [], [], []
    for k, res in enumerate(fits):
        if isinstance(res, str):
            notes.append(f"side {k}: {res}")
            continue
        line, cov, blur, rms, p0, clipped = res
        clips.append(clipped)
        lines.append(line)
        covs.append(cov)
        blurs.append(blur)
        rmss.append(rms)
        jd = np.array([-(np.array([-line[1], line[0]]) @ p0), 1.0])
        var_d.append(float(jd @ cov @ jd))
    unrefined = MarkerDetection(
        id=marker_id, corners_px=corners0, corners0_px=corners0, refined=False, notes=()
    )
    if len(lines) < 4:
        logger.debug("marker %d: edge refinement skipped (%s)", marker_id, "; ".join(notes))
        return replace(unrefined, notes=tuple(notes))
    # corner k is the intersection of side k-1 (from corner k-1 to k) and side k
    und = np.array([_intersect(lines[(k - 1) % 4], lines[k]) for k in range(4)])
    if np.max(np.linalg.norm(und - und0, axis=1)) > max(2.0, 0.3 * cell_px):
        notes.append("fitted corners far from the detected ones")
        return replace(unrefined, notes=tuple(notes))
    cov8 = _corners_cov(lines, covs)
    ccov = np.array([cov8[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] for k in range(4)])
    corners = _distort(und, K, dist)
    return MarkerDetection(
        id=marker_id,
        corners_px=corners,
        corners_cov_px2=ccov,
        corners_cov8_px2=cov8,
        refined=True,
        blur_px=float(np.median(blurs)),
        edge_rms=float(max(rmss)),
        corners0_px=corners0,
        side_lines=np.array(lines),
        side_blur_px=np.array(blurs),
        side_cov_d_px2=np.array(var_d),
        clipped=float(max(clips)),
    )
