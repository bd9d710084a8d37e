"""Acquisition sets: the photos each measuring step needs, as camera viewpoints.

A reinspection is only useful if the photos it brings back can be measured, so each
subject's set is derived from the requirements of the step that will measure it:

* **marker pair** (`fortezza markers`): photos from several distances — the markers
  step groups photos whose camera-to-pair distance spreads by more than
  `overlays.markers.epoch.DISTANCE_GROUP_SPREAD` and measures each group on its own,
  so consecutive distances must differ by more than that ratio — with at least as
  many photos per distance as `overlays.markers.maps.build_map` needs for a map
  (``min_images``), from azimuths spread around the wall's normal (a well-conditioned
  marker map), each framing both markers of the pair and enough *stable* markers for
  the epoch's registration (`overlays.markers.register`);
* **fine crack** (`fortezza cracks`): photos at the GSD that resolves the width
  (`ViewpointConfig.min_crack_width_mm` over `px_across_width` px) with a site marker
  beside the crack in frame, at least `overlays.cracks.reference.find_reference`'s
  ``min_side_px`` wide and no more oblique than its ``max_obliquity_deg``;
* **whole structure** (`fortezza reconstruct`): a façade survey, a grid of
  fronto-parallel views per face at a target GSD with a given overlap.

Then every shot is checked against the model (`safety.Clearance`): the model must
cover the target, the camera must see it, and keep the safety distance (a shot too
close is moved back along its line of sight, its GSD coarsens and a note says so).
"""

from __future__ import annotations

import inspect
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from fortezza.config import Camera, SiteConfig
from fortezza.errors import UserError
from overlays.cracks.reference import find_reference
from overlays.markers.epoch import DISTANCE_GROUP_SPREAD
from overlays.markers.io import MarkerPose
from overlays.markers.maps import build_map
from overlays.missions.safety import TOL_M, Clearance
from overlays.missions.viewpoints import (
    Viewpoint,
    focal_px,
    gsd_mm_per_px,
    heading_pitch_deg,
    standoff_for_gsd,
    xyz,
)
from overlays.scene.geometry import look_at_axes

logger = logging.getLogger(__name__)

MIN_IMAGES_PER_MAP: int = inspect.signature(build_map).parameters["min_images"].default
"""Photos the markers step needs for a marker map (its `build_map` default)."""
REFERENCE_MIN_SIDE_PX: float = inspect.signature(find_reference).parameters["min_side_px"].default
"""Smallest side of the close-up's reference marker, px (the cracks step's default)."""
REFERENCE_MAX_OBLIQUITY_DEG: float = (
    inspect.signature(find_reference).parameters["max_obliquity_deg"].default
)


@dataclass(frozen=True, kw_only=True)
class AcquisitionConfig:
    """How each subject's set of shots is laid out."""

    pair_distances_m: tuple[float, ...] = (3.0, 6.5, 9.0)
    """Camera-to-pair distances, metres (the Livorno study's 3 / 6.5 / 9 m)."""
    pair_azimuths_deg: tuple[float, ...] = (-20.0, 0.0, 20.0)
    """Azimuths around the wall's normal at each distance, degrees (one photo each)."""
    pair_elevation_deg: float = 8.0
    """Elevation of the off-normal shots, alternately up and down, degrees."""
    min_stable_in_frame: int = 1
    """Stable markers each pair shot must frame: the epoch's registration
    (`overlays.markers.register`) fits one rigid motion to the stable markers'
    corners, which one marker's four corners already fix; raise it for redundancy.
    Without declared stable markers, markers of other pairs count (register.py's
    consensus)."""
    crack_azimuths_deg: tuple[float, ...] = (-10.0, 0.0, 10.0)
    """Azimuths of the fine-crack shots at the needed GSD, degrees."""
    photos_per_shot: int = 2
    """Photos at each shot (a spare against motion blur)."""
    frame_margin: float = 0.05
    """Fraction of the image, each side, a framed marker must stay clear of."""
    survey_gsd_mm_per_px: float = 2.0
    """GSD of the full re-survey, mm/px."""
    survey_overlap: float = 0.7
    """Overlap between neighbouring survey photos (both directions)."""
    cover_tol_m: float = 0.3
    """A target farther than this from the mesh is not covered by the model."""


def check_pair_distances(config: AcquisitionConfig) -> None:
    """Raise unless the pair distances make separate groups for the markers step."""
    d = sorted(config.pair_distances_m)
    if not d or min(d) <= 0:
        raise UserError("pair_distances_m: give at least one positive distance")
    for a, b in zip(d[:-1], d[1:], strict=True):
        if b <= a * DISTANCE_GROUP_SPREAD:
            raise UserError(
                f"pair distances {a:g} m and {b:g} m are within the markers step's grouping "
                f"ratio {DISTANCE_GROUP_SPREAD:g}: it would measure them as one group; "
                "spread them further"
            )
    if len(config.pair_azimuths_deg) < MIN_IMAGES_PER_MAP:
        raise UserError(
            f"pair_azimuths_deg: {len(config.pair_azimuths_deg)} shot(s) per distance, the "
            f"markers step needs {MIN_IMAGES_PER_MAP} for a map"
        )


# --- camera geometry -------------------------------------------------------------------


def _frame(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = np.asarray(normal, float) / max(float(np.linalg.norm(normal)), 1e-12)
    t = np.cross([0.0, 0.0, 1.0], n)
    t = t / np.linalg.norm(t) if np.linalg.norm(t) > 1e-9 else np.array([1.0, 0.0, 0.0])
    return n, t, np.cross(n, t)


def direction(normal: np.ndarray, az_deg: float, el_deg: float) -> np.ndarray:
    """Unit vector from the target towards the camera: the normal turned by `az_deg`
    about the wall's vertical and raised by `el_deg`."""
    n, t, u = _frame(normal)
    a, e = math.radians(az_deg), math.radians(el_deg)
    return math.cos(e) * (math.cos(a) * n + math.sin(a) * t) + math.sin(e) * u


def marker_corners(pose: MarkerPose, size_m: float) -> np.ndarray:
    """(4, 3) corners of a marker's square, metres, site frame."""
    _, t, u = _frame(pose.normal_site)
    h = size_m / 2
    c = np.asarray(pose.center_site_m, float)
    return np.array([c + h * (sx * t + sy * u) for sx, sy in ((-1, 1), (1, 1), (1, -1), (-1, -1))])


def project(
    points: np.ndarray, position: np.ndarray, look_at: np.ndarray, camera: Camera
) -> np.ndarray:
    """(N, 2) pixel coordinates of site points in an ideal pinhole camera (NaN behind)."""
    f = focal_px(camera) or 1.0
    R = look_at_axes(position, look_at)
    x = (np.atleast_2d(points) - np.asarray(position, float)) @ R
    z = np.where(x[:, 2] > 1e-6, x[:, 2], np.nan)
    return np.stack([f * x[:, 0] / z + camera.width / 2, f * x[:, 1] / z + camera.height / 2], 1)


def in_frame(uv: np.ndarray, camera: Camera, margin: float) -> bool:
    mx, my = margin * camera.width, margin * camera.height
    return bool(
        np.all(np.isfinite(uv))
        and np.all((uv[:, 0] >= mx) & (uv[:, 0] <= camera.width - mx))
        and np.all((uv[:, 1] >= my) & (uv[:, 1] <= camera.height - my))
    )


def _shot(
    base: Viewpoint,
    *,
    position: np.ndarray,
    look_at: np.ndarray,
    camera: Camera,
    shot: str,
    in_frame_ids: Sequence[int],
    photos: int,
    notes: Sequence[str] = (),
    shot_id: str | None = None,
) -> Viewpoint:
    d = float(np.linalg.norm(np.asarray(look_at) - position))
    gsd = gsd_mm_per_px(camera, d)
    heading, pitch = heading_pitch_deg(position, look_at)
    return replace(
        base,
        id=shot_id or f"{base.id}/" + shot.replace(" ", "").replace("°", ""),
        position=xyz(position),
        look_at=xyz(look_at),
        standoff_m=d,
        gsd_mm_per_px=gsd,
        heading_deg=heading,
        pitch_deg=pitch,
        footprint_m=(camera.width * gsd / 1000.0, camera.height * gsd / 1000.0),
        shot=shot,
        in_frame=tuple(sorted(in_frame_ids)),
        photos=photos,
        notes=base.notes + tuple(notes),
    )


# --- sets per subject ------------------------------------------------------------------


def pair_shots(
    vp: Viewpoint,
    *,
    cfg: SiteConfig,
    poses: dict[int, MarkerPose],
    camera: Camera,
    config: AcquisitionConfig,
    safety_distance_m: float,
) -> list[Viewpoint]:
    """The markers step's shots of one pair: distances × azimuths, framing the pair
    and `min_stable_in_frame` stable markers (the aim moves towards the nearest stable
    markers when the pair alone would leave them out)."""
    pair = next(p for p in cfg.pairs if p.id == vp.subject_id)
    size = {m.id: m.size_m for m in cfg.markers.list}
    corners = {m: marker_corners(poses[m], size[m]) for m in poses if m in size}
    # Declared stable markers register the epoch; without any, register.py takes the
    # largest set that moved rigidly together (consensus): other markers stand in.
    stable = [m.id for m in cfg.markers.list if m.stable and m.id in corners] or [
        m for m in corners if m not in pair.markers
    ]
    target = np.asarray(vp.target, float)
    stable.sort(key=lambda m: float(np.linalg.norm(poses[m].center_site_m - target)))
    out: list[Viewpoint] = []
    for d in sorted(config.pair_distances_m):
        if d < safety_distance_m:
            logger.warning(
                "pair %s: the %g m shots are inside the safety distance %g m: left out",
                pair.id,
                d,
                safety_distance_m,
            )
            continue
        for i, az in enumerate(config.pair_azimuths_deg):
            el = 0.0 if az == 0 else config.pair_elevation_deg * (1 if i % 2 == 0 else -1)
            dirn = direction(np.asarray(vp.normal), az, el)
            best: tuple[np.ndarray, np.ndarray, list[int]] | None = None
            # aim at the pair, then at the pair and the 1, 2, … nearest stable markers
            for k in range(len(stable) + 1):
                ids = [*pair.markers, *stable[:k]]
                if any(m not in corners for m in pair.markers):
                    break
                aim = np.mean([poses[m].center_site_m for m in ids], axis=0)
                pos = aim + d * dirn
                seen = [
                    m
                    for m, c in corners.items()
                    if in_frame(project(c, pos, aim, camera), camera, config.frame_margin)
                ]
                if not all(m in seen for m in pair.markers):
                    break
                n_stable = sum(m in seen for m in stable)
                if best is None or n_stable > sum(m in best[2] for m in stable):
                    best = (pos, aim, seen)
                if n_stable >= config.min_stable_in_frame:
                    break
            if best is None:
                logger.warning(
                    "pair %s: at %g m, az %+g° the pair does not fit in the frame", pair.id, d, az
                )
                continue
            pos, aim, seen = best
            notes = []
            n_stable = sum(m in seen for m in stable)
            if n_stable < config.min_stable_in_frame:
                notes.append(
                    f"{d:g} m, az {az:+.0f}°: only {n_stable} stable marker(s) in frame "
                    f"(want {config.min_stable_in_frame})"
                )
            out.append(
                _shot(
                    vp,
                    position=pos,
                    look_at=aim,
                    camera=camera,
                    shot=f"{d:g} m, az {az:+.0f}°, el {el:+.0f}°",
                    in_frame_ids=seen,
                    photos=config.photos_per_shot,
                    notes=notes,
                )
            )
    return out


def crack_shots(
    vp: Viewpoint,
    *,
    cfg: SiteConfig,
    poses: dict[int, MarkerPose],
    camera: Camera,
    config: AcquisitionConfig,
) -> list[Viewpoint]:
    """The cracks step's shots of one fine crack at `vp`'s stand-off (its GSD), each
    framing the crack and the nearest site marker at ≥ `REFERENCE_MIN_SIDE_PX`."""
    crack = next(c for c in cfg.cracks if c.id == vp.subject_id)
    pts = np.asarray(crack.polyline or [vp.target], float)
    size = {m.id: m.size_m for m in cfg.markers.list}
    target = np.asarray(vp.target, float)
    near = sorted(
        (m for m in poses if m in size),
        key=lambda m: float(np.linalg.norm(poses[m].center_site_m - target)),
    )
    f = focal_px(camera) or 1.0
    out = []
    for az in config.crack_azimuths_deg:
        if abs(az) > REFERENCE_MAX_OBLIQUITY_DEG:
            continue
        dirn = direction(np.asarray(vp.normal), az, 0.0)
        chosen = None
        for m in near[:3]:
            c = marker_corners(poses[m], size[m])
            aim = np.mean(np.vstack([pts, c]), axis=0)
            pos = aim + vp.standoff_m * dirn
            side_px = size[m] * f / float(np.linalg.norm(poses[m].center_site_m - pos))
            ok = side_px >= REFERENCE_MIN_SIDE_PX and in_frame(
                project(np.vstack([pts, c]), pos, aim, camera), camera, config.frame_margin
            )
            if ok:
                chosen = (pos, aim, m)
                break
        notes: list[str] = []
        if chosen is None:
            pos, aim = target + vp.standoff_m * dirn, target
            notes.append(
                "no site marker fits in the frame beside the crack at this GSD: put the "
                "close-up reference marker beside it"
            )
            seen: list[int] = []
        else:
            pos, aim, m = chosen
            seen = [m]
        out.append(
            _shot(
                vp,
                position=pos,
                look_at=aim,
                camera=camera,
                shot=f"{vp.standoff_m:.2f} m, az {az:+.0f}°",
                in_frame_ids=seen,
                photos=config.photos_per_shot,
                notes=notes,
            )
        )
    return out


def survey_camera(cfg: SiteConfig, config: AcquisitionConfig, *, max_standoff_m: float) -> Camera:
    """The camera of site.toml that reaches the survey GSD within `max_standoff_m` with
    the most pixels (fewest photos: a photo covers pixels × GSD whatever the lens)."""
    usable = [
        c
        for c in cfg.cameras
        if focal_px(c) is not None
        and standoff_for_gsd(c, config.survey_gsd_mm_per_px) <= max_standoff_m
    ]
    if not usable:
        raise UserError(
            f"no camera of site.toml reaches {config.survey_gsd_mm_per_px:g} mm/px within "
            f"{max_standoff_m:g} m (needs focal_length_mm and sensor_width_mm, or params)"
        )
    return max(usable, key=lambda c: c.width * c.height)


def survey_shots(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    camera: Camera,
    config: AcquisitionConfig,
    safety_distance_m: float,
    min_face_area_m2: float = 1.0,
    min_camera_height_m: float = 1.0,
) -> list[Viewpoint]:
    """A façade survey of the whole model: per face direction (8 azimuth sectors of
    the triangles' normals, weighted by area), a grid of fronto-parallel shots at
    `survey_gsd_mm_per_px` with `survey_overlap`, rows bottom to top (the camera no
    lower than `min_camera_height_m` above the face's foot). The grid runs on past the
    face's edges so that its edges are in as many photos as its middle."""
    f = focal_px(camera) or 1.0
    d = max(standoff_for_gsd(camera, config.survey_gsd_mm_per_px), safety_distance_m)
    gsd = gsd_mm_per_px(camera, d)
    v, fc = np.asarray(vertices, float), np.asarray(faces)
    tri = v[fc]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    n = cr / np.maximum(2 * area, 1e-12)[:, None]
    horiz = np.hypot(n[:, 0], n[:, 1])
    az = np.degrees(np.arctan2(n[:, 0], n[:, 1])) % 360
    sector = np.round(az / 45.0).astype(int) % 8
    wall = horiz > 0.5
    out: list[Viewpoint] = []
    w_img, h_img = camera.width * gsd / 1000.0, camera.height * gsd / 1000.0
    step_w, step_h = w_img * (1 - config.survey_overlap), h_img * (1 - config.survey_overlap)
    for s in range(8):
        sel = wall & (sector == s)
        if area[sel].sum() < min_face_area_m2:
            continue
        normal = np.sum(n[sel] * area[sel, None], axis=0)
        normal[2] = 0
        normal /= np.linalg.norm(normal)
        _, t, _ = _frame(normal)
        c = tri[sel].reshape(-1, 3)
        along = c @ t
        off = float(np.percentile(c @ normal, 95))
        z0, z1 = float(c[:, 2].min()), float(c[:, 2].max())
        a0, a1 = float(along.min()), float(along.max())
        cols = _centres(a0, a1, step_w, w_img)
        rows = _centres(z0, z1, step_h, h_img)
        rows = np.unique(np.maximum(rows, z0 + min_camera_height_m))
        for r, z in enumerate(rows):
            for k, a in enumerate(cols if r % 2 == 0 else cols[::-1]):
                target = a * t + off * normal
                target[2] = z
                pos = target + d * normal
                heading, pitch = heading_pitch_deg(pos, target)
                out.append(
                    Viewpoint(
                        id=f"survey/{s * 45:03d}/{r + 1}-{k + 1}",
                        kind="survey",
                        subject_id=f"face {s * 45:03d}°",
                        status="normal",
                        target=xyz(target),
                        normal=xyz(normal),
                        position=xyz(pos),
                        look_at=xyz(target),
                        standoff_m=d,
                        gsd_mm_per_px=gsd,
                        needed_gsd_mm_per_px=config.survey_gsd_mm_per_px,
                        camera_id=camera.id,
                        heading_deg=heading,
                        pitch_deg=pitch,
                        footprint_m=(camera.width * gsd / 1000.0, camera.height * gsd / 1000.0),
                        hfov_deg=math.degrees(2 * math.atan(camera.width / 2 / f)),
                        vfov_deg=math.degrees(2 * math.atan(camera.height / 2 / f)),
                        reason=f"full re-survey at {gsd:.2f} mm/px, overlap "
                        f"{config.survey_overlap:.0%}",
                        shot=f"row {r + 1}, column {k + 1}",
                        photos=1,
                    )
                )
    return out


def _centres(lo: float, hi: float, step: float, size: float) -> np.ndarray:
    """Photo centres every `step` so that each point of [lo, hi] is in ⌊size/step⌋
    photos of width `size`, edges included."""
    first, last = lo + step - size / 2, hi - step + size / 2
    if last <= first:
        return np.array([(lo + hi) / 2])
    n = int(np.ceil((last - first) / step - 1e-9))
    return first + (last - first) * np.arange(n + 1) / max(n, 1)


# --- against the model -----------------------------------------------------------------


def check_shots(
    shots: Sequence[Viewpoint],
    clearance: Clearance,
    *,
    camera: Camera,
    safety_distance_m: float,
    max_standoff_m: float,
    cover_tol_m: float,
) -> tuple[list[Viewpoint], list[str]]:
    """Shots that the model covers, that see their target and keep the safety
    distance (moved back along their line of sight when too close); and notes saying
    what was changed or left out."""
    kept: list[Viewpoint] = []
    notes: list[str] = []
    for s in shots:
        target = np.asarray(s.look_at, float)
        # survey grids run past the faces' edges on purpose: only subjects must be on it
        covered = float(clearance.distance(np.asarray(s.target)[None])[0]) <= cover_tol_m
        if s.kind != "survey" and not covered:
            notes.append(f"{s.id}: the model does not cover its target: left out")
            continue
        pos = np.asarray(s.position, float)
        back = (pos - target) / max(float(np.linalg.norm(pos - target)), 1e-12)
        d = float(np.linalg.norm(pos - target))
        moved = False
        floor = safety_distance_m - TOL_M
        while float(clearance.distance(pos[None])[0]) < floor and d < max_standoff_m:
            d += 0.25
            pos = target + d * back
            moved = True
        if float(clearance.distance(pos[None])[0]) < floor:
            notes.append(f"{s.id}: no position on its line of sight keeps the safety distance")
            continue
        if covered and not clearance.sees(pos, target, tol_m=cover_tol_m / 2):
            notes.append(f"{s.id}: the structure hides its target from there: left out")
            continue
        if moved:
            msg = (
                f"{s.id}: moved back to {d:.2f} m to keep {safety_distance_m:g} m from the "
                f"structure (GSD {gsd_mm_per_px(camera, d):.3g} mm/px)"
            )
            notes.append(msg)
            s = _shot(
                s,
                position=pos,
                look_at=target,
                camera=camera,
                shot=f"{s.shot} → {d:.2f} m" if s.shot else f"{d:.2f} m",
                in_frame_ids=s.in_frame,
                photos=s.photos,
                notes=[msg],
                shot_id=s.id,
            )
        kept.append(s)
    return kept, notes
