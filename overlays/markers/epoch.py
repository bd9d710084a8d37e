"""One epoch: observations → marker map → site frame → pair measures → `EpochMarkers`.

`measure_epoch` never raises for bad data: an epoch without usable photos or markers
comes back as an "n.a." record whose `reason` says why. The record is written by
`io.write_epoch` (markers/<epoch>.json).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from fortezza.config import SiteConfig
from fortezza.site import SiteFolder
from overlays.markers.choices import ReferenceMap
from overlays.markers.io import (
    ByDistance,
    CrackFrameAxes,
    EpochMarkers,
    MarkerEntry,
    PairEntry,
    PoseCovariance,
    RegistrationEntry,
    RelativeTo,
)
from overlays.markers.maps import MarkerMap, build_map
from overlays.markers.measures import crack_frame, pair_measure, registered_pair_measure
from overlays.markers.observe import EpochObservations, ImageObservations
from overlays.markers.register import (
    Registration,
    register_epoch,
    register_reference,
)
from overlays.markers.sfm_map import compare_maps, sfm_cameras, triangulate_map

logger = logging.getLogger(__name__)

TONE_EDGE_SHIFT_PX = 0.006
"""Systematic σ of every edge's position, px, left by the camera's tone curve, where
the curve's own allowance is not known (`tone["edge_shift_sigma_px"]` of the epoch,
measured with the curve: c's σ through the edges' slope per unit c, with the shift
left over, doubled for curves outside the one-parameter family): with plain sRGB a
picture-style contrast curve shifts black/white edges by up to ~0.02 px (0.14 % size
at 25 px on the sample site), a measured curve typically leaves ~0.003 px. The shift
scales absolute distances by 2·shift/side and cancels in the changes between epochs
(same camera, same curve, same markers), so only the absolute distances carry it."""


def _edge_shift_px(tone: dict[str, dict]) -> float:
    """The tone curve's edge-shift allowance of an epoch, px (the largest over its
    cameras; TONE_EDGE_SHIFT_PX where one is not known)."""
    vals = [t.get("edge_shift_sigma_px") for t in tone.values()]
    if not vals:
        return TONE_EDGE_SHIFT_PX
    return max(TONE_EDGE_SHIFT_PX if v is None else float(v) for v in vals)


def _change_shift_px(tone: dict[str, dict]) -> float | None:
    """σ of the difference between an epoch's edge shift and the reference epoch's
    (`observe._change_shift_sigma`), px, the largest over its cameras; None at the
    reference epoch or where it was not measured."""
    vals = [t.get("change_shift_sigma_px") for t in tone.values()]
    known = [float(v) for v in vals if v is not None]
    return max(known) if known else None


def _scale_side_px(images: list[ImageObservations], ids: tuple[int, ...]) -> float | None:
    """The side in pixels that a common edge shift δ scales the map by 2δ/side with:
    the sides weighted as the scale information they carry (∝ side², so Σs²/Σs)."""
    sides = np.array(
        [
            float(np.mean(np.linalg.norm(c - np.roll(c, -1, 0), axis=1)))
            for im in images
            for m in ids
            if m in im.detections
            for c in [im.detections[m].corners_px]
        ]
    )
    return float(np.sum(sides**2) / np.sum(sides)) if len(sides) else None


def _side_px(images: list[ImageObservations], ids: tuple[int, ...]) -> float | None:
    sides = [
        float(np.mean(np.linalg.norm(c - np.roll(c, -1, 0), axis=1)))
        for im in images
        for m in ids
        if m in im.detections
        for c in [im.detections[m].corners_px]
    ]
    return float(np.median(sides)) if sides else None


def _with_tone(
    distance_mm: float, sigma_mm: float, side_px: float | None, shift_px: float
) -> float:
    if not side_px:
        return sigma_mm
    return float(np.hypot(sigma_mm, distance_mm * 2 * shift_px / side_px))


DISTANCE_GROUP_SPREAD = 1.3
"""A group of photos whose farthest/nearest camera-to-pair distance exceeds this is
split at its largest (relative) gap, recursively: the 3 / 6.5 / 9 m photos of the
study come apart, and a survey whose distances spread continuously is cut where the
gaps are widest."""


@dataclass(kw_only=True)
class SiteMap:
    """An epoch's map in the site frame (what later epochs need of the reference)."""

    T_site_marker: dict[int, np.ndarray]
    cov_site: dict[tuple[int, int], np.ndarray]
    """(12, 12) joint pose covariance per pair (ref, mov), translations in site axes."""
    source: str = "none"
    """How the reference epoch was put into the site frame (register.py)."""
    cov_all: np.ndarray | None = None
    """Joint pose covariance of every marker (order `cov_all_ids`), site axes."""
    cov_all_ids: list[int] = field(default_factory=list)


def _rotate_cov(cov: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Pose covariance blocks [δrot (body), t (map)] → translations in site axes."""
    k = cov.shape[0] // 6
    G = np.zeros_like(cov)
    for i in range(k):
        G[6 * i : 6 * i + 3, 6 * i : 6 * i + 3] = np.eye(3)
        G[6 * i + 3 : 6 * i + 6, 6 * i + 3 : 6 * i + 6] = R
    return G @ cov @ G.T


def na_epoch(obs: EpochObservations, reason: str) -> EpochMarkers:
    """An epoch where nothing could be measured (the photos' warnings kept)."""
    return EpochMarkers.not_available(
        obs.epoch,
        reason,
        n_images=obs.n_images,
        unknown_ids=sorted(obs.unknown_ids),
        warnings=obs.warnings,
    )


def distance_groups(values: list[tuple[float, str]]) -> list[list[tuple[float, str]]]:
    values = sorted(values)
    if len(values) < 2 or values[-1][0] <= values[0][0] * DISTANCE_GROUP_SPREAD:
        return [values] if values else []
    logs = np.log([v[0] for v in values])
    cut = int(np.argmax(np.diff(logs))) + 1
    return distance_groups(values[:cut]) + distance_groups(values[cut:])


def by_distance(
    images: list[ImageObservations],
    mmap: MarkerMap,
    pair: tuple[int, int],
    sizes: dict[int, float],
    shift_px: float = TONE_EDGE_SHIFT_PX,
) -> tuple[ByDistance, ...]:
    """The pair distance from each distance group of photos separately."""
    a, b = pair
    per_image = [
        (0.5 * (mmap.depth_m[(im.name, a)] + mmap.depth_m[(im.name, b)]), im.name)
        for im in images
        if (im.name, a) in mmap.depth_m and (im.name, b) in mmap.depth_m
    ]
    out = []
    byname = {im.name: im for im in images}
    for g in distance_groups(per_image):
        sub = [
            ImageObservations(
                name=n,
                calib=byname[n].calib,
                detections={k: byname[n].detections[k] for k in (a, b)},
            )
            for _, n in g
        ]
        m = build_map(sub, sizes, gauge_preference=[a], min_images=1, init=mmap, sigma0=mmap.sigma0)
        distance_mm = sigma_mm = None
        if m is not None and a in m.T_map_marker and b in m.T_map_marker:
            ca, cb = m.T_map_marker[a][:3, 3], m.T_map_marker[b][:3, 3]
            u = (cb - ca) / np.linalg.norm(cb - ca)
            C = m.marker_cov([a, b])
            Jd = np.r_[np.zeros(3), -u, np.zeros(3), u]
            distance_mm = float(np.linalg.norm(cb - ca) * 1e3)
            sigma_mm = _with_tone(
                distance_mm,
                float(np.sqrt(max(Jd @ C @ Jd, 0)) * 1e3),
                _side_px(sub, (a, b)),
                shift_px,
            )
        out.append(
            ByDistance(
                distance_m=round(float(np.median([d for d, _ in g])), 2),
                n_images=len(g),
                distance_mm=distance_mm,
                distance_sigma_mm=sigma_mm,
            )
        )
    return tuple(out)


@dataclass(frozen=True, kw_only=True)
class _Mapped:
    """An epoch's marker map in the site frame: what its pairs are measured from."""

    mmap: MarkerMap
    reg: Registration
    T_site: dict[int, np.ndarray]
    """Marker poses, site frame."""
    sizes: dict[int, float]
    images: list[ImageObservations]
    """The photos of the map (detections of markers seen twice or more)."""
    shift_px: float
    """The tone curve's edge-shift allowance (`_edge_shift_px`)."""
    change_shift_px: float | None = None
    """σ of the edge shift's difference from the reference epoch's (`_change_shift_px`)."""

    def cov(self, ids: list[int]) -> np.ndarray:
        """Joint pose covariance of `ids`, translations in site axes."""
        return _rotate_cov(self.mmap.marker_cov(ids), self.reg.T_site_map[:3, :3])


def _multi_view(obs: EpochObservations) -> tuple[list[ImageObservations], list[int]]:
    """The photos with their detections of markers seen in two photos or more, and the
    markers seen in one photo only."""
    counts: dict[int, int] = {}
    for im in obs.images:
        for mid in im.detections:
            counts[mid] = counts.get(mid, 0) + 1
    images = [
        ImageObservations(
            name=im.name,
            calib=im.calib,
            detections={k: d for k, d in im.detections.items() if counts[k] >= 2},
        )
        for im in obs.images
    ]
    return [im for im in images if im.detections], sorted(m for m, c in counts.items() if c == 1)


def measure_epoch(
    site: SiteFolder,
    cfg: SiteConfig,
    obs: EpochObservations,
    *,
    reference: SiteMap | None,
    is_reference: bool,
    ref_source: str | None = None,
    reference_map: ReferenceMap = "markers",
) -> tuple[EpochMarkers, SiteMap | None]:
    """The record of markers/<epoch>.json, and the site-frame map (None if n.a.).

    reference_map: for the reference epoch, "markers" uses the marker-only map (the
    same estimator as every later epoch) and "sfm" the triangulation from the SfM
    poses of model/sparse (`sfm_map.py`); either way, when the photos are in
    model/sparse the other one is computed too and written as a cross-check
    ("sfm_triangulation"). docs/markers.md has the measurements behind the default.
    """
    if obs.n_images == 0:
        return na_epoch(obs, "no photos in this epoch"), None
    if not obs.images:
        why = "no usable photo shows a declared marker"
        if obs.no_camera:
            why = f"{len(obs.no_camera)} of {obs.n_images} photos skipped for their camera " + (
                f"(e.g. {obs.no_camera[0]})"
                + ("" if len(obs.no_camera) == obs.n_images else f"; {why} in the others")
            )
        return na_epoch(obs, why), None
    sizes = {m.id: m.size_m for m in cfg.markers.list}
    images, single = _multi_view(obs)
    warnings = list(obs.warnings)
    if single:
        warnings.append(f"markers {single} seen in one photo only: not mapped")
    stable = [m.id for m in cfg.markers.list if m.stable]
    mmap = build_map(images, sizes, gauge_preference=stable)
    if mmap is None or len(mmap.T_map_marker) < 1:
        na = na_epoch(obs, "no marker seen in two or more photos")
        return replace(na, single_view_ids=tuple(single), warnings=tuple(warnings)), None
    warnings += mmap.dropped
    warnings += [
        f"no calibration: {src} (run `fortezza calibrate` for a better one)"
        for src in mmap.self_calibration_sigma
    ]
    sfm_check = None
    if is_reference:
        mmap, sfm_check = _reference_map(site, cfg, images, sizes, mmap, reference_map)
        if sfm_check is not None and reference_map == "sfm" and not sfm_check["used"]:
            warnings.append("no photo registered in model/sparse: marker-only map used")
    if is_reference or reference is None:
        reg = register_reference(site, cfg, mmap, obs.epoch)
    else:
        reg = register_epoch(mmap, reference.T_site_marker, sizes, set(stable))
    warnings += reg.warnings
    m = _Mapped(
        mmap=mmap,
        reg=reg,
        T_site={i: reg.T_site_map @ T for i, T in mmap.T_map_marker.items()},
        sizes=sizes,
        images=images,
        shift_px=_edge_shift_px(obs.tone),
        change_shift_px=None if is_reference else _change_shift_px(obs.tone),
    )
    # the polylines are in the site frame: meaningless when the map is not in it
    site_frame_known = (ref_source or reg.source) != "none"
    polylines = {c.id: c.polyline for c in cfg.cracks} if site_frame_known else {}
    measured = [
        _measure_pair(
            p.id,
            p.crack or "",
            p.markers,
            m,
            reference,
            is_reference=is_reference,
            polyline=polylines.get(p.crack or "", ()),
        )
        for p in cfg.pairs
    ]
    all_ids = sorted(m.T_site)
    C_all = m.cov(all_ids)
    record = EpochMarkers(
        epoch=obs.epoch,
        status="ok",
        reason=None,
        n_images=obs.n_images,
        n_images_used=len(mmap.T_cam_map),
        markers=tuple(_marker_entry(m, mid) for mid in all_ids),
        pairs=tuple(entry for entry, _ in measured),
        unknown_ids=tuple(sorted(obs.unknown_ids)),
        single_view_ids=tuple(single),
        warnings=tuple(warnings),
        registration=RegistrationEntry(
            source=reg.source,
            markers=tuple(reg.markers),
            residual_mm=reg.residual_mm,
            scale_ratio=reg.scale_ratio,
            T_site_map=reg.T_site_map,
        ),
        sigma0=mmap.sigma0,
        gauge_marker=mmap.gauge_id,
        camera_sources=tuple(sorted({im.calib.source for im in images})),
        pose_cov_all=PoseCovariance(ids=tuple(all_ids), cov=C_all),
        sfm_triangulation=sfm_check,
    )
    return record, SiteMap(
        T_site_marker=m.T_site,
        cov_site={entry.markers: C for entry, C in measured if C is not None},
        source=reg.source,
        cov_all=C_all,
        cov_all_ids=all_ids,
    )


def _marker_entry(m: _Mapped, mid: int) -> MarkerEntry:
    return MarkerEntry.from_pose(
        id=mid,
        size_m=m.sizes[mid],
        T_site_marker=m.T_site[mid],
        center_cov_mm2=m.cov([mid])[3:, 3:] * 1e6,
        n_images=m.mmap.n_images.get(mid, 0),
        reproj_px=m.mmap.reproj_px.get(mid),
    )


def _measure_pair(
    pair_id: str,
    crack: str,
    markers: tuple[int, int],
    m: _Mapped,
    reference: SiteMap | None,
    *,
    is_reference: bool,
    polyline: tuple[tuple[float, float, float], ...] | list,
) -> tuple[PairEntry, np.ndarray | None]:
    """One pair's entry, and its (12, 12) joint pose covariance in site axes (None
    when one of its markers is not mapped)."""
    a, b = markers
    missing = [i for i in (a, b) if i not in m.T_site]
    if missing:
        reason = f"marker(s) {missing} not mapped in this epoch"
        return PairEntry.unmeasured(id=pair_id, crack=crack, markers=(a, b), reason=reason), None
    C = m.cov([a, b])
    ref = reference if reference is not None and not is_reference else None
    have_ref = (
        ref is not None
        and a in ref.T_site_marker
        and b in ref.T_site_marker
        and (a, b) in ref.cov_site
    )
    T0a = ref.T_site_marker[a] if ref is not None and have_ref else m.T_site[a]
    T0b = ref.T_site_marker[b] if ref is not None and have_ref else m.T_site[b]
    frame = crack_frame(T0a, T0b, polyline)
    stable_used: list[int] = []
    if (
        ref is not None
        and have_ref
        and m.reg.source in ("stable markers", "consensus")
        and ref.cov_all is not None
    ):
        stable_used = [i for i in m.reg.markers if i in ref.cov_all_ids]
    side = _scale_side_px(m.images, (a, b))
    scale_sigma = 2.0 * m.change_shift_px / side if m.change_shift_px and side else 0.0
    relative_to: RelativeTo
    if ref is not None and ref.cov_all is not None and a in stable_used:
        ids = sorted(set(stable_used) | {a, b})
        idx = np.concatenate([np.arange(6) + 6 * ref.cov_all_ids.index(i) for i in ids])
        pm = registered_pair_measure(
            (a, b),
            stable_used,
            m.sizes,
            m.mmap.T_map_marker,
            m.mmap.marker_cov(ids),
            ref.T_site_marker,
            ref.cov_all[np.ix_(idx, idx)],
            frame,
            scale_sigma=scale_sigma,
        )
        relative_to = "stable block"
    else:
        cov0 = ref.cov_site[(a, b)] if ref is not None and have_ref else None
        pm = pair_measure(
            m.T_site[a], m.T_site[b], C, T0a, T0b, cov0, frame, T0a, scale_sigma=scale_sigma
        )
        relative_to = "reference marker"
    known = have_ref or is_reference
    entry = PairEntry(
        id=pair_id,
        crack=crack,
        markers=(a, b),
        relative_to=relative_to,
        distance_mm=pm.distance_mm,
        distance_sigma_mm=_with_tone(
            pm.distance_mm, pm.distance_sigma_mm, _side_px(m.images, (a, b)), m.shift_px
        ),
        delta_distance_mm=pm.delta_distance_mm if known else None,
        delta_distance_sigma_mm=pm.delta_distance_sigma_mm if known else None,
        opening_mm=float(pm.displacement_mm[0]) if known else None,
        sliding_mm=float(pm.displacement_mm[1]) if known else None,
        out_of_plane_mm=float(pm.displacement_mm[2]) if known else None,
        displacement_sigma_mm=_vec3(pm.displacement_sigma_mm) if known else None,
        rotation_deg=_vec3(pm.rotation_deg) if known else None,
        rotation_sigma_deg=_vec3(pm.rotation_sigma_deg) if known else None,
        crack_frame=CrackFrameAxes(opening=frame.o, sliding=frame.s, normal=frame.n),
        by_distance=by_distance(m.images, m.mmap, (a, b), m.sizes, m.shift_px),
        pose_cov=C,
        scale_change_sigma=scale_sigma if known and scale_sigma else None,
        reason=None if known else "reference epoch not available",
    )
    return entry, C


def _vec3(v: np.ndarray) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in v)
    return (x, y, z)


def _reference_map(
    site: SiteFolder,
    cfg: SiteConfig,
    images: list[ImageObservations],
    sizes: dict[int, float],
    mmap: MarkerMap,
    method: ReferenceMap,
) -> tuple[MarkerMap, dict | None]:
    """The reference epoch's map by `method`, and the SfM cross-check (None without
    model/sparse)."""
    T_cam_site = sfm_cameras(site.model_dir / "sparse")
    tri = triangulate_map(images, sizes, T_cam_site) if T_cam_site else None
    if tri is None:
        return mmap, ({"used": False} if T_cam_site else None)
    sfm, scale = tri
    pairs = [(p.id, *p.markers) for p in cfg.pairs]
    check = compare_maps(sfm, mmap, pairs, scale) | {"used": method == "sfm"}
    return (sfm if method == "sfm" else mmap), check


def site_map_from_record(e: EpochMarkers) -> SiteMap | None:
    """The reference epoch's SiteMap back from its record (when it was not recomputed)."""
    if e.status != "ok":
        return None
    allc = e.pose_cov_all
    return SiteMap(
        T_site_marker={m.id: m.T_site_marker for m in e.markers},
        cov_site={p.markers: p.pose_cov for p in e.pairs if p.pose_cov is not None},
        source=e.registration.source if e.registration is not None else "none",
        cov_all=None if allc is None else allc.cov,
        cov_all_ids=[] if allc is None else list(allc.ids),
    )
