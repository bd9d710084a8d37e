"""Detect the site's markers in every photo of an epoch.

Each photo is read, its camera resolved (`cameras.py`), and its markers detected with
edge-refined corners (`reconstruct.detect`). What cannot be used is said, and the
rest of the epoch goes on: an unreadable photo, an unknown camera, an id not declared
in site.toml (reported, ignored), an id seen twice in one photo (both dropped: which
one is the real marker?), a marker whose edges could not be fitted (partly occluded,
at the image border: dropped, its corners would be biased), a blurred photo (warned),
an overexposed one (marker whites clipped: corners corrected by the border width,
`reconstruct.tone.correct_clipped`, or dropped where the marker is too small for
that; one line per epoch says how many).

Edges are fitted in linear light. The camera's tone curve (sRGB plus its picture
style's contrast) is measured once per camera and epoch on the markers' own borders
(`reconstruct.tone.estimate_contrast`) and the edges are fitted again with it: an
uncorrected contrast curve makes every black square look small, by a fraction of
the blur that matters only for markers a few dozen pixels wide.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from fortezza.config import SiteConfig
from fortezza.progress import track
from fortezza.site import SiteFolder
from overlays.markers.calibrate import CameraCalibration
from overlays.markers.cameras import CameraResolver, exif_make_model
from reconstruct.detect import (
    CLIPPED_FRACTION,
    EDGE_OFFSET_FLOOR_PX,
    MarkerDetection,
    Refine,
    _linear,
    aruco_dictionary,
    detect_markers,
    refine_detections,
)
from reconstruct.tone import ContrastEstimate, MarkerPatches, estimate_contrast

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
    tone: dict[str, dict] = field(default_factory=dict)
    """Per camera (EXIF make and model): the tone-curve contrast used
    {"contrast", "sigma", "source": "measured" | "reference epoch" | "given"}, and this
    epoch's own measurement {"measured", "measured_sigma", "n_samples"}."""


@dataclass(kw_only=True)
class _Raw:
    path: Path
    name: str
    gray: MarkerPatches
    """The pixels around its markers (the photo itself is not kept)."""
    calib: CameraCalibration
    camera: str
    dets: list[MarkerDetection]


def observe_epoch(
    site: SiteFolder,
    cfg: SiteConfig,
    epoch: str,
    *,
    resolver: CameraResolver,
    refine: Refine = "edges",
    require_refined: bool = True,
    show_progress: bool = True,
    tone_contrast: float | None = None,
    tone_reference: dict[str, dict] | None = None,
) -> EpochObservations:
    """Detections of the declared markers in every photo of `epoch`.

    tone_contrast: the cameras' tone-curve contrast term (`reconstruct.tone`); None
    measures it on this epoch's markers, per camera. tone_reference: the `tone` of the
    reference epoch: a camera's curve found there is kept unless this epoch's own
    measurement disagrees with it (a changed picture style), so that the changes
    between epochs do not carry the measurement noise of two curves.
    """
    photos = site.epoch_photos(epoch)
    root = site.photos_dir / epoch
    declared = {m.id for m in cfg.markers.list}
    out = EpochObservations(epoch=epoch, n_images=len(photos))
    raws: list[_Raw] = []
    for path in track(photos, f"markers {epoch}", show=show_progress):
        name = path.relative_to(root).as_posix()
        raw = _detect_one(path, name, cfg, resolver, refine, out, tone_contrast or 0.0)
        if raw is not None:
            raws.append(raw)
    if refine == "edges" and tone_contrast is None:
        _correct_tone(raws, cfg, out, tone_reference or {})
    elif refine == "edges":
        out.tone = {"*": {"contrast": tone_contrast, "sigma": 0.0, "source": "given"}}
    clip = _ClipCount()
    for raw in raws:
        obs = _select(raw, declared, refine, require_refined, out, clip)
        if obs is not None:
            out.images.append(obs)
    if clip.photos:
        n_views = sum(len(o.detections) for o in out.images) + clip.dropped
        many = clip.dropped or clip.corrected + clip.dropped > 0.25 * n_views
        out.warnings.append(
            f"{len(clip.photos)} of {len(raws)} photos overexposed (marker whites clipped): "
            f"{clip.corrected} of {n_views} marker views corrected by their border width, "
            f"{clip.dropped} too small to correct and ignored"
            + ("; expose for the markers' white (−⅓ to −1 EV) next time" if many else "")
        )
    return out


@dataclass
class _ClipCount:
    photos: set[str] = field(default_factory=set)
    corrected: int = 0
    dropped: int = 0


def _detect_one(
    path: Path,
    name: str,
    cfg: SiteConfig,
    resolver: CameraResolver,
    refine: Refine,
    out: EpochObservations,
    contrast: float,
) -> _Raw | None:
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
        contrast=contrast,
    )
    cam = exif_make_model(path) or f"{w}x{h}"
    patches = MarkerPatches(img, dets)
    return _Raw(path=path, name=name, gray=patches, calib=calib, camera=cam, dets=dets)


def _correct_tone(
    raws: list[_Raw], cfg: SiteConfig, out: EpochObservations, reference: dict[str, dict]
) -> None:
    """Measure each camera's contrast term on its photos' markers; refit with it."""
    d = aruco_dictionary(cfg.markers.dictionary)
    declared = {m.id for m in cfg.markers.list}
    for cam in sorted({r.camera for r in raws}):
        mine = [r for r in raws if r.camera == cam]
        views = [
            (
                r.gray,
                [x for x in r.dets if x.id in declared],
                r.calib.camera_matrix,
                r.calib.dist_coeffs,
            )
            for r in mine
        ]
        est = estimate_contrast(views, d, edge_floor_px=EDGE_OFFSET_FLOOR_PX)
        ref = reference.get(cam)
        c, sigma, source = _choose_tone(est, ref, cam, out)
        if source == "reference epoch":
            shift_sigma = ref.get("edge_shift_sigma_px") if ref else None
        else:
            shift_sigma = est.edge_shift_sigma_px if source == "measured" else None
        out.tone[cam] = {
            "contrast": c,
            "sigma": sigma,
            "source": source,
            "edge_shift_sigma_px": shift_sigma,
            "measured": est.contrast if np.isfinite(est.sigma) else None,
            "measured_sigma": est.sigma if np.isfinite(est.sigma) else None,
            "n_samples": est.n_samples,
            "srgb_edge_shift_px": est.shift_px_srgb,
            "residual_edge_shift_px": est.residual_shift_px,
        }
        logger.info(
            "%s: tone contrast %.3f (%s); measured here %.3f ± %.3f from %d border runs",
            cam, c, source, est.contrast, est.sigma, est.n_samples,
        )  # fmt: skip
        if c == 0.0:
            continue
        for r in mine:
            K, dist = r.calib.camera_matrix, r.calib.dist_coeffs
            lin = _linear(r.gray, c)
            refit = refine_detections(lin, r.dets, d, K, dist, EDGE_OFFSET_FLOOR_PX)
            r.dets = [replace(x, contrast=c) for x in refit]


def _choose_tone(
    est: ContrastEstimate, ref: dict | None, cam: str, out: EpochObservations
) -> tuple[float, float, str]:
    """(contrast, σ, source): the reference epoch's curve unless this epoch's own
    measurement is 3σ away from it."""
    measured = est.contrast != 0.0 or est.sigma < 0.05
    if ref is not None and ref.get("contrast") is not None:
        cr, sr = float(ref["contrast"]), float(ref.get("sigma") or 0.0)
        if not measured or abs(est.contrast - cr) < 3.0 * np.hypot(est.sigma, sr):
            return cr, sr, "reference epoch"
        out.warnings.append(
            f"{cam}: tone curve differs from the reference epoch's (contrast "
            f"{est.contrast:.3f} ± {est.sigma:.3f} vs {cr:.3f}): picture style changed?; "
            "this epoch's own curve is used"
        )
    if measured:
        return est.contrast, est.sigma, "measured"
    return 0.0, float("nan"), "sRGB (not measurable here)"


def _select(
    raw: _Raw,
    declared: set[int],
    refine: Refine,
    require_refined: bool,
    out: EpochObservations,
    clip: _ClipCount,
) -> ImageObservations | None:
    name, calib = raw.name, raw.calib
    by_id: dict[int, list[MarkerDetection]] = {}
    for d in raw.dets:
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
        if d.refined and d.clipped > CLIPPED_FRACTION:
            clip.photos.add(name)
            if d.clip_shift_px is None:
                clip.dropped += 1  # its corners would be biased small
                continue
            clip.corrected += 1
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
