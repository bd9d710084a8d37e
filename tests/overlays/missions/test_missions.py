"""Reinspection viewpoints, WGS84 conversion and the QGroundControl plan."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest

from fortezza.config import Camera, GeodeticOrigin
from fortezza.io import read_json
from overlays.missions import geodesy
from overlays.missions.plan import FlightConfig, build_plan, plan_flights
from overlays.missions.viewpoints import (
    ViewpointConfig,
    gsd_mm_per_px,
    plan_viewpoints,
    standoff_for_gsd,
    viewpoint_geometry,
)
from tests.overlays.monitoring.synthetic import MARKER_XZ, make_site

LIVORNO = GeodeticOrigin(lat_deg=43.55257, lon_deg=10.30345, alt_m=2.0)
CANON = Camera(
    id="canon",
    width=5184,
    height=3456,
    sensor_width_mm=22.3,
    sensor_height_mm=14.9,
    focal_length_mm=24.0,
)
SONY = Camera(
    id="sony",
    width=9504,
    height=6336,
    sensor_width_mm=35.7,
    sensor_height_mm=23.8,
    focal_length_mm=135.0,
)


def test_wgs84_round_trip_and_local_scale():
    from pyproj import Geod

    for p in ([0, 0, 0], [12.5, -40.0, 7.25], [300.0, 250.0, 60.0]):
        lat, lon, alt = geodesy.site_to_wgs84(LIVORNO, p)
        assert geodesy.wgs84_to_site(LIVORNO, lat, lon, alt) == pytest.approx(p, abs=1e-6)
    # 1 m north / east at the origin: the meridian and prime-vertical radii of WGS84.
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    phi = math.radians(LIVORNO.lat_deg)
    m = a * (1 - e2) / (1 - e2 * math.sin(phi) ** 2) ** 1.5
    n = a / math.sqrt(1 - e2 * math.sin(phi) ** 2)
    lat, _, _ = geodesy.site_to_wgs84(LIVORNO, [0, 1, 0])
    _, lon, _ = geodesy.site_to_wgs84(LIVORNO, [1, 0, 0])
    assert math.radians(lat - LIVORNO.lat_deg) * (m + LIVORNO.alt_m) == pytest.approx(1.0, abs=1e-6)
    assert math.radians(lon - LIVORNO.lon_deg) * (n + LIVORNO.alt_m) * math.cos(
        phi
    ) == pytest.approx(1.0, abs=1e-6)
    # 100 m east, 50 m north on the ground: the geodesic distance (Karney) agrees.
    lat, lon, _ = geodesy.site_to_wgs84(LIVORNO, [100.0, 50.0, 0.0])
    _, _, dist = Geod(ellps="WGS84").inv(LIVORNO.lon_deg, LIVORNO.lat_deg, lon, lat)
    assert dist == pytest.approx(math.hypot(100, 50), abs=0.01)


def test_ground_sample_distance_of_the_reference_cameras():
    # Livorno study: Canon EOS M 24 mm at 3 m → 0.54 mm/px; Kye et al.: Sony A7R IV 135 mm.
    assert gsd_mm_per_px(CANON, 3.0) == pytest.approx(3000 * (22.3 / 5184) / 24.0, rel=1e-9)
    assert gsd_mm_per_px(CANON, 3.0) == pytest.approx(0.538, abs=0.001)
    d = standoff_for_gsd(SONY, 0.1)
    assert gsd_mm_per_px(SONY, d) == pytest.approx(0.1) and d == pytest.approx(3.59, abs=0.01)


def test_viewpoint_looks_along_the_normal_and_respects_safety():
    cfg = ViewpointConfig(safety_distance_m=3.0)
    target, normal = np.array([1.0, 0.0, 2.0]), np.array([0.0, -1.0, 0.0])
    pos, standoff, gsd, notes = viewpoint_geometry(
        target, normal, camera=SONY, needed_gsd_mm_per_px=0.1, config=cfg
    )
    assert pos == pytest.approx(target + standoff * normal) and standoff == pytest.approx(
        3.59, abs=0.01
    )
    assert notes == []
    pos, standoff, gsd, notes = viewpoint_geometry(
        target, normal, camera=CANON, needed_gsd_mm_per_px=0.1, config=cfg
    )
    assert (
        standoff == 3.0
        and gsd == pytest.approx(gsd_mm_per_px(CANON, 3.0))
        and "longer lens" in notes[0]
    )


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    s, _ = make_site(
        tmp_path_factory.mktemp("missions") / "site",
        n_epochs=4,
        anomaly_index=None,
        sensor_hours=24,
    )
    return s


def test_plan_viewpoints_locates_pairs_and_fine_cracks(site):
    vps = plan_viewpoints(
        site,
        statuses={("pair", "27-20"): "alert", ("crack", "C2"): "watch", ("pair", "3-4"): "normal"},
    )
    assert [v.id for v in vps] == ["pair-27-20", "crack-C2"]  # alert first; normal left out
    pair, crack = vps
    mid = np.mean(
        [[MARKER_XZ[27][0], 0, MARKER_XZ[27][1]], [MARKER_XZ[20][0], 0, MARKER_XZ[20][1]]], axis=0
    )
    assert pair.target == pytest.approx(mid, abs=0.01)  # from the latest marker map
    assert pair.normal == pytest.approx((0, -1, 0), abs=1e-6)  # markers' z axes
    assert pair.position[1] == pytest.approx(-pair.standoff_m, abs=0.01)
    assert pair.heading_deg == pytest.approx(0.0, abs=1e-6) and pair.pitch_deg == pytest.approx(
        0.0, abs=1e-6
    )
    assert crack.needed_gsd_mm_per_px == pytest.approx(0.1) and crack.gsd_mm_per_px <= 0.1 + 1e-9
    assert crack.camera_id == "sony135"  # the finest GSD of site.toml
    assert crack.target == pytest.approx((2.05, 0.0, 1.25), abs=1e-6)  # polyline midpoint
    assert "crack C2 is watch" in crack.reason
    canon = plan_viewpoints(
        site, statuses={("crack", "C2"): "alert"}, config=ViewpointConfig(camera_id="canon")
    )
    assert canon[0].standoff_m == 3.0 and "longer lens" in canon[0].reason


def test_qgroundcontrol_plan_visits_every_viewpoint(site):
    vps = plan_viewpoints(site, include_all=True)
    (flight,) = plan_flights(vps, config=FlightConfig(home_site_m=(0.0, -20.0, 0.0)))
    plan = build_plan(flight, LIVORNO)
    assert (
        plan["fileType"] == "Plan"
        and plan["version"] == 1
        and plan["groundStation"] == "QGroundControl"
    )
    mission = plan["mission"]
    assert mission["version"] == 2 and mission["firmwareType"] == 12 and mission["vehicleType"] == 2
    items = mission["items"]
    assert [i["doJumpId"] for i in items] == list(range(1, len(items) + 1))
    assert all(i["type"] == "SimpleItem" for i in items)
    cmds = [i["command"] for i in items]
    assert cmds[0] == 22 and cmds[-1] == 20
    assert cmds[1:-2] == [16, 1000, 2000] * len(vps) and cmds[-2] == 16  # back over home
    home = mission["plannedHomePosition"]
    assert geodesy.wgs84_to_site(LIVORNO, *home) == pytest.approx([0, -20, 0], abs=1e-3)
    seen = []
    for it in items:
        if it["command"] == 16:
            lat, lon, rel = it["params"][4:7]
            assert it["frame"] == 3 and it["Altitude"] == rel
            p = geodesy.wgs84_to_site(LIVORNO, lat, lon, home[2] + rel)
            seen.append(p)
    want = sorted(tuple(v.position) for v in vps)
    got = sorted(tuple(p) for p in seen[:-1])
    assert np.allclose(got, want, atol=0.02)  # metres: lat/lon + relative altitude round-trip
    fence = plan["geoFence"]["circles"][0]
    c = geodesy.wgs84_to_site(LIVORNO, *fence["circle"]["center"], LIVORNO.alt_m)
    assert all(np.hypot(*(np.asarray(p)[:2] - c[:2])) < fence["circle"]["radius"] for p in want)
    json.dumps(plan, allow_nan=False)  # strict JSON: QGroundControl rejects NaN


def test_mission_step_writes_every_format_and_report(site):
    from overlays.missions.pipeline import MissionConfig, run
    from overlays.monitoring.pipeline import run as monitor
    from tests.overlays.missions.walls import write_model

    write_model(site)
    monitor(site, show_progress=False)
    quiet = run(site, config=MissionConfig(date="2026-05-01"), show_progress=False)
    assert quiet.plan is None and "no reinspection flight needed" in quiet.notes[0]  # all normal
    assert not quiet.files
    cfg = MissionConfig(date="2026-05-02", include_all=True)
    full = run(site, config=cfg, show_progress=False)
    assert full.plan is not None and full.plan.exists()
    names = sorted(p.name for p in full.files)
    assert names == sorted(
        f"2026-05-02{s}" for s in (".plan", ".kmz", ".litchi.csv", ".kml", ".gis.kmz", ".csv")
    )
    rows = list(csv.DictReader(io.StringIO(full.csv.read_text())))
    assert [r["id"] for r in rows] == [v.id for v in full.viewpoints]
    assert float(rows[0]["lat_deg"]) == pytest.approx(43.5526, abs=0.001)
    report = read_json(site.report_path("mission"))
    assert (
        report["n_viewpoints"] == len(full.viewpoints)
        and report["plan"] == "missions/2026-05-02.plan"
        and report["flights"][0]["min_clearance_m"] >= 3.0 - 1e-3
    )
    assert run(site, config=cfg, show_progress=False).skipped


def test_a_site_without_camera_optics_plans_nothing_and_says_why(tmp_path):
    from fortezza.site import SiteFolder
    from overlays.missions.pipeline import MissionConfig, run

    root = tmp_path / "site"
    root.mkdir()
    (root / "site.toml").write_text('[site]\nname = "Own photos"\n[[pairs]]\nid = "P"\nmarkers = [1, 2]\ncrack = "C"\n'
                                    '[[cracks]]\nid = "C"\n[markers]\n[[markers.list]]\nid = 1\nsize_m = 0.1\n'
                                    '[[markers.list]]\nid = 2\nsize_m = 0.1\n')  # fmt: skip
    site = SiteFolder(root)
    assert plan_viewpoints(site) == []  # nothing anomalous: no camera needed
    result = run(
        site, config=MissionConfig(include_all=True, date="2026-01-01"), show_progress=False
    )
    assert result.plan is None and "no camera" in result.notes[0]
