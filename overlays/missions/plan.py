"""QGroundControl ``.plan`` files and viewpoint CSVs for a reinspection flight.

The plan follows QGroundControl's JSON plan format (``fileType: "Plan"``, version 1;
mission version 2 of SimpleItems with MAVLink commands):

1. ``MAV_CMD_NAV_TAKEOFF`` (22) at the home position, to the transit altitude;
2. per viewpoint, nearest first: ``MAV_CMD_NAV_WAYPOINT`` (16) at the viewpoint with
   the hold time and the heading that faces the wall,
   ``MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW`` (1000) with the pitch that looks at the
   target, and ``MAV_CMD_IMAGE_START_CAPTURE`` (2000) for a short burst of photos;
3. ``MAV_CMD_NAV_RETURN_TO_LAUNCH`` (20).

Positions are site-frame ENU metres converted exactly to WGS84 (`geodesy`); waypoint
altitudes are relative to home (``MAV_FRAME_GLOBAL_RELATIVE_ALT``, frame 3). A geofence
inclusion circle encloses home and every viewpoint with a margin; home is the rally
point. The straight legs between viewpoints are NOT checked against the model: review
the plan in QGroundControl (and on site) before flying.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fortezza.config import GeodeticOrigin
from overlays.missions.choices import Firmware
from overlays.missions.geodesy import site_to_wgs84
from overlays.missions.viewpoints import Viewpoint

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
MAV_CMD_IMAGE_START_CAPTURE = 2000
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
FIRMWARE = {"px4": 12, "ardupilot": 3, "generic": 0}
VEHICLE_MULTIROTOR = 2


@dataclass(frozen=True, kw_only=True)
class FlightConfig:
    """Flight parameters of the reinspection plan."""

    home_site_m: tuple[float, float, float] | None = None
    """Take-off point, metres, site frame; None: on the ground (z = 0) in front of the
    viewpoints, `home_offset_m` out from the wall along their mean normal."""
    home_offset_m: float = 15.0
    """Distance of the default home from the viewpoints' centroid, metres."""
    transit_altitude_m: float = 10.0
    """Take-off altitude above home, metres (raised to the highest viewpoint + 2 m)."""
    hold_s: float = 3.0
    """Hover time at each viewpoint, seconds (the camera settles)."""
    acceptance_radius_m: float = 0.5
    """Waypoint acceptance radius, metres."""
    photos_per_viewpoint: int = 3
    """Photos taken at each viewpoint (1 s apart)."""
    cruise_speed_m_s: float = 5.0
    hover_speed_m_s: float = 2.0
    fence_margin_m: float = 20.0
    """Geofence circle radius beyond the farthest point of the plan, metres."""
    firmware: Firmware = "px4"
    """QGroundControl's firmwareType."""


def default_home(viewpoints: Sequence[Viewpoint], config: FlightConfig) -> np.ndarray:
    """Home in the site frame: given, or out from the wall in front of the viewpoints."""
    if config.home_site_m is not None:
        return np.asarray(config.home_site_m, dtype=float)
    pos = np.array([v.position for v in viewpoints], dtype=float)
    n = np.sum([v.normal for v in viewpoints], axis=0)
    n[2] = 0.0
    n = n / (np.linalg.norm(n) or 1.0)
    home = pos.mean(axis=0) + config.home_offset_m * n
    home[2] = 0.0
    return home


def order_viewpoints(viewpoints: Sequence[Viewpoint], home: np.ndarray) -> list[Viewpoint]:
    """Nearest-neighbour tour from home (few viewpoints: good enough, and predictable)."""
    left = list(viewpoints)
    out: list[Viewpoint] = []
    cur = home
    while left:
        nxt = min(left, key=lambda v: float(np.linalg.norm(np.asarray(v.position) - cur)))
        out.append(nxt)
        left.remove(nxt)
        cur = np.asarray(nxt.position)
    return out


def _nav(jump: int, command: int, params: list, alt: float) -> dict:
    return {
        "AMSLAltAboveTerrain": None,
        "Altitude": alt,
        "AltitudeMode": 1,
        "autoContinue": True,
        "command": command,
        "doJumpId": jump,
        "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
        "params": params,
        "type": "SimpleItem",
    }


def _cmd(jump: int, command: int, params: list) -> dict:
    return {
        "autoContinue": True,
        "command": command,
        "doJumpId": jump,
        "frame": MAV_FRAME_MISSION,
        "params": params,
        "type": "SimpleItem",
    }


def build_plan(
    viewpoints: Sequence[Viewpoint],
    origin: GeodeticOrigin,
    *,
    config: FlightConfig = FlightConfig(),
) -> dict:
    """The QGroundControl plan (a JSON-ready dict) visiting `viewpoints`.

    Raises:
        ValueError: no viewpoints (a plan needs at least one mission item to mean anything).
    """
    if not viewpoints:
        raise ValueError("no viewpoints to plan")
    home = default_home(viewpoints, config)
    lat0, lon0, alt0 = site_to_wgs84(origin, home)
    ordered = order_viewpoints(viewpoints, home)
    rel = [site_to_wgs84(origin, v.position) for v in ordered]
    transit = max(config.transit_altitude_m, max(a - alt0 for _, _, a in rel) + 2.0)
    items = [
        _nav(
            1,
            MAV_CMD_NAV_TAKEOFF,
            [0, 0, 0, None, lat0, lon0, round(transit, 2)],
            round(transit, 2),
        )
    ]
    for v, (lat, lon, alt) in zip(ordered, rel, strict=True):
        h = round(alt - alt0, 2)
        j = len(items) + 1
        items.append(
            _nav(
                j,
                MAV_CMD_NAV_WAYPOINT,
                [
                    config.hold_s,
                    config.acceptance_radius_m,
                    0,
                    round(v.heading_deg, 1),
                    lat,
                    lon,
                    h,
                ],
                h,
            )
        )
        items.append(
            _cmd(
                j + 1,
                MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                [round(v.pitch_deg, 1), 0, None, None, 0, 0, 0],
            )
        )
        items.append(
            _cmd(
                j + 2,
                MAV_CMD_IMAGE_START_CAPTURE,
                [0, 1, config.photos_per_viewpoint, 0, None, None, None],
            )
        )
    items.append(_cmd(len(items) + 1, MAV_CMD_NAV_RETURN_TO_LAUNCH, [0, 0, 0, 0, 0, 0, 0]))
    pts = np.vstack([home] + [np.asarray(v.position) for v in ordered])
    centre = pts.mean(axis=0)
    radius = float(np.max(np.linalg.norm(pts[:, :2] - centre[:2], axis=1))) + config.fence_margin_m
    clat, clon, _ = site_to_wgs84(origin, centre)
    return {
        "fileType": "Plan",
        "geoFence": {
            "circles": [
                {
                    "circle": {"center": [clat, clon], "radius": round(radius, 1)},
                    "inclusion": True,
                    "version": 1,
                }
            ],
            "polygons": [],
            "version": 2,
        },
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": config.cruise_speed_m_s,
            "firmwareType": FIRMWARE.get(config.firmware, 0),
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": config.hover_speed_m_s,
            "items": items,
            "plannedHomePosition": [lat0, lon0, round(alt0, 2)],
            "vehicleType": VEHICLE_MULTIROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [[lat0, lon0, round(transit, 2)]], "version": 2},
        "version": 1,
    }


CSV_COLUMNS = (
    "order", "id", "kind", "subject", "status", "x_m", "y_m", "z_m", "target_x_m", "target_y_m",
    "target_z_m", "lat_deg", "lon_deg", "alt_m", "heading_deg", "pitch_deg", "standoff_m",
    "gsd_mm_per_px", "needed_gsd_mm_per_px", "camera", "reason",
)  # fmt: skip


def viewpoints_csv(viewpoints: Sequence[Viewpoint], origin: GeodeticOrigin | None) -> str:
    """CSV text, one row per viewpoint (WGS84 columns empty without a site origin)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for i, v in enumerate(viewpoints, start=1):
        geo = site_to_wgs84(origin, v.position) if origin is not None else (math.nan,) * 3
        w.writerow(
            [i, v.id, v.kind, v.subject_id, v.status, *(f"{x:.3f}" for x in v.position),
             *(f"{x:.3f}" for x in v.target),
             *(("" if math.isnan(g) else f"{g:.8f}") for g in geo[:2]),
             "" if math.isnan(geo[2]) else f"{geo[2]:.2f}",
             f"{v.heading_deg:.1f}", f"{v.pitch_deg:.1f}", f"{v.standoff_m:.2f}",
             f"{v.gsd_mm_per_px:.4f}", f"{v.needed_gsd_mm_per_px:.4f}", v.camera_id, v.reason]
        )  # fmt: skip
    return buf.getvalue()
