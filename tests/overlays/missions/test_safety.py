"""Clearance from the model: a buttress in the way, a wall that cannot be crossed, a
viewpoint too close or hidden, an area the model does not cover."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from fortezza.config import Camera
from fortezza.errors import UserError
from overlays.missions.acquisition import check_shots
from overlays.missions.plan import FlightConfig, plan_flights
from overlays.missions.safety import Clearance
from tests.overlays.missions.test_formats import shot
from tests.overlays.missions.walls import WALL, box

BUTTRESS = ((-0.5, -2.5, 0.0), (0.5, 0.0, 6.0))
"""Projects 2.5 m south of the wall's face, between the two viewpoints."""
CANON = Camera(id="canon", width=2074, height=1382, params=(2262.0, 2262.0, 1037.0, 691.0))


def true_distance(boxes, path: np.ndarray, step: float = 0.005) -> float:
    """Closest approach of a polyline to a union of boxes, densely sampled, with the
    exact point-to-box distance (independent of open3d)."""
    pts = []
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(2, int(np.linalg.norm(b - a) / step))
        pts.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    p = np.vstack(pts)
    d = [
        np.linalg.norm(np.maximum(np.maximum(np.asarray(lo) - p, 0), p - np.asarray(hi)), axis=1)
        for lo, hi in boxes
    ]
    return float(np.min(d))


@pytest.fixture(scope="module")
def world():
    mesh = trimesh.util.concatenate([box(*WALL), box(*BUTTRESS)])
    return [WALL, BUTTRESS], Clearance(mesh.vertices, mesh.faces)


def test_a_leg_through_a_buttress_is_rerouted(world):
    mesh, clearance = world
    a, b = np.array([-4.0, -4.0, 2.0]), np.array([4.0, -4.0, 2.0])
    assert true_distance(mesh, np.vstack([a, b])) == pytest.approx(1.5, abs=0.01)
    assert clearance.leg_clearance(a, b) < 3.0
    route = clearance.route(a, b, safety_m=3.0)
    assert route is not None and route.detour in ("out", "over") and len(route.points) == 4
    assert true_distance(mesh, np.asarray(route.points)) >= 3.0 - 1e-3
    assert (
        route.clearance_m <= true_distance(mesh, np.asarray(route.points)) + 1e-3
    )  # a lower bound
    # a clear leg stays straight
    straight = clearance.route(a, a + [0, -2.0, 0], safety_m=3.0)
    assert straight is not None and straight.detour == "" and len(straight.points) == 2


def test_flights_keep_the_safety_distance_on_every_leg(world):
    mesh, clearance = world
    vps = [
        shot("W", (-3.0, 0.0, 2.0), (-4.0, -4.0, 2.0)),
        shot("E", (3.0, 0.0, 2.0), (4.0, -4.0, 2.0)),
    ]
    (f,) = plan_flights(
        vps, config=FlightConfig(home_site_m=(-4.0, -12.0, 0.0)), clearance=clearance,
        safety_distance_m=3.0,
    )  # fmt: skip
    assert any(r.detour for r in f.legs) and len(f.waypoints) > 2  # via points added
    assert true_distance(mesh, f.path()[1:-1]) >= 3.0 - 1e-3  # take-off/landing at home
    assert f.min_clearance_m >= 3.0 - 1e-3
    assert [w.viewpoint.id for w in f.waypoints if w.viewpoint] == ["W", "E"]


def test_a_leg_that_cannot_be_routed_is_refused_with_the_reason(world):
    _, clearance = world
    # north and south of the 6 m wall, and the site's ceiling below its top + safety
    vps = [
        shot("S", (0.0, 0.0, 2.0), (3.0, -4.0, 2.0)),
        shot("N", (0.0, 1.0, 2.0), (3.0, 5.0, 2.0)),
    ]
    with pytest.raises(UserError, match="no safe route from"):
        plan_flights(
            vps, config=FlightConfig(home_site_m=(3.0, -12.0, 0.0), max_altitude_m=8.0),
            clearance=clearance, safety_distance_m=3.0,
        )  # fmt: skip
    with pytest.raises(UserError, match="over the site's limit 20 m"):
        plan_flights(
            [shot("High", (2, 0, 5.0), (2, -4, 25.0))],
            config=FlightConfig(max_altitude_m=20.0),
            clearance=clearance,
        )
    # a viewpoint below the lowest hover height goes up to it, looking down
    (low,) = plan_flights([shot("Low", (4, 0, 0.2), (4, -4, 0.2))], clearance=clearance)
    (w,) = low.waypoints
    assert w.position[2] == pytest.approx(1.0) and w.pitch_deg < 0 and "raised" in low.notes[0]
    with pytest.raises(UserError, match="closer than 3 m to the structure"):
        plan_flights(
            vps[:1], config=FlightConfig(home_site_m=(0.0, -1.0, 0.0)), clearance=clearance
        )


def test_battery_budget_splits_the_flight():
    wall = box(*WALL)
    clearance = Clearance(wall.vertices, wall.faces)
    vps = [
        shot(f"V{i}", (x, 0.0, 2.0), (x, -4.0, 2.0), photos=5)
        for i, x in enumerate(range(-5, 6, 2))
    ]
    cfg = FlightConfig(home_site_m=(0.0, -12.0, 0.0), battery_min=1.0, reserve_fraction=0.25)
    flights = plan_flights(vps, config=cfg, clearance=clearance)
    assert len(flights) > 1
    assert sorted(v.id for f in flights for v in f.viewpoints) == sorted(v.id for v in vps)
    assert all(f.duration_s <= 1.0 * 60 * 0.75 or f.notes for f in flights)
    # one stop's photos + hold alone: (3 s + 5 × 1 s); the time adds up
    (one,) = plan_flights(
        vps[:1], config=FlightConfig(home_site_m=(-5.0, -12.0, 0.0)), clearance=clearance
    )
    legs = sum(r.length_m for r in one.legs)
    assert one.duration_s == pytest.approx(2 * one.transit_altitude_m / 3.0 + legs / 5.0 + 8.0)
    with pytest.raises(UserError, match="alone needs"):
        plan_flights(
            vps[:1],
            config=FlightConfig(home_site_m=(-5.0, -12.0, 0.0), battery_min=0.1),
            clearance=clearance,
        )


def test_shots_too_close_hidden_or_off_the_model(world):
    _, clearance = world
    close = shot("close", (-3.0, 0.0, 2.0), (-3.0, -2.0, 2.0))  # 2 m from the wall
    hidden = shot(
        "hidden", (0.8, 0.0, 2.0), (-3.5, -4.0, 2.0)
    )  # east of the buttress, from the west
    off = shot("off", (0.0, -9.0, 2.0), (0.0, -14.0, 2.0))  # nothing of the model there
    kept, notes = check_shots(
        [close, hidden, off], clearance, camera=CANON, safety_distance_m=3.0,
        max_standoff_m=30.0, cover_tol_m=0.3,
    )  # fmt: skip
    assert [k.id for k in kept] == ["close"]
    k = kept[0]
    assert float(clearance.distance(np.asarray(k.position)[None])[0]) >= 3.0 - 1e-3
    assert k.standoff_m > 2.0 and k.gsd_mm_per_px == pytest.approx(k.standoff_m * 1000 / 2262.0)
    assert any("moved back" in n for n in notes)
    assert any("hidden: the structure hides its target" in n for n in notes)
    assert any("off: the model does not cover its target" in n for n in notes)
