"""Detect the site's markers in every photo of an epoch.

Each photo is read, its camera resolved (`cameras.py`), and its markers detected with
edge-refined corners (`reconstruct.detect`). What cannot be used is said, and the
rest of the epoch goes on: an unreadable photo, an unknown camera, an id not declared
in site.toml (reported, ignored), an id seen twice in one photo (both dropped: which
one is the real marker?), a marker whose edges could not be fitted (partly occluded,
at the image border: dropped, its corners would be biased), a blurred photo (warned).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from fortezza.config import SiteConfig
from fortezza.progress import track
from fortezza.site import SiteFolder
from overlays.markers.calibrate import CameraCalibration
from overlays.markers.cameras import CameraResolver
from reconstruct.detect import MarkerDetection, Refine, detect_markers

logger = logging.getLogger(__name__)

BLUR_WARN_PX = 2.0
"""Fitted edge blur σ above which a photo is reported as blurred."""
EDGE_RMS_MAX = 0.25
"""Edge-fit residual (relative to contrast) above which a marker is dropped."""


@dataclass(frozen=True, kw_only=True)
class ImageObservations:
    """The usable marker detections of one photo."""

    name: str
    """Path relative to photos/<epoch>/."""
    calib: CameraCalibration
    detections: dict[int, MarkerDetection]
    """By marker id (declared, unique in the photo, edge-refined)."""


@dataclass(kw_only=True)
class EpochObservations:
    epoch: str
    n_images: int
    """Photos found in the epoch folder."""
    images: list[ImageObservations] = field(default_factory=list)
    unknown_ids: set[int] = field(default_factory=set)
    warnings: list[str] = field(default_factory=list)


def observe_epoch(
    site: SiteFolder,
    cfg: SiteConfig,
    epoch: str,
    *,
    resolver: CameraResolver,
    refine: Refine = "edges",
    require_refined: bool = True,
    show_progress: bool = True,
) -> EpochObservations:
    """Detections of the declared markers in every photo of `epoch`."""
    photos = site.epoch_photos(epoch)
    root = site.photos_dir / epoch
    declared = {m.id for m in cfg.markers.list}
    out = EpochObservations(epoch=epoch, n_images=len(photos))
    for path in track(photos, f"markers {epoch}", show=show_progress):
        name = path.relative_to(root).as_posix()
        obs = _observe_one(path, name, cfg, declared, resolver, refine, require_refined, out)
        if obs is not None:
            out.images.append(obs)
    return out


def _observe_one(
    path: Path,
    name: str,
    cfg: SiteConfig,
    declared: set[int],
    resolver: CameraResolver,
    refine: Refine,
    require_refined: bool,
    out: EpochObservations,
) -> ImageObservations | None:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        out.warnings.append(f"{name}: not a readable image, skipped")
        return None
    h, w = img.shape
    calib = resolver.resolve(path, w, h)
    if isinstance(calib, str):
        out.warnings.append(f"{name}: {calib}; skipped")
        return None
    dets = detect_markers(
        img,
        cfg.markers.dictionary,
        refine=refine,
        camera_matrix=calib.camera_matrix,
        dist_coeffs=calib.dist_coeffs,
    )
    by_id: dict[int, list[MarkerDetection]] = {}
    for d in dets:
        if d.id not in declared:
            out.unknown_ids.add(d.id)
            continue
        by_id.setdefault(d.id, []).append(d)
    keep: dict[int, MarkerDetection] = {}
    for mid, ds in sorted(by_id.items()):
        if len(ds) > 1:
            out.warnings.append(
                f"{name}: marker {mid} appears {len(ds)} times in one photo (duplicate "
                "print, or a reflection); ignored in this photo"
            )
            continue
        d = ds[0]
        if refine == "edges" and require_refined and not d.refined:
            why = "; ".join(d.notes) or "edge fit failed"
            out.warnings.append(
                f"{name}: marker {mid} not measurable ({why}) — partly occluded or at the "
                "border?; ignored in this photo"
            )
            continue
        if d.edge_rms is not None and d.edge_rms > EDGE_RMS_MAX:
            out.warnings.append(
                f"{name}: marker {mid} edges do not fit a clean square (residual "
                f"{d.edge_rms:.0%} of contrast: occluded or damaged?); ignored in this photo"
            )
            continue
        keep[mid] = d
    blurs = [d.blur_px for d in keep.values() if d.blur_px is not None]
    if blurs and float(np.median(blurs)) > BLUR_WARN_PX:
        out.warnings.append(
            f"{name}: blurred photo (edge blur {np.median(blurs):.1f} px); used, with "
            "correspondingly larger uncertainty"
        )
    if not keep:
        return None
    return ImageObservations(name=name, calib=calib, detections=keep)
