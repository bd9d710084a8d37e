"""Areas to re-inspect and the drone viewpoints for the pilot mode.

The areas are the cracks (and crackmeters) whose status is "watch" or "alert". The
viewpoints come from `overlays.missions.viewpoints.plan_viewpoints` when that module
exists; until then a minimal stand-in computes one per area: on the surface normal,
at the stand-off that gives the ground sample distance the measure needs with the
site's first camera.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from fortezza.config import Camera, SiteConfig
from overlays.scene.pilot import Area
from viewer.data import SiteData

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class Viewpoint:
    """Where the drone's camera should be to re-measure an area."""

    position: tuple[float, float, float]
    """Camera centre, metres, site frame."""
    look_at: tuple[float, float, float]
    """Point on the surface it looks at, metres, site frame."""
    standoff_m: float
    gsd_mm_per_px: float
    reason: str


@dataclass(frozen=True, kw_only=True)
class DroneCamera:
    focal_px: float
    width_px: int
    height_px: int

    @property
    def fov_vertical_rad(self) -> float:
        return 2 * math.atan(self.height_px / 2 / self.focal_px)

    @property
    def aspect(self) -> float:
        return self.width_px / self.height_px


def drone_camera(cfg: SiteConfig) -> DroneCamera:
    """The site's first camera with a known focal length (else a 24 mm APS-C body)."""
    cam: Camera | None = next(
        (c for c in cfg.cameras if c.focal_length_mm and c.sensor_width_mm), None
    )
    if cam is None or cam.focal_length_mm is None or cam.sensor_width_mm is None:
        return DroneCamera(focal_px=24.0 / 22.3 * 5184, width_px=5184, height_px=3456)
    return DroneCamera(
        focal_px=cam.focal_length_mm / cam.sensor_width_mm * cam.width,
        width_px=cam.width,
        height_px=cam.height,
    )


def needed_gsd_mm_per_px(data: SiteData, area: Area) -> float:
    """Fine cracks: 4 px across the width limit (widths are within 10 % only from
    3–6 px on); marker pairs: 0.1 m markers seen over >= 100 px."""
    crack = next((c for c in data.cfg.cracks if c.id == area.id), None)
    if crack is not None and crack.kind == "hairline":
        return data.width_limit_mm(crack.id) / 4
    sizes = [m.size_m for m in data.cfg.markers.list] or [0.1]
    return min(sizes) * 1000 / 100


def _fallback_viewpoints(data: SiteData, areas: list[Area], camera: DroneCamera) -> list[Viewpoint]:
    out = []
    for a in areas:
        gsd = needed_gsd_mm_per_px(data, a)
        standoff = gsd / 1000 * camera.focal_px
        n = np.asarray(a.normal_site, dtype=float)
        pos = np.asarray(a.centre_site_m, dtype=float) + standoff * n
        out.append(
            Viewpoint(
                position=tuple(float(v) for v in pos),
                look_at=tuple(float(v) for v in a.centre_site_m),
                standoff_m=standoff,
                gsd_mm_per_px=gsd,
                reason=f"{a.id} {a.status}: {a.reason}",
            )
        )
    return out


def plan(data: SiteData, areas: list[Area]) -> list[Viewpoint]:
    """Viewpoints for `areas` (stand-in until overlays.missions.viewpoints lands)."""
    return _fallback_viewpoints(data, areas, drone_camera(data.cfg))
