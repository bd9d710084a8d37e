"""Reference-epoch marker map triangulated from the SfM poses (model/sparse).

The survey photos of the reference epoch are registered in the SfM model
(`model/sparse`, site frame, image names relative to photos/<reference epoch>/),
whose camera poses rest on thousands of wall features. Each marker is then found by
multi-view triangulation with those cameras held fixed:

1. every corner is triangulated from its undistorted rays in all views (pycolmap's
   `triangulate_multi_view_point`),
   and a square of the declared size is fitted to the four points (Kabsch) — the
   starting pose;
2. the marker's 6-DoF pose (a rigid square of its size: the shape constraint) is
   refined by scipy's Levenberg–Marquardt (`least_squares`) on the whitened corner
   reprojections of all its views; observations beyond 5 σ are dropped and it is
   solved again.

`scale="markers"` (default) also estimates one similarity scale of the SfM camera
centres about their centroid, from the declared marker sizes: the SfM model's
metric scale was itself set from markers (reconstruct/scale.py), and any error
there would otherwise go straight into every distance. The covariance of each
marker is (σ0)²·(JᵀJ)⁻¹ of its own fit; the cameras' own pose errors show in σ0
(they are not modelled separately), so the map also carries SIGMA0_INFLATION like
the marker-only one.

Frames: T_site_camera from pycolmap's `cam_from_world` (world = site, the model is
stored in the site frame); pixel convention: OpenCV (the detections); the
calibration is the one the detections were made with (`observe.py`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from scipy.optimize import least_squares

from overlays.markers.maps import (
    LSQ_TOL,
    SIGMA0_INFLATION,
    MarkerMap,
    _whitening,
    make_T,
    project,
    rodrigues,
    square_corners,
)
from overlays.markers.observe import ImageObservations

logger = logging.getLogger(__name__)

OUTLIER_CHI = 5.0
"""An observation whose whitened RMS residual exceeds this is dropped."""


def sfm_cameras(sparse_dir: Path) -> dict[str, np.ndarray]:
    """T_cam_site (4×4) per registered image name of model/sparse; {} when absent."""
    if not sparse_dir.is_dir() or not any(sparse_dir.iterdir()):
        return {}
    import pycolmap

    try:
        rec = pycolmap.Reconstruction(str(sparse_dir))
    except Exception as e:  # a damaged model: the marker-only map still works
        logger.warning("model/sparse not readable (%s): no SfM triangulation", e)
        return {}
    out = {}
    for im in rec.images.values():
        if not im.has_pose:
            continue
        T = im.cam_from_world()
        M = np.eye(4)
        M[:3, :4] = T.matrix()
        out[im.name] = M
    return out


@dataclass
class _View:
    T_cam_site: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    corners: np.ndarray
    W: np.ndarray
    name: str


def _triangulate_corner(views: list[_View], k: int) -> np.ndarray | None:
    """(3,) site-frame point of corner k from all its views (pycolmap's multi-view
    triangulation of the undistorted bearing rays; sfm_cameras has loaded pycolmap);
    None when the rays give no point."""
    import pycolmap

    rays = np.array(
        [
            [*cv2.undistortPoints(v.corners[k].reshape(1, 1, 2), v.K, v.dist).reshape(2), 1.0]
            for v in views
        ]
    )
    X = pycolmap.triangulate_multi_view_point([v.T_cam_site[:3] for v in views], rays)
    return None if X is None else np.asarray(X, float).reshape(3)


def _kabsch_square(P: np.ndarray, size_m: float) -> np.ndarray:
    """T_site_marker of the square of `size_m` closest to the 4 points P."""
    # here, not at the top: reconstruct.scale loads pycolmap, which must not come
    # before open3d in a process (see reconstruct/pipeline.py); sfm_cameras has
    # loaded it already by the time a square is fitted
    from reconstruct.scale import umeyama

    _, R, t = umeyama(square_corners(size_m), P, with_scale=False)
    return make_T(R, t)


def _resid(
    x: np.ndarray, T0: np.ndarray, views: list[_View], size_m: float, s: float, c0: np.ndarray
) -> np.ndarray:
    R = T0[:3, :3] @ rodrigues(x[:3])[0]
    t = T0[:3, 3] + x[3:6]
    X = square_corners(size_m) @ R.T + t
    out = []
    for v in views:
        Rc, tc = v.T_cam_site[:3, :3], v.T_cam_site[:3, 3]
        # scaled camera centre: C' = c0 + s (C - c0)  →  t' = -Rc C'
        C = -Rc.T @ tc
        tcs = -Rc @ (c0 + s * (C - c0))
        Xc = X @ Rc.T + tcs
        out.append(v.W @ (project(Xc, v.K, v.dist) - v.corners).ravel())
    return np.concatenate(out)


def _fit_marker(
    T0: np.ndarray, views: list[_View], size_m: float, s: float, c0: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 6-DoF pose by scipy's Levenberg–Marquardt on the whitened corner
    reprojections; (T_site_marker, residuals, J at the solution)."""
    res = least_squares(
        _resid,
        np.zeros(6),
        method="lm",
        x_scale="jac",
        ftol=LSQ_TOL,
        xtol=LSQ_TOL,
        gtol=LSQ_TOL,
        args=(T0, views, size_m, s, c0),
    )
    x = res.x
    T = make_T(T0[:3, :3] @ rodrigues(x[:3])[0], T0[:3, 3] + x[3:6])
    return T, res.fun, res.jac


def triangulate_map(
    images: list[ImageObservations],
    sizes_m: dict[int, float],
    T_cam_site: dict[str, np.ndarray],
    *,
    scale: Literal["markers", "sfm"] = "markers",
) -> tuple[MarkerMap, float] | None:
    """Marker map in the site frame from the SfM cameras, and the scale applied to
    the SfM camera centres (1 with scale="sfm"). None when fewer than two of the
    photos are registered in the model."""
    reg = [im for im in images if im.name in T_cam_site]
    if len(reg) < 2:
        return None
    obs: dict[int, list[_View]] = {}
    for im in reg:
        for mid, d in im.detections.items():
            if mid not in sizes_m:
                continue
            obs.setdefault(mid, []).append(
                _View(
                    T_cam_site[im.name],
                    im.calib.camera_matrix,
                    np.asarray(im.calib.dist_coeffs, float).ravel()[:5],
                    d.corners_px,
                    _whitening(d),
                    im.name,
                )
            )
    obs = {m: v for m, v in obs.items() if len(v) >= 2}
    if not obs:
        return None
    c0 = np.mean([-T[:3, :3].T @ T[:3, 3] for T in (T_cam_site[im.name] for im in reg)], axis=0)
    dropped: list[str] = []
    init: dict[int, np.ndarray] = {}
    for m, views in list(obs.items()):
        corners = [_triangulate_corner(views, k) for k in range(4)]
        if any(X is None for X in corners):
            dropped.append(f"marker {m}: its corners do not triangulate from the SfM cameras")
            del obs[m]
            continue
        init[m] = _kabsch_square(np.array(corners), sizes_m[m])
    if not obs:
        return None
    s = 1.0
    for _ in range(3 if scale == "markers" else 1):
        fits: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for m, views in obs.items():
            T, r, J = _fit_marker(init[m], views, sizes_m[m], s, c0)
            chi = np.sqrt(np.mean(r.reshape(len(views), 8) ** 2, axis=1))
            bad = chi > max(OUTLIER_CHI, 0.5 * chi.max())
            if bad.any() and (~bad).sum() >= 2:
                dropped += [
                    f"{v.name}: marker {m} reprojects badly, dropped"
                    for v, b in zip(views, bad, strict=True)
                    if b
                ]
                obs[m] = views = [v for v, b in zip(views, bad, strict=True) if not b]
                T, r, J = _fit_marker(T, views, sizes_m[m], s, c0)
            fits[m] = (T, r, J)
            init[m] = T
        if scale != "markers":
            break
        s_new = _solve_scale(obs, init, sizes_m, s, c0)
        if abs(s_new - s) < 1e-7:
            s = s_new
            break
        s = s_new
    # refit at the final scale, then covariances
    chi2, dof = 0.0, 0
    for m, views in obs.items():
        fits[m] = _fit_marker(init[m], views, sizes_m[m], s, c0)
        chi2 += float(fits[m][1] @ fits[m][1])
        dof += len(fits[m][1]) - 6
    sigma0 = float(np.sqrt(chi2 / max(dof, 1)))
    ids = sorted(fits)
    cov = np.zeros((6 * len(ids), 6 * len(ids)))
    reproj, nimg, depth = {}, {}, {}
    for k, m in enumerate(ids):
        T, r, J = fits[m]
        cov[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] = (
            np.linalg.inv(J.T @ J) * (SIGMA0_INFLATION * sigma0) ** 2
        )
        views = obs[m]
        e = []
        for v in views:
            Rc, tc = v.T_cam_site[:3, :3], v.T_cam_site[:3, 3]
            tcs = -Rc @ (c0 + s * (-Rc.T @ tc - c0))
            Xc = square_corners(sizes_m[m]) @ (Rc @ T[:3, :3]).T + Rc @ T[:3, 3] + tcs
            e.append(project(Xc, v.K, v.dist) - v.corners)
            depth[(v.name, m)] = float(np.linalg.norm(Rc @ T[:3, 3] + tcs))
        nimg[m] = len(views)
        reproj[m] = float(np.sqrt(np.mean(np.square(e))))
    T_cam = {}
    for im in reg:
        T = T_cam_site[im.name].copy()
        Rc = T[:3, :3]
        T[:3, 3] = -Rc @ (c0 + s * (-Rc.T @ T[:3, 3] - c0))
        T_cam[im.name] = T
    mmap = MarkerMap(
        gauge_id=-1,
        T_map_marker={m: fits[m][0] for m in ids},
        T_cam_map=T_cam,
        cov=cov,
        cov_ids=ids,
        sigma0=sigma0,
        reproj_px=reproj,
        n_images=nimg,
        depth_m=depth,
        dropped=dropped,
    )
    return mmap, s


def _solve_scale(
    obs: dict[int, list[_View]],
    T_m: dict[int, np.ndarray],
    sizes_m: dict[int, float],
    s: float,
    c0: np.ndarray,
) -> float:
    """The camera-centre scale that minimises all corner residuals, every marker's
    pose re-solved at each trial scale (variable projection), by scipy's
    Levenberg–Marquardt from `s`."""

    def resid(x: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [_fit_marker(T_m[m], views, sizes_m[m], float(x[0]), c0)[1] for m, views in obs.items()]
        )

    res = least_squares(resid, np.array([s]), method="lm", ftol=LSQ_TOL, xtol=LSQ_TOL)
    return float(res.x[0])


def compare_maps(
    sfm: MarkerMap, markers: MarkerMap, pairs: list[tuple[str, int, int]], scale: float
) -> dict[str, Any]:
    """JSON cross-check of the SfM-triangulated map against the marker-only one: pair
    distances from each (frame-free), their differences, and the fit's figures."""
    rows: list[dict[str, Any]] = []
    diffs: list[float] = []
    for pid, a, b in pairs:
        if not all(m in mp.T_map_marker for mp in (sfm, markers) for m in (a, b)):
            continue
        d_s = float(np.linalg.norm(sfm.T_map_marker[a][:3, 3] - sfm.T_map_marker[b][:3, 3]))
        d_m = float(np.linalg.norm(markers.T_map_marker[a][:3, 3] - markers.T_map_marker[b][:3, 3]))
        rows.append({"id": pid, "distance_mm": d_s * 1e3, "minus_marker_map_mm": (d_s - d_m) * 1e3})
        diffs.append(abs(d_s - d_m) * 1e3)
    return {
        "n_images": len(sfm.T_cam_map),
        "n_markers": len(sfm.T_map_marker),
        "sigma0": sfm.sigma0,
        "scale_correction": scale,
        "pairs": rows,
        "median_abs_difference_mm": float(np.median(diffs)) if diffs else None,
    }
