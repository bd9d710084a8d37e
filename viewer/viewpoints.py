"""Areas to re-inspect, their drone viewpoints and flights, for the pilot mode.

The plan is `overlays.missions.pipeline.plan_mission` (the one `fortezza mission`
flies, with its default options), fed with the statuses the viewer shows and checked
against the model the viewer shows; each area becomes a highlighted disc on the wall,
each shot a camera the browser can jump to, each flight a route, and each flight
file (QGroundControl, DJI WPML, Litchi, KML) a download. A plan the planner refuses
leaves the viewpoints out and shows the reason.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import trimesh

from fortezza.errors import UserError
from fortezza.site import SiteFolder
from overlays.missions.formats import flight_files
from overlays.missions.pipeline import MissionConfig, plan_mission
from overlays.missions.plan import Flight
from overlays.missions.viewpoints import Viewpoint
from overlays.scene.pilot import Area
from viewer.data import SiteData

logger = logging.getLogger(__name__)


def statuses_shown(data: SiteData) -> dict[tuple[str, str], tuple[str, str]]:
    """{(kind, id): (status, reason)} of every pair, crack and sensor at the latest epoch."""
    from viewer import describe

    out: dict[tuple[str, str], tuple[str, str]] = {}
    for p in data.cfg.pairs:
        out[("pair", p.id)] = (data.pair_status(p.id, None), f"pair {p.id} of crack {p.crack}")
    for c in data.cfg.cracks:
        out[("crack", c.id)] = (
            data.crack_status(c.id, None),
            describe.crack_text_label(data, c.id, None),
        )
    for s in data.cfg.sensors:
        out[("sensor", s.id)] = (
            data.sensor_status(s.id, None),
            describe.sensor_text_label(data, s.id, None),
        )
    return {k: (st if st != "unknown" else "normal", why) for k, (st, why) in out.items()}


@dataclass(frozen=True, kw_only=True)
class PilotPlan:
    """What pilot mode shows: the shots in flight order, the flights, the files."""

    viewpoints: list[Viewpoint] = field(default_factory=list)
    flights: list[Flight] = field(default_factory=list)
    files: dict[str, bytes] = field(default_factory=dict)
    """{name: content} of the flight files (empty without a geodetic origin)."""
    notes: list[str] = field(default_factory=list)
    safety_m: float = 3.0


def plan(
    site: SiteFolder, data: SiteData, mesh: trimesh.Trimesh, *, config: MissionConfig | None = None
) -> PilotPlan:
    """The reinspection of every area in watch or alert, checked against `mesh`."""
    config = config or MissionConfig()
    safety = config.viewpoints.safety_distance_m
    try:
        mp = plan_mission(
            site,
            config=config,
            statuses=statuses_shown(data),  # type: ignore[arg-type]
            mesh=(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
            need_origin=False,
        )
    except UserError as e:
        logger.warning("pilot mode: %s", e)
        return PilotPlan(notes=[f"No flight: {e}"], safety_m=safety)
    notes = list(mp.notes)
    files: dict[str, bytes] = {}
    origin = data.cfg.site.origin
    if mp.flights and origin is None:
        notes.append(
            "site.toml has no [site.origin]: the route is drawn but no flight file can be "
            "georeferenced for download"
        )
    elif mp.flights and origin is not None:
        files = flight_files(
            mp.flights,
            origin,
            stem="reinspection",
            config=config.flight,
            dji=config.dji,
            geoid_undulation_m=config.geoid_undulation_m,
        )
    return PilotPlan(
        viewpoints=mp.viewpoints,
        flights=list(mp.flights),
        files=files,
        notes=notes,
        safety_m=safety,
    )


def areas_of(viewpoints: list[Viewpoint], crack_points: dict[str, np.ndarray]) -> list[Area]:
    """The highlighted disc of each subject's target (one per subject, however many
    shots): wide enough to cover the crack polyline (for cracks) or the marker pair,
    at least 0.25 m."""
    areas = []
    seen: set[tuple[str, str]] = set()
    for vp in viewpoints:
        if (vp.kind, vp.subject_id) in seen:
            continue
        seen.add((vp.kind, vp.subject_id))
        radius = 0.25
        pts = crack_points.get(vp.subject_id) if vp.kind == "crack" else None
        if pts is not None and len(pts):
            radius = max(radius, float(np.linalg.norm(pts - np.asarray(vp.target), axis=1).max()))
        areas.append(
            Area(
                id=f"{vp.kind}-{vp.subject_id}",
                centre_site_m=np.asarray(vp.target, dtype=float),
                normal_site=np.asarray(vp.normal, dtype=float),
                radius_m=radius,
                status=vp.status,
                reason=vp.reason,
            )
        )
    return areas


def fov_of(viewpoints: list[Viewpoint]) -> tuple[float, float]:
    """(vertical field of view, rad; aspect) of the planned camera."""
    if not viewpoints:
        return math.radians(50.0), 1.5
    vp = viewpoints[0]
    v, h = math.radians(vp.vfov_deg), math.radians(vp.hfov_deg)
    return v, math.tan(h / 2) / math.tan(v / 2)
