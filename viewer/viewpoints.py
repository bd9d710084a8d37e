"""Areas to re-inspect and their drone viewpoints, for the pilot mode.

The viewpoints are planned by `overlays.missions.viewpoints.plan_viewpoints` (the
same ones `fortezza mission` flies), fed with the statuses the viewer shows; each
becomes a highlighted area on the wall and a camera the browser can jump to.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from fortezza.site import SiteFolder
from overlays.missions.viewpoints import Viewpoint, plan_viewpoints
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


def plan(site: SiteFolder, data: SiteData) -> list[Viewpoint]:
    """One viewpoint per area in watch or alert, most severe first."""
    return plan_viewpoints(site, statuses=statuses_shown(data))  # type: ignore[arg-type]


def areas_of(viewpoints: list[Viewpoint], crack_points: dict[str, np.ndarray]) -> list[Area]:
    """The highlighted disc of each viewpoint's target: wide enough to cover the crack
    polyline (for cracks) or the marker pair, at least 0.25 m."""
    areas = []
    for vp in viewpoints:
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
