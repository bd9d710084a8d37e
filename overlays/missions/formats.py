"""Flight files pilots fly: QGroundControl, DJI WPML, Litchi; and KML for a GIS.

Altitude reference of each (the site frame is ENU at an ellipsoidal origin):

| file | format | altitude |
|---|---|---|
| ``.plan`` | QGroundControl plan (PX4 / ArduPilot) | relative to take-off (home), ``MAV_FRAME_GLOBAL_RELATIVE_ALT`` |
| ``.kmz`` | DJI WPML (``wpmz/template.kml`` + ``wpmz/waylines.wpml``; DJI Pilot 2, FlightHub 2) | relative to take-off (``executeHeightMode`` ``relativeToStartPoint``); WGS84 ellipsoidal height also written (``wpml:ellipsoidHeight``) |
| ``.litchi.csv`` | Litchi mission CSV (Mission Hub import) | relative to take-off (``altitudemode`` 0) |
| ``.kml`` | KML 2.2 (Google Earth, QGIS) | above mean sea level (``absolute``) when the geoid undulation is given; else relative to the ground at take-off (``relativeToGround``: right where the ground is level) |

Take off where the plan's home is (``plannedHomePosition``, the first point of the
route): a relative altitude measured from anywhere else is wrong by the difference.
"""

from __future__ import annotations

import csv
import io
import math
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from xml.etree import ElementTree as ET

import numpy as np

from fortezza.config import GeodeticOrigin
from overlays.missions.geodesy import site_to_wgs84
from overlays.missions.plan import Flight, FlightConfig, Waypoint

KML_NS = "http://www.opengis.net/kml/2.2"
WPML_NS = "http://www.dji.com/wpmz/1.0.2"
ET.register_namespace("", KML_NS)
ET.register_namespace("wpml", WPML_NS)

LITCHI_MAX_ACTIONS = 15
LITCHI_STAY, LITCHI_PHOTO, LITCHI_NONE = 0, 1, -1
LITCHI_COLUMNS = (
    ["latitude", "longitude", "altitude(m)", "heading(deg)", "curvesize(m)", "rotationdir",
     "gimbalmode", "gimbalpitchangle"]
    + [f"action{k}{i}" for i in range(1, LITCHI_MAX_ACTIONS + 1) for k in ("type", "param")]
    + ["altitudemode", "speed(m/s)", "poi_latitude", "poi_longitude", "poi_altitude(m)",
       "poi_altitudemode", "photo_timeinterval", "photo_distinterval"]
)  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class DjiConfig:
    """DJI WPML options (DJI's enumerations of aircraft and camera)."""

    drone_enum: int = 77
    """``droneEnumValue``: 77 = Mavic 3 Enterprise series."""
    drone_sub_enum: int = 0
    """``droneSubEnumValue``: 0 = Mavic 3E."""
    payload_enum: int = 66
    """``payloadEnumValue``: 66 = Mavic 3E camera."""


def _geo(origin: GeodeticOrigin, p: Sequence[float]) -> tuple[float, float, float]:
    return site_to_wgs84(origin, np.asarray(p, float))


def _rel_alt(origin: GeodeticOrigin, flight: Flight, p: Sequence[float]) -> float:
    return _geo(origin, p)[2] - _geo(origin, flight.home)[2]


def _signed_heading(h: float) -> float:
    """Heading in DJI's −180…180 range."""
    return (h + 180.0) % 360.0 - 180.0


# --- Litchi ----------------------------------------------------------------------------


def litchi_csv(
    flight: Flight, origin: GeodeticOrigin, *, config: FlightConfig = FlightConfig()
) -> str:
    """Litchi mission CSV: per waypoint heading, gimbal pitch (interpolated), and at a
    viewpoint "stay for" the hold time then one "take photo" per photo."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(LITCHI_COLUMNS)
    for wp in flight.waypoints:
        lat, lon, _ = _geo(origin, wp.position)
        actions: list[tuple[int, float]] = []
        if wp.viewpoint is not None:
            actions.append((LITCHI_STAY, round(config.hold_s * 1000)))
            actions += [(LITCHI_PHOTO, 0)] * min(wp.photos, LITCHI_MAX_ACTIONS - 1)
        actions += [(LITCHI_NONE, 0)] * (LITCHI_MAX_ACTIONS - len(actions))
        w.writerow(
            [f"{lat:.9f}", f"{lon:.9f}", f"{_rel_alt(origin, flight, wp.position):.2f}",
             f"{wp.heading_deg % 360:.1f}", 0, 0, 2, f"{wp.pitch_deg:.1f}"]
            + [x for a in actions for x in a]
            + [0, 0, 0, 0, 0, 0, -1, -1]
        )  # fmt: skip
    return buf.getvalue()


# --- DJI WPML --------------------------------------------------------------------------


def _sub(parent: ET.Element, tag: str, text: object = None) -> ET.Element:
    ns, name = (KML_NS, tag) if ":" not in tag else (WPML_NS, tag.split(":", 1)[1])
    e = ET.SubElement(parent, f"{{{ns}}}{name}")
    if text is not None:
        e.text = str(text)
    return e


def _mission_config(doc: ET.Element, flight: Flight, config: FlightConfig, dji: DjiConfig) -> None:
    mc = _sub(doc, "wpml:missionConfig")
    _sub(mc, "wpml:flyToWaylineMode", "safely")
    _sub(mc, "wpml:finishAction", "goHome")
    _sub(mc, "wpml:exitOnRCLost", "executeLostAction")
    _sub(mc, "wpml:executeRCLostAction", "goBack")
    _sub(mc, "wpml:takeOffSecurityHeight", f"{flight.transit_altitude_m:.1f}")
    _sub(mc, "wpml:globalTransitionalSpeed", config.cruise_speed_m_s)
    _sub(mc, "wpml:globalRTHHeight", f"{flight.transit_altitude_m:.1f}")
    di = _sub(mc, "wpml:droneInfo")
    _sub(di, "wpml:droneEnumValue", dji.drone_enum)
    _sub(di, "wpml:droneSubEnumValue", dji.drone_sub_enum)
    pi = _sub(mc, "wpml:payloadInfo")
    _sub(pi, "wpml:payloadEnumValue", dji.payload_enum)
    _sub(pi, "wpml:payloadPositionIndex", 0)


def _actions(pm: ET.Element, index: int, wp: Waypoint, config: FlightConfig) -> None:
    if wp.viewpoint is None:
        return
    g = _sub(pm, "wpml:actionGroup")
    _sub(g, "wpml:actionGroupId", index)
    _sub(g, "wpml:actionGroupStartIndex", index)
    _sub(g, "wpml:actionGroupEndIndex", index)
    _sub(g, "wpml:actionGroupMode", "sequence")
    _sub(_sub(g, "wpml:actionTrigger"), "wpml:actionTriggerType", "reachPoint")
    acts: list[tuple[str, dict[str, object]]] = [
        (
            "gimbalRotate",
            {
                "gimbalHeadingYawBase": "aircraft",
                "gimbalRotateMode": "absoluteAngle",
                "gimbalPitchRotateEnable": 1,
                "gimbalPitchRotateAngle": f"{wp.pitch_deg:.1f}",
                "gimbalRollRotateEnable": 0,
                "gimbalRollRotateAngle": 0,
                "gimbalYawRotateEnable": 0,
                "gimbalYawRotateAngle": 0,
                "gimbalRotateTimeEnable": 0,
                "gimbalRotateTime": 0,
                "payloadPositionIndex": 0,
            },
        ),  # fmt: skip
        ("hover", {"hoverTime": f"{config.hold_s:g}"}),
    ]
    for k in range(wp.photos):
        acts.append(
            (
                "takePhoto",
                {"payloadPositionIndex": 0, "fileSuffix": f"{wp.viewpoint.id}-{k + 1}".replace("/", "_"),
                 "useGlobalPayloadLensIndex": 1},
            )
        )  # fmt: skip
    for i, (func, params) in enumerate(acts):
        a = _sub(g, "wpml:action")
        _sub(a, "wpml:actionId", i)
        _sub(a, "wpml:actionActuatorFunc", func)
        p = _sub(a, "wpml:actionActuatorFuncParam")
        for key, value in params.items():
            _sub(p, f"wpml:{key}", value)


def _placemark(
    folder: ET.Element,
    i: int,
    wp: Waypoint,
    flight: Flight,
    origin: GeodeticOrigin,
    *,
    template: bool,
    speed: float,
) -> ET.Element:
    lat, lon, h = _geo(origin, wp.position)
    rel = h - _geo(origin, flight.home)[2]
    pm = _sub(folder, "Placemark")
    _sub(_sub(pm, "Point"), "coordinates", f"{lon:.9f},{lat:.9f}")
    _sub(pm, "wpml:index", i)
    if template:
        _sub(pm, "wpml:ellipsoidHeight", f"{h:.3f}")
        _sub(pm, "wpml:height", f"{rel:.3f}")
        _sub(pm, "wpml:useGlobalHeight", 0)
        _sub(pm, "wpml:useGlobalSpeed", 1)
        _sub(pm, "wpml:useGlobalHeadingParam", 0)
        _sub(pm, "wpml:useGlobalTurnParam", 0)
    else:
        _sub(pm, "wpml:executeHeight", f"{rel:.3f}")
        _sub(pm, "wpml:waypointSpeed", f"{speed:g}")
    hp = _sub(pm, "wpml:waypointHeadingParam")
    _sub(hp, "wpml:waypointHeadingMode", "smoothTransition")
    _sub(hp, "wpml:waypointHeadingAngle", f"{_signed_heading(wp.heading_deg):.1f}")
    _sub(hp, "wpml:waypointPoiPoint", "0.000000,0.000000,0.000000")
    _sub(hp, "wpml:waypointHeadingAngleEnable", 1)
    _sub(hp, "wpml:waypointHeadingPathMode", "followBadArc")
    tp = _sub(pm, "wpml:waypointTurnParam")
    _sub(tp, "wpml:waypointTurnMode", "toPointAndStopWithDiscontinuityCurvature")
    _sub(tp, "wpml:waypointTurnDampingDist", 0)
    _sub(pm, "wpml:useStraightLine", 1)
    return pm


def _xml(root: ET.Element) -> bytes:
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def dji_kmz(
    flight: Flight,
    origin: GeodeticOrigin,
    *,
    config: FlightConfig = FlightConfig(),
    dji: DjiConfig = DjiConfig(),
    created_ms: int | None = None,
) -> bytes:
    """DJI WPML route file (KMZ): ``wpmz/template.kml`` and ``wpmz/waylines.wpml``."""
    ms = created_ms if created_ms is not None else int(time.time() * 1000)
    tk = ET.Element(f"{{{KML_NS}}}kml")
    doc = _sub(tk, "Document")
    _sub(doc, "wpml:author", "fortezza")
    _sub(doc, "wpml:createTime", ms)
    _sub(doc, "wpml:updateTime", ms)
    _mission_config(doc, flight, config, dji)
    folder = _sub(doc, "Folder")
    _sub(folder, "wpml:templateType", "waypoint")
    _sub(folder, "wpml:templateId", 0)
    cs = _sub(folder, "wpml:waylineCoordinateSysParam")
    _sub(cs, "wpml:coordinateMode", "WGS84")
    _sub(cs, "wpml:heightMode", "relativeToStartPoint")
    _sub(folder, "wpml:autoFlightSpeed", config.cruise_speed_m_s)
    _sub(folder, "wpml:gimbalPitchMode", "usePointSetting")
    for i, wp in enumerate(flight.waypoints):
        _placemark(folder, i, wp, flight, origin, template=True, speed=config.cruise_speed_m_s)
        _actions(folder[-1], i, wp, config)

    wl = ET.Element(f"{{{KML_NS}}}kml")
    doc = _sub(wl, "Document")
    _mission_config(doc, flight, config, dji)
    folder = _sub(doc, "Folder")
    _sub(folder, "wpml:templateId", 0)
    _sub(folder, "wpml:executeHeightMode", "relativeToStartPoint")
    _sub(folder, "wpml:waylineId", 0)
    _sub(folder, "wpml:distance", f"{flight.distance_m:.1f}")
    _sub(folder, "wpml:duration", f"{flight.duration_s:.0f}")
    _sub(folder, "wpml:autoFlightSpeed", config.cruise_speed_m_s)
    for i, wp in enumerate(flight.waypoints):
        pm = _placemark(
            folder, i, wp, flight, origin, template=False, speed=config.cruise_speed_m_s
        )
        _actions(pm, i, wp, config)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("wpmz/template.kml", _xml(tk))
        z.writestr("wpmz/waylines.wpml", _xml(wl))
    return buf.getvalue()


# --- KML -------------------------------------------------------------------------------


def kml(
    flights: Sequence[Flight], origin: GeodeticOrigin, *, geoid_undulation_m: float | None = None
) -> str:
    """KML 2.2: per flight a folder with the route (line) and numbered waypoints.

    geoid_undulation_m: N of the geoid at the site (AMSL = ellipsoidal − N); with it
    altitudes are ``absolute`` (AMSL), without it ``relativeToGround`` above take-off.
    """
    root = ET.Element(f"{{{KML_NS}}}kml")
    doc = _sub(root, "Document")
    _sub(doc, "name", "Fortezza reinspection")
    mode = "absolute" if geoid_undulation_m is not None else "relativeToGround"
    for f in flights:
        folder = _sub(doc, "Folder")
        _sub(folder, "name", f"Flight {f.number}: {f.duration_s / 60:.1f} min, {f.n_photos} photos")
        home_h = _geo(origin, f.home)[2]

        def alt(h: float, home_h: float = home_h) -> float:
            return h - geoid_undulation_m if geoid_undulation_m is not None else h - home_h

        coords = []
        for p in f.path():
            lat, lon, h = _geo(origin, p)
            coords.append(f"{lon:.9f},{lat:.9f},{alt(h):.3f}")
        line = _sub(folder, "Placemark")
        _sub(line, "name", f"Route {f.number}")
        ls = _sub(line, "LineString")
        _sub(ls, "altitudeMode", mode)
        _sub(ls, "coordinates", " ".join(coords))
        n = 0
        for wp in f.waypoints:
            lat, lon, h = _geo(origin, wp.position)
            pm = _sub(folder, "Placemark")
            if wp.viewpoint is not None:
                n += 1
                _sub(pm, "name", f"F{f.number}-V{n}")
                _sub(
                    pm,
                    "description",
                    f"{wp.viewpoint.id} {wp.viewpoint.shot}: heading {wp.heading_deg:.1f}°, "
                    f"gimbal {wp.pitch_deg:.1f}°, {wp.photos} photo(s). {wp.viewpoint.reason}",
                )
            else:
                _sub(pm, "name", f"F{f.number} via")
            ext = _sub(pm, "ExtendedData")
            for k, v in (
                ("heading_deg", f"{wp.heading_deg:.1f}"),
                ("gimbal_pitch_deg", f"{wp.pitch_deg:.1f}"),
            ):
                d = _sub(ext, "Data")
                d.set("name", k)
                _sub(d, "value", v)
            pt = _sub(pm, "Point")
            _sub(pt, "altitudeMode", mode)
            _sub(pt, "coordinates", f"{lon:.9f},{lat:.9f},{alt(h):.3f}")
    return _xml(root).decode("utf-8")


def kmz(kml_text: str) -> bytes:
    """KMZ: the KML zipped as ``doc.kml``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("doc.kml", kml_text)
    return buf.getvalue()


def flight_files(
    flights: Sequence[Flight],
    origin: GeodeticOrigin,
    *,
    stem: str,
    config: FlightConfig = FlightConfig(),
    dji: DjiConfig = DjiConfig(),
    geoid_undulation_m: float | None = None,
) -> dict[str, bytes]:
    """{file name: content} of every format for every flight (``<stem>-f<N>.*`` when
    there are several flights), plus one KML/KMZ of them all."""
    import json

    from overlays.missions.plan import build_plan

    out: dict[str, bytes] = {}
    for f in flights:
        s = stem if len(flights) == 1 else f"{stem}-f{f.number}"
        out[f"{s}.plan"] = json.dumps(
            build_plan(f, origin, config=config), indent=2, allow_nan=False
        ).encode()
        out[f"{s}.kmz"] = dji_kmz(f, origin, config=config, dji=dji)
        out[f"{s}.litchi.csv"] = litchi_csv(f, origin, config=config).encode()
    text = kml(flights, origin, geoid_undulation_m=geoid_undulation_m)
    out[f"{stem}.kml"] = text.encode()
    out[f"{stem}.gis.kmz"] = kmz(text)
    return out


def flight_summary(flights: Sequence[Flight]) -> list[dict]:
    """Per flight: number, minutes, photos, distance, viewpoints, least clearance."""
    return [
        {
            "flight": f.number,
            "minutes": round(f.duration_s / 60, 2),
            "photos": f.n_photos,
            "distance_m": round(f.distance_m, 1),
            "viewpoints": len(f.viewpoints),
            "waypoints": len(f.waypoints),
            "detours": sum(bool(r.detour) for r in f.legs),
            "min_clearance_m": None
            if math.isinf(f.min_clearance_m)
            else round(f.min_clearance_m, 2),
            "notes": list(f.notes),
        }
        for f in flights
    ]
