"""Bring an epoch's marker map into the site frame.

Reference epoch (defines where the markers were): in order of preference
1. markers with `surveyed_corners` in site.toml (total station / GNSS): rigid fit of
   the mapped corners onto the surveyed ones;
2. the reconstruct step's `model/sparse` (site frame): rigid fit of the map's camera
   centres onto the same photos' SfM centres (the marker map keeps its own scale,
   set by the declared marker sizes; the SfM-vs-marker scale ratio is reported);
3. neither: the map stays in the frame of its gauge marker (warned: positions are
   then only relative, the pair measures are unaffected).

Later epochs: rigid fit of the corners of the markers that did not move onto their
reference-epoch positions in the site frame — the markers declared `stable = true`,
or, when none is declared (or none was seen), the largest set of markers that agree
with one rigid motion (consensus over single-marker hypotheses, 2 mm / 0.2°), so that
what remains is the motion of the other side of each crack.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from fortezza.config import SiteConfig
from fortezza.site import SiteFolder
from overlays.markers.maps import MarkerMap, inv_T, make_T, square_corners

logger = logging.getLogger(__name__)

CONSENSUS_TOL_M = 0.002
"""A marker agrees with a rigid motion when its corners land within this distance."""


def kabsch(A: np.ndarray, B: np.ndarray, *, with_scale: bool = False) -> tuple[np.ndarray, float]:
    """T (4×4) minimising Σ|B − T·A|² over (N, 3) point sets; also the scale (1 when
    rigid). With scale, T's rotation block is scaled."""
    ca, cb = A.mean(0), B.mean(0)
    H = (A - ca).T @ (B - cb)
    U, S, Vt = np.linalg.svd(H)
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    s = float(np.trace(np.diag(S) @ D) / np.sum((A - ca) ** 2)) if with_scale else 1.0
    T = make_T(s * R, cb - s * R @ ca)
    return T, s


def marker_corners(T: np.ndarray, size_m: float) -> np.ndarray:
    return square_corners(size_m) @ T[:3, :3].T + T[:3, 3]


def _apply(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ T[:3, :3].T + T[:3, 3]


@dataclass(kw_only=True)
class Registration:
    T_site_map: np.ndarray
    source: str
    """"surveyed markers", "model/sparse", "stable markers", "consensus", "none"."""
    markers: list[int] = field(default_factory=list)
    """Markers (or cameras, for model/sparse) the fit used."""
    residual_mm: float | None = None
    """RMS residual of the fit, mm."""
    scale_ratio: float | None = None
    warnings: list[str] = field(default_factory=list)


def register_reference(
    site: SiteFolder, cfg: SiteConfig, mmap: MarkerMap, epoch: str
) -> Registration:
    sizes = {m.id: m.size_m for m in cfg.markers.list}
    surveyed = [
        m for m in cfg.markers.list if m.surveyed_corners is not None and m.id in mmap.T_map_marker
    ]
    if surveyed:
        A = np.concatenate([marker_corners(mmap.T_map_marker[m.id], m.size_m) for m in surveyed])
        B = np.concatenate([np.asarray(m.surveyed_corners, float) for m in surveyed])
        T, _ = kabsch(A, B)
        res = float(np.sqrt(np.mean(np.sum((_apply(T, A) - B) ** 2, axis=1)))) * 1e3
        reg = Registration(
            T_site_map=T,
            source="surveyed markers",
            markers=[m.id for m in surveyed],
            residual_mm=res,
        )
        if res > 5:
            reg.warnings.append(
                f"surveyed corners fit the marker map with {res:.1f} mm RMS: check the "
                "survey (corner order TL, TR, BR, BL facing the marker?)"
            )
        return reg
    sparse = _sparse_centres(site)
    common = [n for n in mmap.T_cam_map if n in sparse]
    if len(common) >= 3:
        A = np.array([inv_T(mmap.T_cam_map[n])[:3, 3] for n in common])
        B = np.array([sparse[n] for n in common])
        if np.linalg.matrix_rank(A - A.mean(0), tol=1e-3) >= 2:
            T_s, s = kabsch(A, B, with_scale=True)
            T, _ = kabsch(A, B)
            res = float(np.sqrt(np.mean(np.sum((_apply(T, A) - B) ** 2, axis=1)))) * 1e3
            return Registration(
                T_site_map=T,
                source="model/sparse",
                markers=[],
                residual_mm=res,
                scale_ratio=s,
                warnings=[]
                if abs(s - 1) < 0.01
                else [
                    f"model/sparse scale differs from the marker map's by {100 * (s - 1):+.2f} %"
                ],
            )
    del sizes
    return Registration(
        T_site_map=np.eye(4),
        source="none",
        warnings=[
            f"epoch {epoch}: no surveyed marker and no model/sparse — marker positions are "
            f"in the frame of marker {mmap.gauge_id} (pair measures are unaffected)"
        ],
    )


def _sparse_centres(site: SiteFolder) -> dict[str, np.ndarray]:
    d = site.model_dir / "sparse"
    if not d.is_dir() or not any(d.iterdir()):
        return {}
    try:
        import pycolmap

        rec = pycolmap.Reconstruction(str(d))
        return {
            img.name: np.asarray(img.projection_center(), float)
            for img in rec.images.values()
            if img.has_pose
        }
    except Exception as e:
        logger.warning("model/sparse unreadable (%s); reference epoch not registered on it", e)
        return {}


def register_epoch(
    mmap: MarkerMap,
    ref_T_site_marker: dict[int, np.ndarray],
    sizes_m: dict[int, float],
    stable_ids: set[int],
) -> Registration:
    """Rigid T_site_map of a later epoch from the markers that did not move."""
    common = sorted(set(mmap.T_map_marker) & set(ref_T_site_marker))
    if not common:
        return Registration(
            T_site_map=np.eye(4),
            source="none",
            warnings=["no marker in common with the reference epoch: not registered"],
        )
    A = {m: marker_corners(mmap.T_map_marker[m], sizes_m[m]) for m in common}
    B = {m: marker_corners(ref_T_site_marker[m], sizes_m[m]) for m in common}
    stable = [m for m in common if m in stable_ids]
    warnings = []
    if stable:
        used, source = stable, "stable markers"
    else:
        if stable_ids:
            warnings.append(
                "none of the stable markers was mapped in this epoch: registered on the "
                "largest rigid consensus instead"
            )
        used, source = _consensus(A, B, common), "consensus"
    T, _ = kabsch(np.concatenate([A[m] for m in used]), np.concatenate([B[m] for m in used]))
    res = np.concatenate([_apply(T, A[m]) - B[m] for m in used])
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1)))) * 1e3
    if source == "stable markers" and rms > 3:
        warnings.append(
            f"stable markers {used} disagree by {rms:.1f} mm RMS after registration: one of "
            "them may have moved (or been re-glued)"
        )
    return Registration(
        T_site_map=T, source=source, markers=used, residual_mm=rms, warnings=warnings
    )


def _consensus(A: dict, B: dict, ids: list[int]) -> list[int]:
    best: list[int] = []
    for h in ids:
        T, _ = kabsch(A[h], B[h])
        agree = [
            m
            for m in ids
            if np.max(np.linalg.norm(_apply(T, A[m]) - B[m], axis=1))
            < CONSENSUS_TOL_M
            + 0.0035 * np.linalg.norm(A[m].mean(0) - A[h].mean(0))  # 0.2° lever arm
        ]
        if len(agree) > len(best):
            best = agree
    return best or ids
