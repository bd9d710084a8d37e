"""Step 3: metric scale and site frame: the Sim3 ``T_site_sfm``.

Frames: input is COLMAP's SfM frame (arbitrary scale); output the site frame
(metres, z up; ENU at `site.origin` when georeferenced).

* **Scale** from the markers: each marker seen in ≥ 2 registered photos is fitted,
  in the SfM frame, as a square (pose + side length) to its detected corners in
  every photo by minimising the reprojection error; its side in SfM units
  against `size_m` gives one scale estimate. The median over markers is the
  scale; the spread of the estimates gives its error (standard error, %).
* **Frame**, by preference: markers with `surveyed_corners` (Sim3 fitted to the
  corners, "markers+survey"); GPS of the photos (ENU at `site.origin`, or at the
  first photo when none is set, "markers+gps" / "gps"); otherwise a local frame:
  z up from the photos' up direction (people hold cameras upright), y along the
  mean horizontal viewing direction (into the wall), origin at the ground below
  the centre of the markers (or of the points): "markers+local" / "local".
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pycolmap
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from fortezza.config import GeodeticOrigin, SiteConfig
from fortezza.progress import track
from reconstruct.detect import detect_markers
from reconstruct.images import PhotoInfo
from reconstruct.sfm import image_camera

logger = logging.getLogger(__name__)

SCALE_VERSION = "scale-2"
"""Bumped when the scale and frame would change for the same inputs (it is part of
the step's fingerprint, so an existing model is re-scaled): 2 = an id seen twice in
a photo is ignored there."""

#: Marker corners in the marker frame, unit side (ArUco order TL, TR, BR, BL).
_UNIT_SQUARE = np.array([[-0.5, 0.5, 0], [0.5, 0.5, 0], [0.5, -0.5, 0], [-0.5, -0.5, 0]], float)


@dataclass(frozen=True, kw_only=True)
class ScaleConfig:
    """How the model is put in metres and in the site frame."""

    min_views: int = 2
    """Photos a marker must be detected in to be used."""
    max_marker_reproj_px: float = 2.0
    """Markers whose fitted square reprojects worse (RMS, px) are rejected."""


@dataclass(frozen=True, kw_only=True)
class MarkerFit:
    id: int
    size_m: float
    corners_sfm: np.ndarray
    """(4, 3) fitted corners, SfM frame."""
    side_sfm: float
    n_views: int
    reproj_px: float


@dataclass(frozen=True, kw_only=True)
class SiteTransform:
    """``T_site_sfm``: x_site = scale · R · x_sfm + t."""

    scale: float
    R: np.ndarray
    t: np.ndarray
    source: str
    """"markers+survey", "markers+gps", "markers+local", "gps", "local"."""
    scale_error_pct: float | None
    """Standard error of the scale (from the spread of marker estimates), %."""
    markers: tuple[MarkerFit, ...] = field(default=())
    notes: tuple[str, ...] = field(default=())

    def apply(self, x: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(x) @ self.R.T + self.t

    def sim3d(self) -> pycolmap.Sim3d:
        return pycolmap.Sim3d(
            self.scale, pycolmap.Rotation3d(self.R), self.t.reshape(3, 1).astype(float)
        )

    def to_json(self) -> dict:
        return {
            "scale": self.scale,
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "source": self.source,
            "scale_error_pct": self.scale_error_pct,
            "markers": [
                {
                    "id": m.id,
                    "size_m": m.size_m,
                    "n_views": m.n_views,
                    "reproj_px": m.reproj_px,
                    "side_m": m.side_sfm * self.scale,
                }
                for m in self.markers
            ],
            "notes": list(self.notes),
        }


# --- detection and marker fitting -------------------------------------------------


def detect_in_photos(
    rec: pycolmap.Reconstruction,
    photo_dir: Path,
    cfg: SiteConfig,
    *,
    show_progress: bool = True,
) -> dict[int, list[tuple[int, np.ndarray]]]:
    """{marker id: [(image_id, (4, 2) corners in COLMAP pixels of the full photo)]}."""
    known = {m.id for m in cfg.markers.list}
    obs: dict[int, list[tuple[int, np.ndarray]]] = {}
    if not known:
        return obs
    ids = sorted(rec.reg_image_ids())
    for image_id in track(ids, "detecting markers", show=show_progress):
        img = rec.image(image_id)
        gray = cv2.imread(str(photo_dir / img.name), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            continue
        cam = image_camera(img)
        if (gray.shape[1], gray.shape[0]) != (cam.width, cam.height):
            logger.warning("%s: size differs from the model's camera, skipped", img.name)
            continue
        dets = detect_markers(gray, cfg.markers.dictionary)
        seen = [d.id for d in dets]
        for mid in sorted({i for i in seen if i in known and seen.count(i) > 1}):
            # which one is the marker? (a false decode, a reflection)
            logger.warning(
                "%s: marker %d appears %d times; ignored in this photo",
                img.name, mid, seen.count(mid),
            )  # fmt: skip
        for d in dets:
            if d.id in known and seen.count(d.id) == 1:
                obs.setdefault(d.id, []).append((image_id, np.asarray(d.corners_px) + 0.5))
    return obs


def _triangulate(rays_o: np.ndarray, rays_d: np.ndarray) -> np.ndarray:
    """Least-squares point closest to rays (origins, unit directions)."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for o, d in zip(rays_o, rays_d, strict=True):
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ o
    return np.linalg.lstsq(A, b, rcond=None)[0]


def fit_marker(
    rec: pycolmap.Reconstruction, views: list[tuple[int, np.ndarray]]
) -> tuple[np.ndarray, float, float]:
    """Fit a square to a marker's corners: ((4, 3) SfM corners, side, RMS px)."""
    poses = []
    for image_id, _ in views:
        img = rec.image(image_id)
        poses.append((image_camera(img), img.cam_from_world().matrix()))
    corner_list = []
    for k in range(4):
        o, d = [], []
        for (cam, M), (_, px) in zip(poses, views, strict=True):
            ray = np.append(cam.cam_from_img(px[k : k + 1])[0], 1.0)
            R, t = M[:, :3], M[:, 3]
            o.append(-R.T @ t)
            dw = R.T @ ray
            d.append(dw / np.linalg.norm(dw))
        corner_list.append(_triangulate(np.array(o), np.array(d)))
    corners0 = np.array(corner_list)
    c0 = corners0.mean(0)
    x = (corners0[1] - corners0[0] + corners0[2] - corners0[3]) / 2
    y = (corners0[0] - corners0[3] + corners0[1] - corners0[2]) / 2
    side0 = (np.linalg.norm(x) + np.linalg.norm(y)) / 2
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    rv0 = Rotation.from_matrix(np.column_stack([x, y, z])).as_rotvec()

    def corners(p: np.ndarray) -> np.ndarray:
        return Rotation.from_rotvec(p[:3]).apply(_UNIT_SQUARE * p[6]) + p[3:6]

    def residuals(p: np.ndarray) -> np.ndarray:
        X = corners(p)
        out = []
        for (cam, M), (_, px) in zip(poses, views, strict=True):
            Xc = X @ M[:, :3].T + M[:, 3]
            out.append((cam.img_from_cam(Xc) - px).ravel())
        return np.concatenate(out)

    p0 = np.concatenate([rv0, c0, [side0]])
    sol = least_squares(residuals, p0, method="lm", x_scale="jac")
    rms = float(np.sqrt(np.mean(sol.fun.reshape(-1, 2) ** 2) * 2))
    return corners(sol.x), float(sol.x[6]), rms


def fit_markers(
    rec: pycolmap.Reconstruction,
    obs: dict[int, list[tuple[int, np.ndarray]]],
    cfg: SiteConfig,
    scfg: ScaleConfig,
) -> list[MarkerFit]:
    fits = []
    for mid, views in sorted(obs.items()):
        if len(views) < scfg.min_views:
            continue
        try:
            corners, side, rms = fit_marker(rec, views)
        except (np.linalg.LinAlgError, ValueError) as e:
            logger.warning("marker %d: fit failed (%s)", mid, e)
            continue
        if rms > scfg.max_marker_reproj_px or side <= 0:
            logger.warning("marker %d: rejected (reprojection %.2f px)", mid, rms)
            continue
        m = cfg.marker(mid)
        assert m is not None
        fits.append(
            MarkerFit(
                id=mid,
                size_m=m.size_m,
                corners_sfm=corners,
                side_sfm=side,
                n_views=len(views),
                reproj_px=rms,
            )
        )
    return fits


# --- frames -----------------------------------------------------------------------


def umeyama(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True):
    """(s, R, t) minimising |s R src + t - dst|² (Umeyama 1991)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (a**2).sum(1).mean()) if with_scale else 1.0
    return s, R, mu_d - s * R @ mu_s


def enu_origin(cfg: SiteConfig, photos: tuple[PhotoInfo, ...]) -> GeodeticOrigin | None:
    if cfg.site.origin is not None:
        return cfg.site.origin
    fixes = [p.gps for p in photos if p.gps is not None]
    if not fixes:
        return None
    return GeodeticOrigin(
        lat_deg=fixes[0].lat_deg, lon_deg=fixes[0].lon_deg, alt_m=fixes[0].alt_m or 0.0
    )


def gps_enu(photos: tuple[PhotoInfo, ...], origin: GeodeticOrigin) -> dict[str, np.ndarray]:
    gps = pycolmap.GPSTransform()
    names = [p.name for p in photos if p.gps is not None]
    lla = np.array(
        [[p.gps.lat_deg, p.gps.lon_deg, p.gps.alt_m or origin.alt_m] for p in photos if p.gps]
    )
    if not names:
        return {}
    enu = gps.ellipsoid_to_enu(lla, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return dict(zip(names, np.asarray(enu), strict=True))


def _local_frame(rec: pycolmap.Reconstruction, anchor: np.ndarray | None):
    ups, views, centres = [], [], []
    for i in rec.reg_image_ids():
        M = rec.image(i).cam_from_world().matrix()
        ups.append(-M[1, :3])  # camera -y (image up) in the SfM frame
        views.append(M[2, :3])
        centres.append(-M[:, :3].T @ M[:, 3])
    z = np.mean(ups, 0)
    z /= np.linalg.norm(z)
    v = np.mean(views, 0)
    y = v - (v @ z) * z
    if np.linalg.norm(y) < 1e-6:  # looking straight down: any horizontal axis
        y = np.cross(z, [1.0, 0, 0]) if abs(z[0]) < 0.9 else np.cross(z, [0, 1.0, 0])
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.vstack([x, y, z])  # rows: site axes in SfM coordinates
    pts = np.array([p.xyz for p in rec.points3D.values()]) if rec.num_points3D() else None
    centre = (
        anchor
        if anchor is not None
        else (np.median(pts, 0) if pts is not None else np.mean(centres, 0))
    )
    h = (pts @ R.T)[:, 2] if pts is not None else np.array([centre @ R[2]])
    ground = np.percentile(h, 2)
    origin = R.T @ np.array([centre @ R[0], centre @ R[1], ground])
    return R, origin


def estimate_transform(
    rec: pycolmap.Reconstruction,
    photo_dir: Path,
    photos: tuple[PhotoInfo, ...],
    cfg: SiteConfig,
    scfg: ScaleConfig,
    *,
    show_progress: bool = True,
) -> SiteTransform:
    """``T_site_sfm`` for `rec` (SfM frame, cameras at the photos' full size)."""
    notes: list[str] = []
    obs = detect_in_photos(rec, photo_dir, cfg, show_progress=show_progress)
    fits = fit_markers(rec, obs, cfg, scfg)
    seen = sorted(obs)
    logger.info("markers detected: %s; fitted: %s", seen, [f.id for f in fits])
    marker_scale = None
    scale_err = None
    if fits:
        est = np.array([f.size_m / f.side_sfm for f in fits])
        marker_scale = float(np.median(est))
        if len(est) >= 2:
            spread = 1.4826 * np.median(np.abs(est - marker_scale))
            spread = max(spread, np.std(est, ddof=1) if len(est) < 5 else spread)
            scale_err = float(100 * spread / np.sqrt(len(est)) / marker_scale)
    elif cfg.markers.list:
        notes.append(
            "no marker was seen in 2+ registered photos: scale not from markers "
            f"(markers detected: {seen or 'none'})"
        )
    corners = {
        f.id: m.surveyed_corners
        for f in fits
        if (m := cfg.marker(f.id)) and m.surveyed_corners is not None
    }
    surveyed = [f for f in fits if f.id in corners]
    if surveyed:
        src = np.concatenate([f.corners_sfm for f in surveyed])
        dst = np.concatenate([np.array(corners[f.id]) for f in surveyed])
        extent = np.ptp(dst, axis=0).max()
        wide = extent > 10 * max(f.size_m for f in surveyed)
        s, R, t = umeyama(src, dst, with_scale=wide or marker_scale is None)
        if not wide and marker_scale is not None:
            s, R, t = umeyama(src * marker_scale, dst, with_scale=False)
            s = marker_scale
        else:
            resid = np.linalg.norm(s * src @ R.T + t - dst, axis=1)
            notes.append(f"survey fit residual RMS {1000 * np.sqrt(np.mean(resid**2)):.1f} mm")
            if marker_scale is not None:
                notes.append(f"survey vs marker scale: {100 * (s / marker_scale - 1):+.3f} %")
        return SiteTransform(
            scale=s,
            R=R,
            t=t,
            source="markers+survey",
            scale_error_pct=scale_err,
            markers=tuple(fits),
            notes=tuple(notes),
        )
    origin = enu_origin(cfg, photos)
    enu = gps_enu(photos, origin) if origin is not None else {}
    reg = {rec.image(i).name: rec.image(i) for i in rec.reg_image_ids()}
    common = [n for n in enu if n in reg]
    if len(common) >= 3:
        src = np.array([reg[n].projection_center() for n in common])
        dst = np.array([enu[n] for n in common])
        s, R, t = umeyama(src, dst, with_scale=True)
        resid = np.linalg.norm(s * src @ R.T + t - dst, axis=1)
        notes.append(
            f"GPS fit over {len(common)} photos, residual RMS {np.sqrt(np.mean(resid**2)):.1f} m"
        )
        if cfg.site.origin is None:
            notes.append("site.origin unset: ENU origin at the first photo's GPS fix")
        if marker_scale is not None:
            # Markers fix the scale far better than consumer GPS; GPS the orientation.
            notes.append(f"GPS vs marker scale: {100 * (s / marker_scale - 1):+.1f} %")
            s2, R, t = umeyama(src * marker_scale, dst, with_scale=False)
            return SiteTransform(
                scale=marker_scale,
                R=R,
                t=t,
                source="markers+gps",
                scale_error_pct=scale_err,
                markers=tuple(fits),
                notes=tuple(notes),
            )
        return SiteTransform(
            scale=s,
            R=R,
            t=t,
            source="gps",
            scale_error_pct=None,
            markers=(),
            notes=tuple(notes),
        )
    anchor = np.mean([f.corners_sfm.mean(0) for f in fits], 0) if fits else None
    R, origin_sfm = _local_frame(rec, anchor)
    s = marker_scale if marker_scale is not None else 1.0
    if marker_scale is None:
        notes.append("no markers and no GPS: model in arbitrary SfM units, NOT metres")
    t = -s * R @ origin_sfm
    return SiteTransform(
        scale=s,
        R=R,
        t=t,
        source="markers+local" if fits else "local",
        scale_error_pct=scale_err,
        markers=tuple(fits),
        notes=tuple(notes),
    )
