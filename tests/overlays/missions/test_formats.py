"""DJI WPML, Litchi CSV and KML: structure, coordinates back to the site frame within
centimetres, headings and gimbal pitch as planned."""

from __future__ import annotations

import csv
import io
import json
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from fortezza.config import GeodeticOrigin
from overlays.missions import geodesy
from overlays.missions.formats import (
    KML_NS,
    LITCHI_COLUMNS,
    WPML_NS,
    dji_kmz,
    flight_files,
    kml,
    litchi_csv,
)
from overlays.missions.plan import FlightConfig, plan_flights
from overlays.missions.safety import Clearance
from overlays.missions.viewpoints import (
    Viewpoint,
    heading_pitch_deg,
)
from tests.overlays.missions.walls import WALL, box

ORIGIN = GeodeticOrigin(lat_deg=43.55257, lon_deg=10.30345, alt_m=47.3)
NS = {"kml": KML_NS, "wpml": WPML_NS}


def shot(vid: str, target, look_from, photos: int = 2) -> Viewpoint:
    target, pos = np.asarray(target, float), np.asarray(look_from, float)
    heading, pitch = heading_pitch_deg(pos, target)
    d = float(np.linalg.norm(pos - target))
    return Viewpoint(
        id=vid, kind="pair", subject_id=vid, status="alert", target=tuple(target),
        normal=(0.0, -1.0, 0.0), position=tuple(pos), look_at=tuple(target), standoff_m=d,
        gsd_mm_per_px=d / 2.262, needed_gsd_mm_per_px=0.5, camera_id="canon",
        heading_deg=heading, pitch_deg=pitch, footprint_m=(2.0, 1.3), hfov_deg=49.0,
        vfov_deg=34.0, reason="test", photos=photos,
    )  # fmt: skip


@pytest.fixture(scope="module")
def flight():
    # Looking at the wall (south face y = 0) from the south-west, south and south-east,
    # one from below (pitch up) and one from above (pitch down).
    vps = [
        shot("A", (-3.0, 0.0, 2.0), (-5.0, -4.0, 1.2)),
        shot("B", (0.0, 0.0, 3.0), (0.0, -6.5, 3.0), photos=3),
        shot("C", (3.0, 0.0, 1.0), (4.5, -8.0, 6.0)),
    ]
    mesh = box(*WALL)
    clearance = Clearance(mesh.vertices, mesh.faces)
    (f,) = plan_flights(
        vps,
        config=FlightConfig(home_site_m=(0.0, -20.0, 0.0)),
        clearance=clearance,
        safety_distance_m=3.0,
    )
    return f


def site_of(lat, lon, alt):
    return geodesy.wgs84_to_site(ORIGIN, lat, lon, alt)


def home_alt(f):
    return geodesy.site_to_wgs84(ORIGIN, f.home)[2]


def test_dji_wpml_kmz_structure_and_round_trip(flight):
    data = dji_kmz(flight, ORIGIN)
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        assert sorted(z.namelist()) == ["wpmz/template.kml", "wpmz/waylines.wpml"]
        template = ET.fromstring(z.read("wpmz/template.kml"))
        waylines = ET.fromstring(z.read("wpmz/waylines.wpml"))
    for root in (template, waylines):
        assert root.tag == f"{{{KML_NS}}}kml"
        mc = root.find("kml:Document/wpml:missionConfig", NS)
        assert mc.findtext("wpml:finishAction", namespaces=NS) == "goHome"
        assert mc.find("wpml:droneInfo/wpml:droneEnumValue", NS) is not None
    folder = waylines.find("kml:Document/kml:Folder", NS)
    assert folder.findtext("wpml:executeHeightMode", namespaces=NS) == "relativeToStartPoint"
    tfolder = template.find("kml:Document/kml:Folder", NS)
    assert tfolder.findtext("wpml:templateType", namespaces=NS) == "waypoint"
    assert (
        tfolder.findtext("wpml:waylineCoordinateSysParam/wpml:heightMode", namespaces=NS)
        == "relativeToStartPoint"
    )
    pms = folder.findall("kml:Placemark", NS)
    tpms = tfolder.findall("kml:Placemark", NS)
    assert len(pms) == len(tpms) == len(flight.waypoints)
    h0 = home_alt(flight)
    for i, (pm, tpm, wp) in enumerate(zip(pms, tpms, flight.waypoints, strict=True)):
        assert int(pm.findtext("wpml:index", namespaces=NS)) == i
        lon, lat = (
            float(x) for x in pm.findtext("kml:Point/kml:coordinates", namespaces=NS).split(",")
        )
        rel = float(pm.findtext("wpml:executeHeight", namespaces=NS))
        assert site_of(lat, lon, h0 + rel) == pytest.approx(wp.position, abs=0.02)
        ell = float(tpm.findtext("wpml:ellipsoidHeight", namespaces=NS))
        assert site_of(lat, lon, ell) == pytest.approx(wp.position, abs=0.02)
        heading = float(
            pm.findtext("wpml:waypointHeadingParam/wpml:waypointHeadingAngle", namespaces=NS)
        )
        assert -180 <= heading <= 180
        assert (heading - wp.heading_deg + 180) % 360 - 180 == pytest.approx(0, abs=0.06)
        acts = pm.findall("wpml:actionGroup/wpml:action", NS)
        funcs = [a.findtext("wpml:actionActuatorFunc", namespaces=NS) for a in acts]
        if wp.viewpoint is None:
            assert funcs == []
            continue
        assert funcs == ["gimbalRotate", "hover"] + ["takePhoto"] * wp.photos
        pitch = float(
            acts[0].findtext(
                "wpml:actionActuatorFuncParam/wpml:gimbalPitchRotateAngle", namespaces=NS
            )
        )
        assert pitch == pytest.approx(wp.viewpoint.pitch_deg, abs=0.06)
    # the planned headings face the targets: A from the south-west looks north-east
    a = next(w for w in flight.waypoints if w.viewpoint and w.viewpoint.id == "A")
    assert 0 < a.heading_deg < 90 and a.pitch_deg > 0  # below its target: looks up
    c = next(w for w in flight.waypoints if w.viewpoint and w.viewpoint.id == "C")
    assert 270 < c.heading_deg < 360 and c.pitch_deg < 0


def test_litchi_csv_round_trip(flight):
    rows = list(csv.reader(io.StringIO(litchi_csv(flight, ORIGIN))))
    assert tuple(rows[0]) == tuple(LITCHI_COLUMNS) and len(rows[0]) == 8 + 30 + 8
    h0 = home_alt(flight)
    for row, wp in zip(rows[1:], flight.waypoints, strict=True):
        r = dict(zip(rows[0], row, strict=True))
        assert r["altitudemode"] == "0"  # relative to take-off
        p = site_of(float(r["latitude"]), float(r["longitude"]), h0 + float(r["altitude(m)"]))
        assert p == pytest.approx(wp.position, abs=0.02)
        assert float(r["heading(deg)"]) == pytest.approx(wp.heading_deg % 360, abs=0.06)
        assert float(r["gimbalpitchangle"]) == pytest.approx(wp.pitch_deg, abs=0.06)
        types = [int(r[f"actiontype{i}"]) for i in range(1, 16)]
        if wp.viewpoint is not None:
            assert types[: 1 + wp.photos] == [0] + [1] * wp.photos and r["actionparam1"] == "3000"
            assert set(types[1 + wp.photos :]) == {-1}
        else:
            assert set(types) == {-1}


@pytest.mark.parametrize("geoid", [None, 48.9])
def test_kml_route_and_waypoints(flight, geoid):
    root = ET.fromstring(kml([flight], ORIGIN, geoid_undulation_m=geoid))
    line = root.find(".//kml:LineString", NS)
    mode = line.findtext("kml:altitudeMode", namespaces=NS)
    assert mode == ("absolute" if geoid is not None else "relativeToGround")
    h0 = home_alt(flight)

    def back(c: str) -> np.ndarray:
        lon, lat, alt = (float(x) for x in c.split(","))
        return site_of(lat, lon, alt + geoid if geoid is not None else alt + h0)

    pts = [back(c) for c in line.findtext("kml:coordinates", namespaces=NS).split()]
    assert np.allclose(pts, flight.path(), atol=0.02)
    named = [
        pm for pm in root.iter(f"{{{KML_NS}}}Placemark") if pm.find("kml:Point", NS) is not None
    ]
    assert len(named) == len(flight.waypoints)
    for pm, wp in zip(named, flight.waypoints, strict=True):
        p = back(pm.findtext("kml:Point/kml:coordinates", namespaces=NS))
        assert p == pytest.approx(wp.position, abs=0.02)
    assert [
        pm.findtext("kml:name", namespaces=NS)
        for pm in named
        if "via" not in pm.findtext("kml:name", namespaces=NS)
    ] == ["F1-V1", "F1-V2", "F1-V3"]


def test_flight_files_are_complete_and_strict(flight):
    files = flight_files([flight], ORIGIN, stem="2026-06-01")
    assert sorted(files) == sorted(
        [
            "2026-06-01.plan",
            "2026-06-01.kmz",
            "2026-06-01.litchi.csv",
            "2026-06-01.kml",
            "2026-06-01.gis.kmz",
        ]
    )
    plan = json.loads(files["2026-06-01.plan"])
    assert plan["fileType"] == "Plan"
    with zipfile.ZipFile(io.BytesIO(files["2026-06-01.gis.kmz"])) as z:
        assert z.namelist() == ["doc.kml"] and z.read("doc.kml") == files["2026-06-01.kml"]
