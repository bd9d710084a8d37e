"""Marker-only map of one epoch, in the spirit of MarkerMapper (Muñoz-Salinas 2018).

1. Each marker observation gives a camera-from-marker pose by IPPE (both solutions
   of the planar ambiguity are kept).
2. Pose graph: starting from a gauge marker (a stable one, the most observed), the
   cameras and markers are chained breadth-first; each new pose is the candidate,
   over all observations and both IPPE solutions, that reprojects best into what is
   already known — which settles the ambiguity of small, far markers.
3. Bundle adjustment of the corner reprojections of all observations, each marker a
   rigid square of its declared size (the shape constraint is exact), weighted by the
   corners' covariance from the edge fits; scipy `least_squares` with a sparse
   Jacobian. Observations that do not fit (5 σ) are dropped and it is solved again.
4. Covariance of every pose: (1.6·σ0)²·(JᵀJ)⁻¹, σ0² the a-posteriori variance factor
   (SIGMA0_INFLATION).

Frames: the map frame is the gauge marker's frame (its pose is held fixed, which
removes the 6-DoF gauge freedom); `register.py` moves the map into the site frame.
Pose perturbations: markers `R = R0·exp([δ]×)` (δ in the marker's own frame),
translations in the map frame; cameras `R = exp([δ]×)·R0`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_array, issparse

from overlays.markers.calibrate import CameraCalibration
from overlays.markers.observe import ImageObservations
from reconstruct.refine import MarkerDetection

logger = logging.getLogger(__name__)

CORNER_SIGMA_FLOOR_PX = 0.01
"""Added (in quadrature) to every corner coordinate's σ, on top of the detector's
covariance (which already carries a floor for coherent edge errors, see
reconstruct.detect.EDGE_OFFSET_FLOOR_PX)."""
SELF_CALIBRATE_PRIOR = (0.05, 0.3, 0.3)
"""σ of the priors on (relative focal length, k1, k2) of an uncalibrated camera refined
inside the bundle adjustment: the EXIF focal length is good to a few %, and phone
and drone lenses have |k1|, |k2| ≲ 0.3 (normalised coordinates). A weak prior keeps
the adjustment well posed with few photos (the rest comes from the markers)."""

SIGMA0_INFLATION = 1.6
"""The covariance is (SIGMA0_INFLATION·σ0)²·(JᵀJ)⁻¹, σ0 the a-posteriori σ of unit
weight. Errors that a pose change absorbs (a marker's size, its tilt: JPEG shifts
whole edges) never show in the residuals, so σ0 understates them. Measured on exact
JPEG renders of the study geometry (5 seeds, docs/markers.md): the intervals hold
the truth 76 % of the time with σ0 alone, 91 % with 1.6·σ0."""
DEFAULT_CORNER_SIGMA_PX = 0.3
"""σ of corners that carry no covariance (not edge-refined)."""
LSQ_TOL = 1e-10
"""ftol, xtol and gtol of the adjustments' `least_squares`: run to the minimum, the
covariance is taken there."""
LSMR_TOL = 1e-12
"""atol and btol of the sparse trust-region steps (`lsmr`): near-exact steps converge
in ~20 evaluations on the quick site's epochs, scipy's default 1e-6 in ~200
(docs/bench/refactor.md)."""
LSQ_MAX_NFEV = 200
"""Evaluation budget of one adjustment; hitting it is warned."""
DENSE_MAX_PARAMS = 60
"""Adjustments of at most this many parameters (the per-distance sub-maps of one pair)
are solved with a dense Jacobian and exact trust-region steps: for them the sparse
machinery costs more than it saves (docs/bench/refactor.md)."""


def square_corners(size_m: float) -> np.ndarray:
    """(4, 3) corners in the marker frame, ArUco order TL, TR, BR, BL."""
    h = size_m / 2
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)


def rodrigues(v: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors → (N, 3, 3) rotation matrices."""
    v = np.atleast_2d(v)
    th = np.linalg.norm(v, axis=1)
    small = th < 1e-12
    k = v / np.where(small, 1.0, th)[:, None]
    K = np.zeros((len(v), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    R = np.eye(3)[None] + s * K + (1 - c) * (K @ K)
    R[small] = np.eye(3)
    return R


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def project(X_cam: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points → (..., 2) pixels (OpenCV model k1 k2 p1 p2 k3)."""
    x = X_cam[..., 0] / X_cam[..., 2]
    y = X_cam[..., 1] / X_cam[..., 2]
    k1, k2, p1, p2, k3 = (dist[..., i] for i in range(5))
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    u = K[..., 0, 0] * xd + K[..., 0, 1] * yd + K[..., 0, 2]
    v = K[..., 1, 1] * yd + K[..., 1, 2]
    return np.stack([u, v], axis=-1)


@dataclass(kw_only=True)
class MarkerMap:
    """Result of the bundle adjustment of one epoch (map frame = gauge marker)."""

    gauge_id: int
    T_map_marker: dict[int, np.ndarray]
    """4×4 per marker id."""
    T_cam_map: dict[str, np.ndarray]
    """4×4 per image name."""
    cov: np.ndarray
    """Joint covariance of the marker perturbations, (6M, 6M), order `cov_ids`,
    per marker [δrot (rad, marker frame), t (m, map frame)]; the gauge marker's
    block is zero."""
    cov_ids: list[int]
    sigma0: float
    """A-posteriori σ of unit weight (1 when the corner covariances are honest)."""
    reproj_px: dict[int, float]
    """RMS corner reprojection error per marker, pixels."""
    n_images: dict[int, int]
    """Images in which each marker was used."""
    depth_m: dict[tuple[str, int], float]
    """Camera-to-marker distance per (image, marker) used, metres."""
    dropped: list[str] = field(default_factory=list)
    """Observations dropped as outliers, as messages."""
    self_calibration: dict[str, CameraCalibration] = field(default_factory=dict)
    """Per image name, the intrinsics refined in the adjustment (focal length, k1, k2)
    where its camera had no calibration (`SELF_CALIBRATE`); empty otherwise."""
    self_calibration_sigma: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    """Per camera source, σ of (relative focal, k1, k2) of the refined intrinsics."""

    def marker_cov(self, ids: list[int]) -> np.ndarray:
        idx = np.concatenate([np.arange(6) + 6 * self.cov_ids.index(i) for i in ids])
        return self.cov[np.ix_(idx, idx)]


@dataclass
class _Obs:
    cam: int
    marker: int
    corners: np.ndarray  # (4, 2)
    W: np.ndarray  # (8, 8) whitening: r = W (proj - obs).ravel()
    area_px: float


def _whitening(d: MarkerDetection) -> np.ndarray:
    """(8, 8) W with WᵀW = Σ⁻¹ over the 8 corner coordinates, so W·r has unit
    covariance. Uses the joint covariance of the edge fits (corners sharing a side
    are correlated), plus the floor."""
    if d.corners_cov8_px2 is not None:
        cov = d.corners_cov8_px2.copy()
    elif d.corners_cov_px2 is not None:
        cov = np.zeros((8, 8))
        for k in range(4):
            cov[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = d.corners_cov_px2[k]
    else:
        cov = np.eye(8) * DEFAULT_CORNER_SIGMA_PX**2
    cov = cov + np.eye(8) * CORNER_SIGMA_FLOOR_PX**2
    L = np.linalg.cholesky(np.linalg.inv(cov))
    return L.T


def _ippe(corners: np.ndarray, size_m: float, calib: CameraCalibration) -> list[np.ndarray]:
    ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        square_corners(size_m),
        corners.astype(np.float64),
        calib.camera_matrix,
        calib.dist_coeffs,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    if not ok:
        return []
    return [make_T(cv2.Rodrigues(r)[0], t.ravel()) for r, t in zip(rvecs, tvecs, strict=True)]


def _reproj(T_cam_marker: np.ndarray, ob: _Obs, size: float, calib: CameraCalibration) -> float:
    P = square_corners(size) @ T_cam_marker[:3, :3].T + T_cam_marker[:3, 3]
    if np.any(P[:, 2] <= 0):
        return np.inf
    return float(np.sum((project(P, calib.camera_matrix, calib.dist_coeffs) - ob.corners) ** 2))


def _camera_cost(
    T_cam_map: np.ndarray,
    *,
    mine: list[_Obs],
    T_m: dict[int, np.ndarray],
    sizes_m: dict[int, float],
    calib: CameraCalibration,
) -> float:
    """Squared reprojection error of a candidate camera pose over its observations of
    markers already placed."""
    return sum(_reproj(T_cam_map @ T_m[o.marker], o, sizes_m[o.marker], calib) for o in mine)


def _marker_cost(
    T_map_marker: np.ndarray,
    *,
    mine: list[_Obs],
    T_c: dict[int, np.ndarray],
    size: float,
    calibs: list[CameraCalibration],
) -> float:
    """Squared reprojection error of a candidate marker pose in the cameras placed."""
    return sum(_reproj(T_c[o.cam] @ T_map_marker, o, size, calibs[o.cam]) for o in mine)


def build_map(
    images: list[ImageObservations],
    sizes_m: dict[int, float],
    *,
    gauge_preference: Sequence[int] = (),
    max_iter: int = 8,
    min_images: int = 2,
    init: MarkerMap | None = None,
    sigma0: float | None = None,
) -> MarkerMap | None:
    """Marker map from the observations (markers seen in ≥ 2 images). None when
    fewer than `min_images` images have markers. init: a map of the same photos to
    start from (sub-maps); sigma0: scale the covariance with this σ0 instead of the
    sub-map's own (few residuals make a noisy σ0)."""
    cams = [im.name for im in images]
    calibs = [im.calib for im in images]
    mids = sorted({m for im in images for m in im.detections})
    obs: list[_Obs] = []
    for ci, im in enumerate(images):
        for mid, d in im.detections.items():
            c = d.corners_px
            d1, d2 = c[2] - c[0], c[3] - c[1]
            area = 0.5 * abs(d1[0] * d2[1] - d1[1] * d2[0])
            obs.append(_Obs(ci, mid, c, _whitening(d), area))
    if len(mids) < 1 or len(cams) < min_images:
        return None
    counts = {m: sum(o.marker == m for o in obs) for m in mids}
    pref = [m for m in gauge_preference if m in counts]
    gauge = max(pref or mids, key=lambda m: (counts[m], -m))
    T_m = {gauge: np.eye(4)}
    T_c: dict[int, np.ndarray] = {}
    if init is not None and gauge in init.T_map_marker:
        # a sub-map (e.g. the photos of one distance): start from the full solution
        T_g = init.T_map_marker[gauge]
        T_m = {m: inv_T(T_g) @ init.T_map_marker[m] for m in mids if m in init.T_map_marker}
        T_c = {
            ci: init.T_cam_map[name] @ T_g for ci, name in enumerate(cams) if name in init.T_cam_map
        }
    # cameras without a calibration: their focal length and radial distortion are
    # refined with the poses (one set per camera); a sub-map keeps the full map's
    groups: list[int] = [-1] * len(cams)
    if init is not None and init.self_calibration:
        calibs = [init.self_calibration.get(nm, c) for nm, c in zip(cams, calibs, strict=True)]
    elif SELF_CALIBRATE:
        keys: dict[int, int] = {}
        groups = [keys.setdefault(id(c), len(keys)) if _uncalibrated(c) else -1 for c in calibs]
    ippe = {id(o): _ippe(o.corners, sizes_m[o.marker], calibs[o.cam]) for o in obs}
    changed = True
    while changed:
        changed = False
        for ci in range(len(cams)):
            if ci in T_c:
                continue
            mine = [o for o in obs if o.cam == ci and o.marker in T_m]
            cands = [T @ inv_T(T_m[o.marker]) for o in mine for T in ippe[id(o)]]
            if cands:
                cost = partial(_camera_cost, mine=mine, T_m=T_m, sizes_m=sizes_m, calib=calibs[ci])
                T_c[ci] = min(cands, key=cost)
                changed = True
        for mid in mids:
            if mid in T_m:
                continue
            mine = [o for o in obs if o.marker == mid and o.cam in T_c]
            cands = [inv_T(T_c[o.cam]) @ T for o in mine for T in ippe[id(o)]]
            if cands:
                cost = partial(_marker_cost, mine=mine, T_c=T_c, size=sizes_m[mid], calibs=calibs)
                T_m[mid] = min(cands, key=cost)
                changed = True
    dropped = []
    lost_m = [m for m in mids if m not in T_m]
    lost_c = [cams[c] for c in range(len(cams)) if c not in T_c]
    if lost_m:
        dropped.append(f"markers {lost_m} not connected to marker {gauge} by shared photos")
    if lost_c:
        dropped.append(f"photos {lost_c} share no marker with the map")
    obs = [o for o in obs if o.marker in T_m and o.cam in T_c]
    for _ in range(max_iter + 1):
        res = _bundle_adjust(obs, T_c, T_m, gauge, sizes_m, calibs, sigma0, groups)
        T_c, T_m, r_obs = res.T_c, res.T_m, res.chi_obs
        # drop only the worst offenders each round: one gross outlier pulls the whole
        # least-squares solution and makes good observations look bad too
        worst = float(np.max(r_obs)) if len(r_obs) else 0.0
        limit = max(5.0, 0.5 * worst)
        bad = [o for o, chi in zip(obs, r_obs, strict=True) if chi > limit]
        if not bad:
            break
        for o in bad:
            dropped.append(f"{cams[o.cam]}: marker {o.marker} reprojects badly, dropped")
        obs = [o for o, chi in zip(obs, r_obs, strict=True) if chi <= limit]
        ok_m = {o.marker for o in obs}
        T_m = {m: T for m, T in T_m.items() if m in ok_m or m == gauge}
    marker_ids = sorted(T_m)
    reproj, nimg, depth = {}, {}, {}
    for mid in marker_ids:
        e = []
        for o in obs:
            if o.marker != mid:
                continue
            T = T_c[o.cam] @ T_m[mid]
            P = square_corners(sizes_m[mid]) @ T[:3, :3].T + T[:3, 3]
            cal = calibs[o.cam]
            e.append(project(P, cal.camera_matrix, cal.dist_coeffs) - o.corners)
            depth[(cams[o.cam], mid)] = float(np.linalg.norm(T[:3, 3]))
        nimg[mid] = len(e)
        reproj[mid] = float(np.sqrt(np.mean(np.square(e)))) if e else float("nan")
    return MarkerMap(
        gauge_id=gauge,
        T_map_marker=T_m,
        T_cam_map={cams[c]: T for c, T in T_c.items()},
        cov=res.cov,
        cov_ids=res.cov_ids,
        sigma0=res.sigma0,
        reproj_px=reproj,
        n_images=nimg,
        depth_m=depth,
        dropped=dropped,
        self_calibration={cams[c]: res.calibs[groups[c]] for c in T_c if groups[c] in res.calibs},
        self_calibration_sigma={res.calibs[g].source: sg for g, sg in res.calib_sigma.items()},
    )


SELF_CALIBRATE = True
"""Refine the intrinsics of uncalibrated cameras in the marker adjustment."""


def _uncalibrated(c: CameraCalibration) -> bool:
    """A camera known only from its nominal focal length (`cameras.py`, case 4)."""
    return "uncalibrated" in c.source


@dataclass(frozen=True, kw_only=True)
class _Adjustment:
    """One bundle adjustment's solution (`_bundle_adjust`)."""

    T_c: dict[int, np.ndarray]
    """T_cam_map per camera index."""
    T_m: dict[int, np.ndarray]
    """T_map_marker per marker id (the gauge's the identity)."""
    chi_obs: np.ndarray
    """(N,) whitened RMS residual per observation."""
    sigma0: float
    cov: np.ndarray
    """(6M, 6M) marker covariance, order `cov_ids` (`MarkerMap.cov`)."""
    cov_ids: list[int]
    calibs: dict[int, CameraCalibration]
    """Self-calibrated intrinsics per group."""
    calib_sigma: dict[int, tuple[float, float, float]]


def _bundle_adjust(
    obs: list[_Obs],
    T_c0: dict[int, np.ndarray],
    T_m0: dict[int, np.ndarray],
    gauge: int,
    sizes_m: dict[int, float],
    calibs: list[CameraCalibration],
    sigma0_given: float | None = None,
    groups: list[int] | None = None,
) -> _Adjustment:
    cam_ids = sorted({o.cam for o in obs})
    mk_ids = sorted({o.marker for o in obs} | {gauge})
    free_m = [m for m in mk_ids if m != gauge]
    ci = {c: k for k, c in enumerate(cam_ids)}
    mi = {m: k for k, m in enumerate(free_m)}
    nc, nm = len(cam_ids), len(free_m)
    # intrinsics groups (self-calibration): renumbered over the cameras in use
    g_raw = [groups[c] if groups else -1 for c in cam_ids]
    g_ids = sorted({g for g in g_raw if g >= 0})
    g_of_cam = np.array([g_ids.index(g) if g >= 0 else -1 for g in g_raw], int)
    ng = len(g_ids)
    n6 = 6 * (nc + nm)
    n = n6 + 3 * ng
    Rc0 = np.array([T_c0[c][:3, :3] for c in cam_ids])
    tc0 = np.array([T_c0[c][:3, 3] for c in cam_ids])
    Rm0 = np.array([T_m0[m][:3, :3] for m in mk_ids])
    tm0 = np.array([T_m0[m][:3, 3] for m in mk_ids])
    mk_full = {m: k for k, m in enumerate(mk_ids)}
    o_c = np.array([ci[o.cam] for o in obs])
    o_mf = np.array([mk_full[o.marker] for o in obs])
    o_free = np.array([mi.get(o.marker, -1) for o in obs])
    P = np.array([square_corners(sizes_m[o.marker]) for o in obs])  # (N,4,3)
    Z = np.array([o.corners for o in obs])
    W = np.array([o.W for o in obs])  # (N,8,8)
    Kc = np.array([calibs[c].camera_matrix for c in cam_ids])[o_c]
    Dc = np.array([calibs[c].dist_coeffs for c in cam_ids])[o_c]
    o_g = g_of_cam[o_c] if len(obs) else np.zeros(0, int)
    sel_g = o_g >= 0
    prior = np.tile(SELF_CALIBRATE_PRIOR, ng)

    def intrinsics(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if ng == 0:
            return Kc, Dc
        xi = x[n6:].reshape(ng, 3)
        K, D = Kc.copy(), Dc.copy()
        f = np.exp(xi[o_g[sel_g], 0])
        K[sel_g, 0, 0] *= f
        K[sel_g, 1, 1] *= f
        D[sel_g, 0] += xi[o_g[sel_g], 1]
        D[sel_g, 1] += xi[o_g[sel_g], 2]
        return K, D

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        xc = x[: 6 * nc].reshape(nc, 6)
        xm = x[6 * nc : n6].reshape(nm, 6)
        Rc = rodrigues(xc[:, :3]) @ Rc0
        tc = tc0 + xc[:, 3:]
        Rm = Rm0.copy()
        tm = tm0.copy()
        if nm:
            idx = np.array([mk_full[m] for m in free_m])
            Rm[idx] = Rm0[idx] @ rodrigues(xm[:, :3])
            tm[idx] = tm0[idx] + xm[:, 3:]
        return Rc, tc, Rm, tm

    def resid_obs(x: np.ndarray) -> np.ndarray:
        Rc, tc, Rm, tm = unpack(x)
        Xm = np.einsum("nij,nkj->nki", Rm[o_mf], P) + tm[o_mf][:, None, :]
        Xc = np.einsum("nij,nkj->nki", Rc[o_c], Xm) + tc[o_c][:, None, :]
        K, D = intrinsics(x)
        uv = project(Xc, K[:, None], D[:, None])
        return np.einsum("nij,nj->ni", W, (uv - Z).reshape(-1, 8)).ravel()

    def resid(x: np.ndarray) -> np.ndarray:
        r = resid_obs(x)
        return np.concatenate([r, x[n6:] / prior]) if ng else r

    x, fun, J = _solve(resid, n, _sparsity(o_c, o_free, o_g, n6, nc, ng))
    Rc, tc, Rm, tm = unpack(x)
    fun = fun[: 8 * len(obs)].reshape(len(obs), 8)
    chi_obs = np.sqrt(np.mean(fun**2, axis=1))
    dof = max(fun.size - n, 1)
    sigma0 = float(np.sqrt(np.sum(fun**2) / dof))
    H = J.T @ J
    try:
        Hinv = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        Hinv = np.linalg.pinv(H)
    s0 = sigma0 if sigma0_given is None else sigma0_given
    cov_free = Hinv[6 * nc : n6, 6 * nc : n6] * (SIGMA0_INFLATION * s0) ** 2
    calibs_out: dict[int, CameraCalibration] = {}
    calib_sigma: dict[int, tuple[float, float, float]] = {}
    for g in range(ng):
        c0 = calibs[cam_ids[int(np.flatnonzero(g_of_cam == g)[0])]]
        xi = x[n6 + 3 * g : n6 + 3 * g + 3]
        sg = np.sqrt(np.diag(Hinv)[n6 + 3 * g : n6 + 3 * g + 3]) * SIGMA0_INFLATION * s0
        K = c0.camera_matrix.copy()
        K[0, 0] *= np.exp(xi[0])
        K[1, 1] *= np.exp(xi[0])
        D = np.asarray(c0.dist_coeffs, float).copy()
        D[:2] += xi[1:]
        calibs_out[g_ids[g]] = CameraCalibration(
            width=c0.width,
            height=c0.height,
            camera_matrix=K,
            dist_coeffs=D,
            source=(
                f"{c0.source}, self-calibrated on the markers: f {K[0, 0]:.1f} px "
                f"(±{100 * sg[0]:.2f} %, nominal {c0.camera_matrix[0, 0]:.1f}), "
                f"k1 {D[0]:+.4f} ± {sg[1]:.4f}, k2 {D[1]:+.4f} ± {sg[2]:.4f}"
            ),
        )
        calib_sigma[g_ids[g]] = (float(sg[0]), float(sg[1]), float(sg[2]))
    M = len(mk_ids)
    cov = np.zeros((6 * M, 6 * M))
    for a, ma in enumerate(free_m):
        for b, mb in enumerate(free_m):
            A, B = mk_full[ma], mk_full[mb]
            cov[6 * A : 6 * A + 6, 6 * B : 6 * B + 6] = cov_free[
                6 * a : 6 * a + 6, 6 * b : 6 * b + 6
            ]
    return _Adjustment(
        T_c={c: make_T(Rc[k], tc[k]) for c, k in ci.items()},
        T_m={m: make_T(Rm[k], tm[k]) for m, k in mk_full.items()},
        chi_obs=chi_obs,
        sigma0=sigma0,
        cov=cov,
        cov_ids=mk_ids,
        calibs=calibs_out,
        calib_sigma=calib_sigma,
    )


def _sparsity(
    o_c: np.ndarray, o_free: np.ndarray, o_g: np.ndarray, n6: int, nc: int, ng: int
) -> csr_array:
    """Which parameters each residual depends on: the 8 corner residuals of an
    observation on its camera's 6, its marker's 6 (none for the gauge) and its
    intrinsics group's 3; each prior row on one intrinsic."""
    n_obs = len(o_c)
    n = n6 + 3 * ng
    rows, cols = [], []
    for block, idx, width in ((0, o_c, 6), (6 * nc, o_free, 6), (n6, o_g, 3)):
        k = np.flatnonzero(idx >= 0)
        r = (8 * k[:, None] + np.arange(8)).repeat(width, axis=1)  # (K, 8·width)
        c = np.tile(block + width * idx[k][:, None] + np.arange(width), (1, 8))
        rows.append(r.ravel())
        cols.append(c.ravel())
    rows.append(8 * n_obs + np.arange(3 * ng))
    cols.append(n6 + np.arange(3 * ng))
    r_all, c_all = np.concatenate(rows), np.concatenate(cols)
    return csr_array((np.ones(len(r_all)), (r_all, c_all)), shape=(8 * n_obs + 3 * ng, n))


def _solve(
    resid: Callable[[np.ndarray], np.ndarray], n: int, sparsity: csr_array
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """scipy's trust-region least squares (`trf`) from x = 0, the Jacobian by forward
    differences: over the sparsity pattern (columns that share no residual row are
    perturbed together, steps by `lsmr`), or dense for small problems
    (`DENSE_MAX_PARAMS`). Returns (x, r, J), J dense at the solution."""
    if n == 0:
        r = resid(np.zeros(0))
        return np.zeros(0), r, np.zeros((len(r), 0))
    tol = {"ftol": LSQ_TOL, "xtol": LSQ_TOL, "gtol": LSQ_TOL}
    if n <= DENSE_MAX_PARAMS:
        how: dict[str, Any] = {"tr_solver": "exact"}
    else:
        how = {"jac_sparsity": sparsity, "tr_options": {"atol": LSMR_TOL, "btol": LSMR_TOL}}
    res = least_squares(
        resid,
        np.zeros(n),
        jac="2-point",
        method="trf",
        x_scale="jac",
        max_nfev=LSQ_MAX_NFEV,
        **tol,
        **how,
    )
    if res.status == 0:
        logger.warning(
            "marker bundle adjustment stopped after %d evaluations before converging "
            "(cost %.4g): its poses are the last iterate",
            res.nfev,
            res.cost,
        )
    J = res.jac
    return res.x, res.fun, J.toarray() if issparse(J) else np.asarray(J)
