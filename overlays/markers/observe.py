"""Detect the site's markers in every photo of an epoch.

Each photo is read, its camera resolved (`cameras.py`), and its markers detected with
edge-refined corners (`reconstruct.detect`). What cannot be used is said, and the
rest of the epoch goes on: an unreadable photo, an unknown camera, an id not declared
in site.toml (reported, ignored), an id seen twice in one photo (both dropped: which
one is the real marker?), a marker whose edges could not be fitted (partly occluded,
at the image border: dropped, its corners would be biased), a blurred photo (warned),
an overexposed one (marker whites clipped: corners corrected by the border width,
`reconstruct.refine.correct_clipped`, or dropped where the marker is too small for
that; one line per epoch says how many).

Edges are fitted in linear light. The camera's response (`reconstruct.tone`) is
the one declared in site.toml (`response` of the camera), checked on the markers'
own borders; else the reference epoch's, checked likewise; else measured on this
epoch's markers (`reconstruct.detect.estimate_response`). The edges are fitted
again with it: a wrong response makes every black square look small (or large),
by a fraction of the blur — 1 % for a linear photo decoded as sRGB. A declared or
kept response the markers contradict, and a measured one at the edge of its
family, are warnings that say what to do.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fortezza.config import SiteConfig
from fortezza.errors import UserError
from fortezza.progress import track
from fortezza.site import SiteFolder
from overlays.markers.calibrate import CameraCalibration
from overlays.markers.cameras import CameraResolver, exif_make_model, match_camera
from reconstruct.detect import (
    CLIPPED_FRACTION,
    EDGE_OFFSET_FLOOR_PX,
    MarkerDetection,
    MarkerPatches,
    Refine,
    ResponseEstimate,
    aruco_dictionary,
    detect_markers,
    estimate_response,
    refit,
)
from reconstruct.tone import SRGB, Response, parse_response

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
    no_camera: list[str] = field(default_factory=list)
    """Photos skipped because their camera has no usable intrinsics, with why."""
    tone: dict[str, dict] = field(default_factory=dict)
    """Per camera (EXIF make and model): the response used ({"label", "gamma",
    "contrast", "curve_file"}, its "sigma" of the contrast, "source": "declared" |
    "reference epoch" | "measured" | "given" | "sRGB (not measurable here)"), its
    "edge_shift_sigma_px" allowance, and what this epoch's markers said
    ("edge_shift_px" left ± "edge_shift_se_px", "edge_shift_se_photos_px" and
    "photo_spread_px", `reconstruct.tone.between_photos_se`, "edge_shift_se_mix_px",
    "change_shift_sigma_px" against the reference epoch, "n_samples",
    "srgb_edge_shift_px", "tried")."""


@dataclass(kw_only=True)
class _Raw:
    path: Path
    name: str
    gray: MarkerPatches
    """The pixels around its markers (the photo itself is not kept)."""
    calib: CameraCalibration
    camera: str
    declared: Response | None
    """The response site.toml declares for its camera."""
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
    tone_contrast: float | Response | None = None,
    tone_reference: dict[str, dict] | None = None,
) -> EpochObservations:
    """Detections of the declared markers in every photo of `epoch`.

    tone_contrast: the cameras' response for every photo (`reconstruct.tone.Response`,
    or a contrast term on sRGB), bypassing site.toml's and the measurement; None
    checks or measures it per camera (module docstring). tone_reference: the `tone`
    of the reference epoch: a camera's curve found there is kept unless this epoch's
    markers contradict it (a changed picture style), so that the changes between
    epochs do not carry the measurement noise of two curves.
    """
    photos = site.epoch_photos(epoch)
    root = site.photos_dir / epoch
    declared = {m.id for m in cfg.markers.list}
    out = EpochObservations(epoch=epoch, n_images=len(photos))
    raws: list[_Raw] = []
    for path in track(photos, f"markers {epoch}", show=show_progress):
        name = path.relative_to(root).as_posix()
        raw = _detect_one(site, path, name, cfg, resolver, refine, out, tone_contrast)
        if raw is not None:
            raws.append(raw)
    if refine == "edges" and tone_contrast is None:
        _correct_tone(raws, cfg, out, tone_reference or {})
    elif refine == "edges":
        given = _as_response(tone_contrast)
        out.tone = {"*": {**given.to_json(), "sigma": 0.0, "source": "given"}}
    clip = _ClipCount()
    rms_max = _edge_rms_limit(raws, declared, out)
    for raw in raws:
        obs = _select(raw, declared, refine, require_refined, out, clip, rms_max)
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


def _as_response(r: float | Response | None) -> Response:
    return r if isinstance(r, Response) else SRGB.with_contrast(float(r or 0.0))


def _detect_one(
    site: SiteFolder,
    path: Path,
    name: str,
    cfg: SiteConfig,
    resolver: CameraResolver,
    refine: Refine,
    out: EpochObservations,
    given: float | Response | None,
) -> _Raw | None:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        out.warnings.append(f"{name}: not a readable image, skipped")
        return None
    h, w = img.shape
    calib = resolver.resolve(path, w, h)
    if isinstance(calib, str):
        out.warnings.append(f"{name}: {calib}; skipped")
        out.no_camera.append(f"{name}: {calib}")
        return None
    mm = exif_make_model(path)
    cam_cfg = match_camera(cfg, mm, w, h)
    declared = parse_response(cam_cfg.response, site.root) if cam_cfg and cam_cfg.response else None
    dets = detect_markers(
        img,
        cfg.markers.dictionary,
        refine=refine,
        camera_matrix=calib.camera_matrix,
        dist_coeffs=calib.dist_coeffs,
        response=_as_response(given) if given is not None else (declared or SRGB),
    )
    cam = mm or f"{w}x{h}"
    patches = MarkerPatches(img, dets)
    return _Raw(
        path=path, name=name, gray=patches, calib=calib, camera=cam, dets=dets, declared=declared
    )


def _correct_tone(
    raws: list[_Raw], cfg: SiteConfig, out: EpochObservations, reference: dict[str, dict]
) -> None:
    """Check or measure each camera's response on its photos' markers; refit with it."""
    d = aruco_dictionary(cfg.markers.dictionary)
    declared_ids = {m.id for m in cfg.markers.list}
    for cam in sorted({r.camera for r in raws}):
        mine = [r for r in raws if r.camera == cam]
        views = [
            (
                r.gray,
                [x for x in r.dets if x.id in declared_ids],
                r.calib.camera_matrix,
                r.calib.dist_coeffs,
            )
            for r in mine
        ]
        declared = {r.declared for r in mine} - {None}
        if len(declared) > 1:
            raise UserError(
                f"photos of {cam} match cameras declaring different responses "
                f"({', '.join(sorted(x.label for x in declared if x))}); give each "
                "camera its own make_model or image size"
            )

        def run(given: Response | None, views: list = views) -> ResponseEstimate:
            return estimate_response(views, d, edge_floor_px=EDGE_OFFSET_FLOOR_PX, given=given)

        ref = reference.get(cam)
        est, source, shift_sigma = _choose_response(cam, next(iter(declared), None), ref, run, out)
        resp = est.response
        out.tone[cam] = {
            **resp.to_json(),
            "sigma": est.contrast_sigma if np.isfinite(est.contrast_sigma) else None,
            "source": source,
            "edge_shift_sigma_px": shift_sigma,
            "change_shift_sigma_px": _change_shift_sigma(est, source, shift_sigma, ref),
            "edge_shift_px": est.edge_shift_px if est.measured else None,
            "edge_shift_se_px": est.edge_shift_se_px if est.measured else None,
            "edge_shift_se_photos_px": est.edge_shift_se_photos_px if est.measured else None,
            "photo_spread_px": est.photo_spread_px if est.measured else None,
            "edge_shift_se_mix_px": est.edge_shift_se_mix_px if est.measured else None,
            "n_samples": est.n_samples,
            "srgb_edge_shift_px": est.shift_px_srgb,
            "tried": [list(t) for t in est.tried],
        }
        if est.measured and est.photo_spread_px > MIXED_SPREAD_PX:
            out.warnings.append(
                f"{cam}: the photos disagree about the response — their edges shift by "
                f"±{est.photo_spread_px:.3f} px from photo to photo with {resp.label} (one "
                f"picture style gives under {MIXED_SPREAD_PX:g}): mixed picture styles or "
                "file types (JPEG and linear TIFF) in this epoch?; the changes' σ carry the "
                "spread — shoot an epoch with one setting, or give each kind of photo its "
                "own camera entry with its `response`"
            )
        logger.info(
            "%s: response %s (%s); edges shift %+.4f ± %.4f px with it, %d border runs",
            cam, resp.label, source, est.edge_shift_px, est.edge_shift_se_px, est.n_samples,
        )  # fmt: skip
        for r in mine:
            if any(x.response != resp for x in r.dets):
                K, dist = r.calib.camera_matrix, r.calib.dist_coeffs
                r.dets = refit(r.gray, r.dets, d, K, dist, resp, EDGE_OFFSET_FLOOR_PX)


def _reference_response(ref: dict) -> Response | None:
    """The response a reference epoch's `tone` entry recorded (None if none)."""
    if ref.get("curve_file") or ref.get("contrast") is None:
        return None  # a curve file is declared in site.toml, not kept from an epoch
    if str(ref.get("source", "")).startswith("sRGB (not"):
        return None
    g = ref.get("gamma")
    return Response(gamma=float(g) if g is not None else None, contrast=float(ref["contrast"]))


def _choose_response(
    cam: str,
    declared: Response | None,
    ref: dict | None,
    run: Callable[[Response | None], ResponseEstimate],
    out: EpochObservations,
) -> tuple[ResponseEstimate, str, float | None]:
    """(estimate, source, edge-shift allowance px): the declared response, checked;
    else the reference epoch's unless this epoch's markers contradict it; else this
    epoch's own measurement."""
    if declared is not None:
        est = run(declared)
        if est.measured and not est.fits:
            out.warnings.append(
                f"{cam}: the markers do not fit the declared response {declared.label!r} "
                f"(edges shift {est.edge_shift_px:+.3f} ± {est.edge_shift_se_px:.3f} px into "
                "the black: squares look "
                f"{'small' if est.edge_shift_px > 0 else 'large'}); its distances carry that "
                "in their σ — remove `response` from the camera in site.toml to have it "
                "measured, or check the curve file / the camera's picture style"
            )
        return est, "declared", est.edge_shift_sigma_px
    ref_resp = _reference_response(ref) if ref else None
    if ref_resp is not None and ref is not None:
        est = run(ref_resp)
        allowance = ref.get("edge_shift_sigma_px")
        change, sigma = _shift_change(est, ref)
        if not est.measured or abs(change) <= max(STYLE_CHANGE_Z * sigma, STYLE_CHANGE_MIN_PX):
            return est, "reference epoch", allowance
        new = run(None)
        out.warnings.append(
            f"{cam}: the markers do not fit the reference epoch's response "
            f"({ref_resp.label}: edges shift {change:+.3f} ± {sigma:.3f} px more than "
            f"there, {abs(change) / sigma:.1f}σ): picture style changed?; this epoch's own "
            f"({new.response.label}) is used — keep one picture style for the whole "
            "survey, or declare `response` for the camera in site.toml"
        )
        _warn_bound(cam, new, out)
        return new, "measured", new.edge_shift_sigma_px
    est = run(None)
    if not est.measured:
        return est, "sRGB (not measurable here)", None
    _warn_bound(cam, est, out)
    return est, "measured", est.edge_shift_sigma_px


MIXED_SPREAD_PX = 0.04
"""Photo-to-photo spread of the edge shift (`tone.between_photos_se`'s τ) above which
an epoch's photos are said to disagree about the response: one picture style leaves
0–0.009 px where the curve has its shape, 0.02–0.032 px where it is reduced (the
filmic world reduced to a power law); a mix of styles or file types leaves their
difference (0.05–0.4 px)."""
STYLE_CHANGE_Z = 3.0
"""A later epoch's markers contradict the reference epoch's response (a changed
picture style) when their edge shift with it differs from the reference's own by
more than this many σ of the difference (`_shift_change`)."""
STYLE_CHANGE_MIN_PX = 0.005
"""... and by more than this (0.03 % of a 33 px square: no effect worth a warning)."""


def _se_photos(t: dict[str, Any] | ResponseEstimate) -> float:
    """σ of an epoch's edge shift as a property of the camera (between photos); a
    record written before it was kept has only the runs' σ."""
    if isinstance(t, ResponseEstimate):
        return float(t.edge_shift_se_photos_px)
    v = t.get("edge_shift_se_photos_px", t.get("edge_shift_se_px"))
    return float("inf") if v is None else float(v)


def _shift_change(est: ResponseEstimate, ref: dict[str, Any]) -> tuple[float, float]:
    """How much more the edges shift with the reference epoch's response in this
    epoch than in the reference epoch itself, px, and the σ of that difference: both
    epochs' σ between photos (`tone.between_photos_se`), so that a curve reduced
    from another shape (whose shift follows each photo's exposure and blur) does not
    pass for a changed picture style, while a real change (0.02–0.4 px) does."""
    ref_shift = float(ref.get("edge_shift_px") or 0.0)
    return est.edge_shift_px - ref_shift, float(np.hypot(_se_photos(est), _se_photos(ref)))


def _change_shift_sigma(
    est: ResponseEstimate, source: str, shift_sigma: float | None, ref: dict[str, Any] | None
) -> float | None:
    """σ of the difference between the edge shifts of this epoch's photos and the
    reference epoch's, px: what the response leaves in the changes (a common shift of
    every edge scales the epoch's map by 2·shift/side). With one response in both
    epochs, the part of their shifts that follows the photos (`tone.between_photos_se`'s
    σ_photos: 0 where the curve has the camera's shape, 0.006 px for the filmic world
    at half resolution), not the border measurement's own noise, which does not move
    the corners; with two responses (a changed picture style), both allowances.
    None at the reference epoch, or where nothing was measured."""
    if ref is None or not est.measured:
        return None
    if source == "measured":
        other = ref.get("edge_shift_sigma_px")
        if shift_sigma is None or other is None:
            return None
        return float(np.hypot(shift_sigma, float(other)))
    other_mix = ref.get("edge_shift_se_mix_px")
    return float(np.hypot(est.edge_shift_se_mix_px, float(other_mix or 0.0)))


def _warn_bound(cam: str, est: ResponseEstimate, out: EpochObservations) -> None:
    if est.at_bound or not est.fits:
        out.warnings.append(
            f"{cam}: no response of the family fits the markers ({est.response.label} "
            f"leaves an edge shift of {est.edge_shift_px:+.3f} ± {est.edge_shift_se_px:.3f} "
            "px; its σ carries it): declare the camera's `response` in site.toml (a curve "
            "file, or 'linear' for linear TIFF/RAW conversions) or shoot with a neutral "
            "picture style"
        )


def _edge_rms_limit(raws: list[_Raw], declared: set[int], out: EpochObservations) -> float:
    """The edge residual above which a marker counts as occluded or damaged:
    EDGE_RMS_MAX, or twice the epoch's median where all its markers fit worse (a
    camera's sharpening or a soft lens makes every edge profile differ from the
    blurred step; that misfit is symmetric, leaves the lines where they are and is in
    their covariance, while an occlusion makes one marker stand out)."""
    rms = [d.edge_rms for r in raws for d in r.dets if d.id in declared and d.edge_rms is not None]
    med = float(np.median(rms)) if rms else 0.0
    if 2.0 * med > EDGE_RMS_MAX:
        out.warnings.append(
            f"edge profiles differ from a blurred step on every marker (median residual "
            f"{med:.0%} of contrast: in-camera sharpening?); markers are dropped only above "
            f"{2 * med:.0%} — turn sharpening off for the best corners"
        )
        return 2.0 * med
    return EDGE_RMS_MAX


def _select(
    raw: _Raw,
    declared: set[int],
    refine: Refine,
    require_refined: bool,
    out: EpochObservations,
    clip: _ClipCount,
    rms_max: float = EDGE_RMS_MAX,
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
        if d.edge_rms is not None and d.edge_rms > rms_max:
            out.warnings.append(
                f"{name}: marker {mid} edges do not fit a clean square (residual "
                f"{d.edge_rms:.0%} of contrast, limit {rms_max:.0%}: occluded or "
                "damaged?); ignored in this photo"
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
