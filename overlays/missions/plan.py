"""Flights: viewpoints in order, legs routed around the structure, timed and split
to fit the battery; and the QGroundControl ``.plan`` of each flight.

A flight is: take-off at home to the transit altitude, the viewpoints (nearest
neighbour first), back over home at the transit altitude, return to launch. Every
leg is checked against the model (`safety.Clearance.route`): a leg that would pass
closer than the safety distance is replaced by a detour (out from the wall or over
the top) with extra waypoints, or the plan is refused with the leg named. The time
is climb + legs at the cruise speed + per viewpoint the hold and the photos + the
descent; viewpoints that do not fit into ``battery_min × (1 − reserve)`` go to the
next flight.

The QGroundControl plan follows its JSON plan format (``fileType: "Plan"``, version 1;
mission version 2 of SimpleItems with MAVLink commands):

1. ``MAV_CMD_NAV_TAKEOFF`` (22) at the home position, to the transit altitude;
2. per waypoint ``MAV_CMD_NAV_WAYPOINT`` (16) with the hold time and the heading that
   faces the wall; at a viewpoint ``MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW`` (1000) with the
   pitch that looks at the target and ``MAV_CMD_IMAGE_START_CAPTURE`` (2000);
3. ``MAV_CMD_NAV_RETURN_TO_LAUNCH`` (20).

Waypoint altitudes are relative to home (``MAV_FRAME_GLOBAL_RELATIVE_ALT``, frame 3).
A geofence inclusion circle encloses home and every waypoint with a margin; home is
the rally point.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from fortezza.config import GeodeticOrigin
from fortezza.errors import UserError
from overlays.missions.choices import Firmware
from overlays.missions.geodesy import site_to_wgs84
from overlays.missions.safety import TOL_M, Clearance, Route
from overlays.missions.viewpoints import Viewpoint, heading_pitch_deg, xyz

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
    photo_interval_s: float = 1.0
    """Time between photos of a burst, seconds."""
    cruise_speed_m_s: float = 5.0
    hover_speed_m_s: float = 2.0
    climb_speed_m_s: float = 3.0
    """Vertical speed of take-off and landing, m/s."""
    battery_min: float = 20.0
    """Usable flight time of one battery, minutes."""
    reserve_fraction: float = 0.25
    """Part of the battery kept in reserve (landing, wind): not planned."""
    min_altitude_m: float = 1.0
    """Lowest waypoint above home, metres."""
    max_altitude_m: float = 120.0
    """Highest waypoint above home, metres (the EU open category's 120 m)."""
    fence_margin_m: float = 20.0
    """Geofence circle radius beyond the farthest point of the plan, metres."""
    firmware: Firmware = "px4"
    """QGroundControl's firmwareType."""


@dataclass(frozen=True, kw_only=True)
class Waypoint:
    """One point the drone flies to (site frame)."""

    position: tuple[float, float, float]
    heading_deg: float
    """Clockwise from north (+y), degrees."""
    pitch_deg: float = 0.0
    """Gimbal elevation, degrees (negative: down)."""
    photos: int = 0
    viewpoint: Viewpoint | None = None
    """The viewpoint photographed here; None for a routing (via) point."""
    clearance_m: float = math.inf
    """Distance to the mesh, metres (inf without a model check)."""


@dataclass(frozen=True, kw_only=True)
class Flight:
    """One battery's flight: home, then the waypoints, then back over home."""

    number: int
    home: tuple[float, float, float]
    transit_altitude_m: float
    """Above home, metres."""
    waypoints: tuple[Waypoint, ...]
    legs: tuple[Route, ...] = ()
    """Take-off point → … → over home, as routed (empty without a model check)."""
    distance_m: float = 0.0
    duration_s: float = 0.0
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def viewpoints(self) -> list[Viewpoint]:
        return [w.viewpoint for w in self.waypoints if w.viewpoint is not None]

    @property
    def n_photos(self) -> int:
        return sum(w.photos for w in self.waypoints)

    @property
    def min_clearance_m(self) -> float:
        c = [w.clearance_m for w in self.waypoints] + [r.clearance_m for r in self.legs]
        return min(c) if c else math.inf

    def path(self) -> np.ndarray:
        """(K, 3) polyline flown: home, over home, every waypoint, over home, home."""
        h = np.asarray(self.home, float)
        top = h + [0, 0, self.transit_altitude_m]
        return np.vstack([h, top, *[np.asarray(w.position) for w in self.waypoints], top, h])


def default_home(viewpoints: Sequence[Viewpoint], config: FlightConfig) -> np.ndarray:
    """Home in the site frame: given, or on the ground out from the wall in front of
    the viewpoints (for viewpoints all round, an orbit, beyond the farthest of them in
    front of the first)."""
    if config.home_site_m is not None:
        return np.asarray(config.home_site_m, dtype=float)
    pos = np.array([v.position for v in viewpoints], dtype=float)
    centre = pos.mean(axis=0)
    n = np.sum([v.normal for v in viewpoints], axis=0) / len(viewpoints)
    n[2] = 0.0
    offset = config.home_offset_m
    if np.linalg.norm(n) < 0.5:
        n = np.array([viewpoints[0].normal[0], viewpoints[0].normal[1], 0.0])
        offset += float(np.max(np.linalg.norm(pos[:, :2] - centre[:2], axis=1)))
    n = n / (np.linalg.norm(n) or 1.0)
    home = centre + offset * n
    home[2] = 0.0
    return home


def order_viewpoints(viewpoints: Sequence[Viewpoint], home: np.ndarray) -> list[Viewpoint]:
    """Nearest-neighbour tour from home (predictable; shots of one subject stay
    together because they are near each other)."""
    left = list(viewpoints)
    out: list[Viewpoint] = []
    cur = home
    while left:
        nxt = min(left, key=lambda v: float(np.linalg.norm(np.asarray(v.position) - cur)))
        out.append(nxt)
        left.remove(nxt)
        cur = np.asarray(nxt.position)
    return out


def _raised(v: Viewpoint, z: float) -> Viewpoint:
    pos = (v.position[0], v.position[1], float(z))
    heading, pitch = heading_pitch_deg(np.asarray(pos), np.asarray(v.look_at))
    return dataclasses.replace(v, position=pos, heading_deg=heading, pitch_deg=pitch)


def _stop_s(v: Viewpoint, config: FlightConfig) -> float:
    return config.hold_s + v.photos * config.photo_interval_s


def _legs(
    points: list[np.ndarray],
    clearance: Clearance | None,
    *,
    safety_m: float,
    max_z: float,
) -> list[Route]:
    out = []
    for a, b in zip(points[:-1], points[1:], strict=True):
        if clearance is None:
            out.append(Route(points=(tuple(a), tuple(b)), clearance_m=math.inf))
            continue
        r = clearance.route(a, b, safety_m=safety_m, max_altitude_m=max_z)
        if r is None:
            raise UserError(
                f"no safe route from ({a[0]:.1f}, {a[1]:.1f}, {a[2]:.1f}) to ({b[0]:.1f}, "
                f"{b[1]:.1f}, {b[2]:.1f}) m: the straight leg and every detour tried pass "
                f"closer than {safety_m:g} m to the structure; move home or the viewpoints"
            )
        out.append(r)
    return out


def _duration_s(
    legs: Sequence[Route], stops_s: float, config: FlightConfig, climb_m: float
) -> float:
    return (
        2 * climb_m / config.climb_speed_m_s
        + sum(r.length_m for r in legs) / config.cruise_speed_m_s
        + stops_s
    )


def _build(
    number: int,
    vps: list[Viewpoint],
    home: np.ndarray,
    transit: float,
    clearance: Clearance | None,
    config: FlightConfig,
    safety_m: float,
) -> Flight:
    top = home + [0.0, 0.0, transit]
    pts = [top, *[np.asarray(v.position, float) for v in vps], top]
    legs = _legs(pts, clearance, safety_m=safety_m, max_z=home[2] + config.max_altitude_m)

    def clear(p: Sequence[float]) -> float:
        return math.inf if clearance is None else float(clearance.distance(np.asarray(p)[None])[0])

    wps: list[Waypoint] = []
    for i, leg in enumerate(legs):
        # a detour's via points face along the leg (the next stop's heading when climbing)
        for via in leg.points[1:-1]:
            d = np.asarray(leg.points[-1]) - np.asarray(via)
            level = np.hypot(d[0], d[1]) > 0.1
            heading = math.degrees(math.atan2(d[0], d[1])) % 360 if level else (
                vps[i].heading_deg if i < len(vps) else 0.0
            )  # fmt: skip
            wps.append(Waypoint(position=via, heading_deg=heading, clearance_m=clear(via)))
        if i < len(vps):
            v = vps[i]
            wps.append(
                Waypoint(
                    position=v.position,
                    heading_deg=v.heading_deg,
                    pitch_deg=v.pitch_deg,
                    photos=v.photos,
                    viewpoint=v,
                    clearance_m=clear(v.position),
                )
            )
    stops = sum(_stop_s(v, config) for v in vps)
    dist = sum(r.length_m for r in legs) + 2 * transit
    return Flight(
        number=number,
        home=xyz(home),
        transit_altitude_m=transit,
        waypoints=tuple(wps),
        legs=tuple(legs),
        distance_m=dist,
        duration_s=_duration_s(legs, stops, config, transit),
    )


def plan_flights(
    viewpoints: Sequence[Viewpoint],
    *,
    config: FlightConfig = FlightConfig(),
    clearance: Clearance | None = None,
    safety_distance_m: float = 3.0,
) -> list[Flight]:
    """The viewpoints as one or more flights that each fit the battery.

    Raises:
        UserError: no viewpoints; a viewpoint outside the altitude limits; a leg that
            cannot be routed safely; a single viewpoint that alone exceeds the battery.
    """
    if not viewpoints:
        raise UserError("no viewpoints to fly")
    home = default_home(viewpoints, config)
    raised: list[str] = []
    kept: list[Viewpoint] = []
    for v in viewpoints:
        rel = v.position[2] - home[2]
        if rel > config.max_altitude_m:
            raise UserError(
                f"viewpoint {v.id}: {rel:.1f} m above take-off, over the site's limit "
                f"{config.max_altitude_m:g} m"
            )
        if rel < config.min_altitude_m:
            # lower than the drone may hover: up to the limit, looking down at the target
            v = _raised(v, home[2] + config.min_altitude_m)
            if clearance is not None and (
                float(clearance.distance(np.asarray(v.position)[None])[0])
                < safety_distance_m - TOL_M
                or not clearance.sees(np.asarray(v.position), np.asarray(v.look_at))
            ):
                raise UserError(
                    f"viewpoint {v.id}: {rel:.1f} m above take-off, below the site's limit "
                    f"{config.min_altitude_m:g} m, and no safe view from higher up"
                )
            raised.append(v.id)
        kept.append(v)
    viewpoints = kept
    if (
        clearance is not None
        and float(clearance.distance(home[None])[0]) < safety_distance_m - TOL_M
    ):
        raise UserError(
            f"home ({home[0]:.1f}, {home[1]:.1f}, {home[2]:.1f}) m is closer than "
            f"{safety_distance_m:g} m to the structure: take off farther out (--home)"
        )
    transit = max(config.transit_altitude_m, max(v.position[2] for v in viewpoints) - home[2] + 2.0)
    transit = min(transit, config.max_altitude_m)
    budget_s = config.battery_min * 60.0 * (1.0 - config.reserve_fraction)
    ordered = order_viewpoints(viewpoints, home)
    flights: list[Flight] = []
    batch: list[Viewpoint] = []
    for v in ordered:
        # a cheap straight-line estimate decides the split; the routed flight is checked
        trial = [*batch, v]
        pts = [
            home + [0, 0, transit],
            *[np.asarray(x.position) for x in trial],
            home + [0, 0, transit],
        ]
        est = (
            2 * transit / config.climb_speed_m_s
            + sum(float(np.linalg.norm(b - a)) for a, b in zip(pts[:-1], pts[1:], strict=True))
            / config.cruise_speed_m_s
            + sum(_stop_s(x, config) for x in trial)
        )
        if est > budget_s and batch:
            flights.append(
                _build(len(flights) + 1, batch, home, transit, clearance, config, safety_distance_m)
            )
            batch = [v]
        elif est > budget_s:
            raise UserError(
                f"viewpoint {v.id} alone needs {est / 60:.1f} min, more than the battery's "
                f"{budget_s / 60:.1f} min (with the reserve): take off closer"
            )
        else:
            batch = trial
    if batch:
        flights.append(
            _build(len(flights) + 1, batch, home, transit, clearance, config, safety_distance_m)
        )
    if raised:
        msg = (
            f"raised to {config.min_altitude_m:g} m above take-off (the lowest allowed), "
            f"looking down: {', '.join(raised)}"
        )
        flights[0] = dataclasses.replace(flights[0], notes=flights[0].notes + (msg,))
    for i, f in enumerate(flights):
        if f.duration_s > budget_s:  # detours made it longer than the straight estimate
            notes = (
                f"flight {f.number}: {f.duration_s / 60:.1f} min with its detours, over the "
                f"{budget_s / 60:.1f} min budget",
            )
            flights[i] = dataclasses.replace(f, notes=f.notes + notes)
    return flights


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
    flight: Flight, origin: GeodeticOrigin, *, config: FlightConfig = FlightConfig()
) -> dict:
    """The QGroundControl plan (a JSON-ready dict) of one flight."""
    home = np.asarray(flight.home, float)
    lat0, lon0, alt0 = site_to_wgs84(origin, home)
    transit = round(flight.transit_altitude_m, 2)
    items = [_nav(1, MAV_CMD_NAV_TAKEOFF, [0, 0, 0, None, lat0, lon0, transit], transit)]
    over_home = Waypoint(position=tuple(home + [0, 0, flight.transit_altitude_m]), heading_deg=0.0)
    for w in [*flight.waypoints, over_home]:
        lat, lon, alt = site_to_wgs84(origin, w.position)
        h = round(alt - alt0, 2)
        j = len(items) + 1
        hold = config.hold_s if w.viewpoint is not None else 0.0
        params = [hold, config.acceptance_radius_m, 0, round(w.heading_deg, 1), lat, lon, h]
        items.append(_nav(j, MAV_CMD_NAV_WAYPOINT, params, h))
        if w.viewpoint is None:
            continue
        items.append(
            _cmd(
                j + 1,
                MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                [round(w.pitch_deg, 1), 0, None, None, 0, 0, 0],
            )
        )
        items.append(
            _cmd(
                j + 2,
                MAV_CMD_IMAGE_START_CAPTURE,
                [0, config.photo_interval_s, w.photos, 0, None, None, None],
            )
        )
    items.append(_cmd(len(items) + 1, MAV_CMD_NAV_RETURN_TO_LAUNCH, [0, 0, 0, 0, 0, 0, 0]))
    pts = flight.path()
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
        "rallyPoints": {"points": [[lat0, lon0, transit]], "version": 2},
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
