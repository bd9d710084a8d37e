"""Reinspection viewpoints: where to put the camera to look again at an anomalous area.

For each subject in watch or alert (marker pairs, fine cracks, crackmeters), the area's
location on the wall (site frame) comes from the latest marker map
(``markers/<epoch>.json``), else the surveyed corners or the crack's polyline of
site.toml. The camera looks along the wall's inward normal from a stand-off chosen so
that the ground sample distance (GSD) resolves what must be seen:

    gsd_mm_per_px = standoff_m * 1000 / focal_px        (fronto-parallel view)
    standoff_m    = needed_gsd_mm_per_px * focal_px / 1000

e.g. to see a 0.2 mm crack across 2 px the GSD must be ≤ 0.1 mm/px; a Sony A7R IV with
a 135 mm lens (focal 35 940 px) reaches it at 3.6 m. The stand-off is never below the
safety distance (then the GSD is what that distance allows, and the reason says so)
nor above ``max_standoff_m``.

Frames: positions, targets and normals are metres / unit vectors in the site frame
(ENU when georeferenced, z up). Heading is clockwise from north (+y), degrees;
pitch is the camera's elevation, degrees, negative looking down.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from fortezza.config import Camera, SiteConfig
from fortezza.errors import UserError
from fortezza.site import SiteFolder
from overlays.markers.io import EpochMarkers, MarkerPose
from overlays.markers.io import load_all as load_marker_epochs
from overlays.monitoring.alerts import STATUS_RANK, Status

logger = logging.getLogger(__name__)

SubjectKind = Literal["pair", "crack", "sensor", "survey"]


class NoCameraError(UserError):
    """site.toml has no camera whose optics give a ground sample distance."""


@dataclass(frozen=True, kw_only=True)
class ViewpointConfig:
    """How viewpoints are chosen."""

    min_crack_width_mm: float = 0.2
    """Finest crack width the reinspection must resolve (fine cracks)."""
    px_across_width: float = 2.0
    """Pixels that must span that width: needed GSD = min_crack_width_mm / this."""
    pair_gsd_mm_per_px: float = 0.5
    """GSD needed to re-map a marker pair (a 0.1 m marker then spans 200 px)."""
    safety_distance_m: float = 3.0
    """Closest the camera (drone) may come to the wall."""
    max_standoff_m: float = 30.0
    """Farthest stand-off considered useful."""
    camera_id: str | None = None
    """Camera of site.toml to plan for; None: the one with the finest GSD."""
    statuses: tuple[Status, ...] = ("watch", "alert")
    """Statuses that make an area worth a reinspection."""


@dataclass(frozen=True, kw_only=True)
class Viewpoint:
    """A suggested camera pose for one anomalous area (site frame, metres)."""

    id: str
    """"<kind>-<subject id>", e.g. "pair-27-20"."""
    kind: SubjectKind
    subject_id: str
    status: Status
    target: tuple[float, float, float]
    """The surface point looked at, metres, site frame."""
    normal: tuple[float, float, float]
    """Outward unit normal of the wall at the target, site frame."""
    position: tuple[float, float, float]
    """Camera centre: target + standoff_m × normal, metres, site frame."""
    look_at: tuple[float, float, float]
    """Point the camera looks at (= target)."""
    standoff_m: float
    gsd_mm_per_px: float
    """GSD reached at that stand-off, mm per pixel, on the wall."""
    needed_gsd_mm_per_px: float
    """GSD the reinspection needs."""
    camera_id: str
    heading_deg: float
    """Camera heading, degrees clockwise from north (+y of the site frame)."""
    pitch_deg: float
    """Camera elevation, degrees (negative: looking down)."""
    footprint_m: tuple[float, float]
    """Width × height of the wall area in the image, metres."""
    hfov_deg: float
    """Horizontal field of view of the camera, degrees (for a viewer's camera)."""
    vfov_deg: float
    """Vertical field of view, degrees."""
    reason: str
    """Plain-language why (status, measure) and any compromise made."""
    notes: tuple[str, ...] = field(default_factory=tuple)
    shot: str = ""
    """Which shot of the subject's acquisition set this is (e.g. "6.5 m, az +20°"); ""
    for the subject's own fronto-parallel viewpoint."""
    in_frame: tuple[int, ...] = ()
    """Markers whose four corners fall inside the image (acquisition sets)."""
    photos: int = 1
    """Photos to take here."""

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "kind": self.kind,
            "subject": self.subject_id,
            "status": self.status,
            "target": list(self.target),
            "normal": list(self.normal),
            "position": list(self.position),
            "look_at": list(self.look_at),
            "standoff_m": self.standoff_m,
            "gsd_mm_per_px": self.gsd_mm_per_px,
            "needed_gsd_mm_per_px": self.needed_gsd_mm_per_px,
            "camera_id": self.camera_id,
            "heading_deg": self.heading_deg,
            "pitch_deg": self.pitch_deg,
            "footprint_m": list(self.footprint_m),
            "hfov_deg": self.hfov_deg,
            "vfov_deg": self.vfov_deg,
            "reason": self.reason,
            "notes": list(self.notes),
            "shot": self.shot,
            "in_frame": list(self.in_frame),
            "photos": self.photos,
        }


# --- optics ---------------------------------------------------------------------------


def focal_px(camera: Camera) -> float | None:
    """Focal length in pixels (full resolution), from calibrated params or the lens."""
    if camera.params:
        return float(camera.params[0])
    if camera.focal_length_mm and camera.sensor_width_mm:
        return camera.focal_length_mm * camera.width / camera.sensor_width_mm
    return None


def gsd_mm_per_px(camera: Camera, distance_m: float) -> float:
    """Ground sample distance of a fronto-parallel view at `distance_m`, mm per pixel."""
    f = focal_px(camera)
    if f is None:
        raise UserError(
            f"camera {camera.id!r}: needs focal_length_mm and sensor_width_mm (or params) "
            "to plan viewpoints"
        )
    return distance_m * 1000.0 / f


def standoff_for_gsd(camera: Camera, gsd: float) -> float:
    """Distance (m) at which a fronto-parallel view has GSD `gsd` mm/px."""
    return gsd * gsd_mm_per_px(camera, 1.0) ** -1


def pick_camera(cfg: SiteConfig, camera_id: str | None) -> Camera:
    """The camera named `camera_id`, or the one with the finest GSD."""
    if camera_id is not None:
        for c in cfg.cameras:
            if c.id == camera_id:
                if focal_px(c) is None:
                    break
                return c
        raise UserError(
            f"camera {camera_id!r}: not in site.toml or without focal_length_mm + "
            f"sensor_width_mm (known: {[c.id for c in cfg.cameras]})"
        )
    usable = [c for c in cfg.cameras if focal_px(c) is not None]
    if not usable:
        raise NoCameraError(
            "site.toml: no camera with focal_length_mm and sensor_width_mm (or params): "
            "cannot compute the ground sample distance of a viewpoint"
        )
    return max(usable, key=lambda c: focal_px(c) or 0.0)


def viewpoint_geometry(
    target: np.ndarray,
    normal: np.ndarray,
    *,
    camera: Camera,
    needed_gsd_mm_per_px: float,
    config: ViewpointConfig,
) -> tuple[np.ndarray, float, float, list[str]]:
    """Camera position, stand-off (m), GSD reached (mm/px) and notes for one area.

    `target` (3,) metres and `normal` (3,) unit outward normal, site frame.
    """
    notes = []
    standoff = standoff_for_gsd(camera, needed_gsd_mm_per_px)
    if standoff < config.safety_distance_m:
        standoff = config.safety_distance_m
        reached = gsd_mm_per_px(camera, standoff)
        notes.append(
            f"the safety distance {config.safety_distance_m:g} m limits the GSD to "
            f"{reached:.3g} mm/px (needed {needed_gsd_mm_per_px:.3g}): use a longer lens"
        )
    elif standoff > config.max_standoff_m:
        standoff = config.max_standoff_m
        notes.append(f"stand-off capped at {config.max_standoff_m:g} m")
    n = normal / np.linalg.norm(normal)
    return target + standoff * n, standoff, gsd_mm_per_px(camera, standoff), notes


def xyz(v: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """(x, y, z) floats of a 3-vector (for the records' tuple fields)."""
    x, y, z = (float(c) for c in np.asarray(v, dtype=float).reshape(3))
    return x, y, z


def heading_pitch_deg(position: np.ndarray, look_at: np.ndarray) -> tuple[float, float]:
    """Heading (clockwise from north = +y) and pitch (up positive) of a view, degrees."""
    d = np.asarray(look_at, float) - np.asarray(position, float)
    heading = math.degrees(math.atan2(d[0], d[1])) % 360.0
    pitch = math.degrees(math.atan2(d[2], math.hypot(d[0], d[1])))
    return heading, pitch


# --- where the areas are ---------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _surveyed_pose(cfg: SiteConfig, marker_id: int) -> MarkerPose | None:
    m = cfg.marker(marker_id)
    if m is None or m.surveyed_corners is None:
        return None
    c = np.asarray(m.surveyed_corners, dtype=float)
    return MarkerPose(
        id=marker_id,
        center_site_m=c.mean(axis=0),
        normal_site=_unit(np.cross(c[1] - c[0], c[0] - c[3])),
    )


def marker_poses(site: SiteFolder, cfg: SiteConfig) -> dict[int, MarkerPose]:
    """Site-frame pose of every marker: latest marker map, else surveyed corners."""
    return _Locator(cfg, load_marker_epochs(site)).poses


class _Locator:
    """Site-frame positions and normals of markers, pairs, cracks and sensors."""

    def __init__(self, cfg: SiteConfig, epochs: list[EpochMarkers]) -> None:
        self.cfg = cfg
        self.poses: dict[int, MarkerPose] = {}
        for em in epochs:  # oldest first: the latest map of each marker wins
            self.poses.update(em.poses)
        for m in cfg.markers.list:
            if m.id not in self.poses:
                p = _surveyed_pose(cfg, m.id)
                if p is not None:
                    self.poses[m.id] = p

    def nearest_normal(self, point: np.ndarray, *, within_m: float = 5.0) -> np.ndarray | None:
        best, best_d = None, within_m
        for p in self.poses.values():
            d = float(np.linalg.norm(p.center_site_m - point))
            if d < best_d:
                best, best_d = p.normal_site, d
        return best

    def pair(self, pair_id: str) -> tuple[np.ndarray, np.ndarray] | None:
        pair = next((p for p in self.cfg.pairs if p.id == pair_id), None)
        if pair is None:
            return None
        poses = [self.poses[m] for m in pair.markers if m in self.poses]
        if len(poses) == len(pair.markers):
            target = np.mean([p.center_site_m for p in poses], axis=0)
            return target, _unit(np.sum([p.normal_site for p in poses], axis=0))
        if pair.crack is None:  # a pair declared without a crack: only its markers place it
            return None
        return self.crack(pair.crack, use_pairs=False)

    def crack(
        self, crack_id: str, *, use_pairs: bool = True
    ) -> tuple[np.ndarray, np.ndarray] | None:
        crack = next((c for c in self.cfg.cracks if c.id == crack_id), None)
        if crack is None:
            return None
        target = normal = None
        if crack.polyline:
            pts = np.asarray(crack.polyline, dtype=float)
            target = _polyline_midpoint(pts)
        if use_pairs:
            located = [
                x
                for x in (self.pair(p.id) for p in self.cfg.pairs if p.crack == crack_id)
                if x is not None
            ]
            if located:
                if target is None:
                    target = np.mean([t for t, _ in located], axis=0)
                normal = _unit(np.sum([n for _, n in located], axis=0))
        if target is None:
            return None
        if normal is None:
            normal = self.nearest_normal(target)
        if normal is None and crack.polyline and len(crack.polyline) >= 2:
            # A vertical wall along the polyline: the horizontal perpendicular, turned
            # towards the site's origin side (where the survey stood), is the best guess.
            pts = np.asarray(crack.polyline, dtype=float)
            d = _unit(pts[-1] - pts[0])
            normal = _unit(np.cross(d, [0.0, 0.0, 1.0]))
            if float(np.linalg.norm(normal)) == 0:
                normal = np.array([0.0, -1.0, 0.0])
            if np.dot(normal, -target) < 0:
                normal = -normal
        return (target, normal) if normal is not None else None

    def sensor(self, sensor_id: str) -> tuple[np.ndarray, np.ndarray] | None:
        s = next((x for x in self.cfg.sensors if x.id == sensor_id), None)
        if s is None:
            return None
        target = np.asarray(s.position, dtype=float)
        normal = None
        if s.crack:
            loc = self.crack(s.crack)
            normal = None if loc is None else loc[1]
        if normal is None:
            normal = self.nearest_normal(target)
        return (target, normal) if normal is not None else None


def _polyline_midpoint(pts: np.ndarray) -> np.ndarray:
    if len(pts) == 1:
        return pts[0]
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    half = seg.sum() / 2
    acc = np.concatenate([[0.0], np.cumsum(seg)])
    i = min(int(np.searchsorted(acc, half, side="right")) - 1, len(seg) - 1)
    t = (half - acc[i]) / seg[i] if seg[i] > 0 else 0.0
    return pts[i] + t * (pts[i + 1] - pts[i])


# --- the plan --------------------------------------------------------------------------


def statuses_from_store(site: SiteFolder) -> dict[tuple[str, str], tuple[Status, str]]:
    from overlays.monitoring.store import open_store

    out: dict[tuple[str, str], tuple[Status, str]] = {}
    try:
        store = open_store(site, create=False)
    except UserError as e:
        logger.info("no monitoring store (%s): no anomalous areas known", e)
        return out
    with store:
        for a in store.current():
            key = (a.kind, a.subject_id)
            if key not in out or STATUS_RANK[a.status] > STATUS_RANK[out[key][0]]:
                out[key] = (a.status, a.message or f"{a.quantity} = {a.value:.3g}")
    return out


def plan_viewpoints(
    site: SiteFolder,
    *,
    config: ViewpointConfig = ViewpointConfig(),
    statuses: Mapping[tuple[str, str], Status | tuple[Status, str]] | None = None,
    include_all: bool = False,
) -> list[Viewpoint]:
    """One suggested viewpoint per anomalous area, most severe first.

    Args:
        site: the site folder (site.toml, markers/*.json; monitoring store for statuses).
        config: GSD needs, safety distance, camera.
        statuses: ``{(kind, subject id): status or (status, reason)}`` to use instead of
            the monitoring store's current verdicts (kind: pair, crack, sensor).
        include_all: plan every pair, crack and sensor that can be located, whatever
            its status (a full inspection).

    Returns:
        Viewpoints sorted by status (alert first), then kind and id. Areas that
        cannot be located (no marker map, no polyline, no normal) are logged and
        left out.
    """
    cfg = site.load_config()
    if statuses is None:
        known = statuses_from_store(site)
    else:
        known = {k: v if isinstance(v, tuple) else (v, "") for k, v in statuses.items()}
    if not include_all and not any(v[0] in config.statuses for v in known.values()):
        return []  # nothing anomalous: no camera needed
    camera = pick_camera(cfg, config.camera_id)
    f = focal_px(camera) or 1.0
    locator = _Locator(cfg, load_marker_epochs(site))
    candidates: list[tuple[SubjectKind, str]] = [("pair", p.id) for p in cfg.pairs]
    # A crack watched by pairs is reinspected at its pairs; its own viewpoint is for
    # fine cracks (widths) and cracks without pairs.
    paired = {p.crack for p in cfg.pairs}
    candidates += [
        ("crack", c.id) for c in cfg.cracks if c.kind == "hairline" or c.id not in paired
    ]
    candidates += [("sensor", s.id) for s in cfg.sensors if s.kind in ("crackmeter", "tiltmeter")]
    out = []
    for kind, sid in candidates:
        status, why = known.get((kind, sid), ("normal", ""))
        if not include_all and status not in config.statuses:
            continue
        loc = getattr(locator, kind)(sid)
        if loc is None:
            logger.warning(
                "%s %s: cannot locate it on the wall (no marker map, no polyline)", kind, sid
            )
            continue
        target, normal = loc
        crack = next((c for c in cfg.cracks if c.id == sid), None) if kind == "crack" else None
        if crack is not None and crack.kind == "hairline":
            needed = config.min_crack_width_mm / config.px_across_width
            what = f"see {config.min_crack_width_mm:g} mm across {config.px_across_width:g} px"
        elif kind == "sensor":
            needed = config.pair_gsd_mm_per_px
            what = "inspect the sensor and the crack at it"
        else:
            needed = config.pair_gsd_mm_per_px
            what = "re-map its markers"
        position, standoff, gsd, notes = viewpoint_geometry(
            target, normal, camera=camera, needed_gsd_mm_per_px=needed, config=config
        )
        heading, pitch = heading_pitch_deg(position, target)
        fp = (camera.width * gsd / 1000.0, camera.height * gsd / 1000.0)
        reason = (
            f"{kind} {sid} is {status}"
            + (f" ({why})" if why else "")
            + f"; GSD {needed:.3g} mm/px to {what}"
        )
        if notes:
            reason += "; " + "; ".join(notes)
        out.append(
            Viewpoint(
                id=f"{kind}-{sid}",
                kind=kind,
                subject_id=sid,
                status=status,
                target=xyz(target),
                normal=xyz(normal),
                position=xyz(position),
                look_at=xyz(target),
                standoff_m=float(standoff),
                gsd_mm_per_px=float(gsd),
                needed_gsd_mm_per_px=float(needed),
                camera_id=camera.id,
                heading_deg=heading,
                pitch_deg=pitch,
                footprint_m=fp,
                hfov_deg=math.degrees(2 * math.atan(camera.width / 2 / f)),
                vfov_deg=math.degrees(2 * math.atan(camera.height / 2 / f)),
                reason=reason,
                notes=tuple(notes),
            )
        )
    out.sort(key=lambda v: (-STATUS_RANK[v.status], v.kind, v.subject_id))
    return merge_viewpoints(out)


def merge_viewpoints(
    viewpoints: list[Viewpoint], *, frame_fraction: float = 0.25
) -> list[Viewpoint]:
    """Drop a viewpoint whose target another (more severe, earlier) one already frames.

    A target within `frame_fraction` of the image footprint of a kept viewpoint with
    the same or finer GSD is seen from there: its reason joins the kept one's.
    """
    kept: list[Viewpoint] = []
    for v in viewpoints:
        host = None
        for i, k in enumerate(kept):
            d = float(np.linalg.norm(np.asarray(v.target) - np.asarray(k.target)))
            if k.gsd_mm_per_px <= v.needed_gsd_mm_per_px * 1.0001 and d <= frame_fraction * min(
                k.footprint_m
            ):
                host = i
                break
        if host is None:
            kept.append(v)
        else:
            k = kept[host]
            kept[host] = dataclasses.replace(
                k, reason=k.reason + f"; also frames {v.kind} {v.subject_id} ({v.status})"
            )
    return kept
