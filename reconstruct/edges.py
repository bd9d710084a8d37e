"""Fitting the straight edges of a square marker to its pixels (for `detect.py`).

Each side of a marker is modelled, over a band of pixels around it, as a blurred
straight step edge

    I(p) = A + B · Φ((n·p − d) / σ)

(Φ the normal CDF, n the outward unit normal, d the line offset, σ the lens blur,
with the pixel's own area added as 1/12 px²), fitted by a small Levenberg–Marquardt
in undistorted pixel coordinates; corners are intersections of adjacent lines, with
their covariance. `detect.py` explains why (the size bias of OpenCV's corners).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtr

_SQRT2PI = np.sqrt(2.0 * np.pi)
_PIXEL_VAR = 1.0 / 12.0

CLIPPED_LINEAR = 0.975
"""Linear level (code 252 in sRGB) at or above which a white pixel counts as clipped:
an overexposed white reads 252–255 after JPEG."""

EDGE_OFFSET_FLOOR_PX = 0.045
"""σ added to every fitted edge's offset, × √(50 px / side) for sides under 50 px
(and σ = 2·floor / length to its angle):
the fit's own σ assumes independent pixel noise, but JPEG compression shifts a whole
edge coherently. On exact renders (JPEG q92) corners are off by 0.045 px RMS for
90 px markers, 0.05 px at 40 px, 0.06 px at 30 px, where the pixel-noise σ says
0.008–0.017 px."""


def undistort_px(pts: np.ndarray, K: np.ndarray | None, dist: np.ndarray | None) -> np.ndarray:
    if K is None or dist is None or not np.any(np.asarray(dist)):
        return pts
    u = cv2.undistortPoints(pts.reshape(-1, 1, 2).astype(np.float64), K, dist, P=K)
    return u.reshape(-1, 2)


def distort_px(pts: np.ndarray, K: np.ndarray | None, dist: np.ndarray | None) -> np.ndarray:
    if K is None or dist is None or not np.any(np.asarray(dist)):
        return pts
    Kinv = np.linalg.inv(K)
    h = np.c_[pts, np.ones(len(pts))] @ Kinv.T
    obj = np.c_[h[:, :2] / h[:, 2:], np.ones(len(pts))]
    p, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K, dist)
    return p.reshape(-1, 2)


def fit_edge_line(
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
        box_pts = distort_px(box_pts, K, dist)
        x0, y0 = np.floor(box_pts.min(0)).astype(int) - 1
        x1, y1 = np.ceil(box_pts.max(0)).astype(int) + 1
        if x0 < 0 or y0 < 0 or x1 >= w or y1 >= h:
            return "side touches the image border"
        ys, xs = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
        raw = np.c_[xs.ravel(), ys.ravel()].astype(np.float64)
        und = undistort_px(raw, K, dist)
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

        fun: Callable[[np.ndarray], np.ndarray]
        fjac: Callable[[np.ndarray], np.ndarray]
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
            r = small_lm(fun, fjac, x0_)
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


def small_lm(fun, jac, x0: np.ndarray, *, max_iter: int = 40) -> _Fit:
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


def intersect(l1: np.ndarray, l2: np.ndarray) -> np.ndarray:
    A = np.array([l1[:2], l2[:2]])
    return np.linalg.solve(A, np.array([l1[2], l2[2]]))


def corners_from_lines(q: np.ndarray) -> np.ndarray:
    """(8,) [θ0, d0, ..., θ3, d3] → (4, 2) corners; corner k = side k-1 ∩ side k."""
    L = [np.array([np.cos(q[2 * k]), np.sin(q[2 * k]), q[2 * k + 1]]) for k in range(4)]
    return np.array([intersect(L[(k - 1) % 4], L[k]) for k in range(4)])


def corner_blocks(cov8: np.ndarray) -> np.ndarray:
    """(4, 2, 2) covariance of each corner from the (8, 8) joint one."""
    return np.array([cov8[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] for k in range(4)])


def corners_cov(lines: list[np.ndarray], covs: list[np.ndarray]) -> np.ndarray:
    """(8, 8) covariance of the 4 corners from the 4 independent line fits."""
    q = np.concatenate([[np.arctan2(l_[1], l_[0]), l_[2]] for l_ in lines])
    base = corners_from_lines(q).ravel()
    J = np.empty((8, 8))
    for k in range(8):
        h = 1e-6 if k % 2 == 0 else 1e-4
        dq = np.zeros(8)
        dq[k] = h
        J[:, k] = (corners_from_lines(q + dq).ravel() - base) / h
    C = np.zeros((8, 8))
    for k in range(4):
        C[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = covs[k]
    return J @ C @ J.T
