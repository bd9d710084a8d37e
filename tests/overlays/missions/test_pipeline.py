"""`fortezza mission` end to end: reinspection, re-survey and refusals that write nothing."""

from __future__ import annotations

import time

import pytest

from fortezza.errors import UserError
from overlays.missions.pipeline import MissionConfig, run
from overlays.missions.plan import FlightConfig
from overlays.monitoring.pipeline import run as monitor
from tests.overlays.missions.walls import box, write_model
from tests.overlays.monitoring.synthetic import make_site


@pytest.fixture()
def alerted(tmp_path):
    site, truth = make_site(
        tmp_path / "site", n_epochs=4, anomaly_index=2, step_mm=3.0, sensor_hours=24
    )
    monitor(site, show_progress=False)
    return site


def written(site):
    return sorted(p.name for p in site.missions_dir.glob("*")) if site.missions_dir.exists() else []


def test_reinspection_of_the_alerted_pair_in_seconds(alerted):
    write_model(alerted)
    t = time.perf_counter()
    r = run(alerted, config=MissionConfig(date="2026-06-01"), show_progress=False)
    seconds = time.perf_counter() - t
    assert seconds < 10  # "planning takes seconds" (2 shared cores)
    pairs = {v.subject_id for v in r.viewpoints if v.kind == "pair"}
    assert "27-20" in pairs
    shots = [v for v in r.viewpoints if v.subject_id == "27-20"]
    assert len(shots) == 9 and all(20 in v.in_frame and 27 in v.in_frame for v in shots)
    assert r.flights and all(f.min_clearance_m >= 3.0 - 1e-3 for f in r.flights)
    assert sum(f.n_photos for f in r.flights) == sum(v.photos for v in r.viewpoints)


def test_survey_of_the_whole_structure(alerted):
    write_model(alerted)
    r = run(
        alerted,
        config=MissionConfig(date="2026-06-02", survey=True, flight=FlightConfig(battery_min=10)),
        show_progress=False,
    )
    assert r.viewpoints and all(v.kind == "survey" for v in r.viewpoints)
    assert len(r.flights) >= 2 and any("flights: the battery" in n for n in r.notes)
    assert all(f.duration_s <= 10 * 60 * 0.75 for f in r.flights)
    names = written(alerted)
    assert "2026-06-02-f1.plan" in names and "2026-06-02-f2.kmz" in names


def test_refusals_write_nothing(alerted, tmp_path):
    site = alerted
    # no model
    with pytest.raises(UserError, match="no model to check"):
        run(site, config=MissionConfig(date="2026-06-01"), show_progress=False)
    # an area the model does not cover: the wall ends below pair 3-4 (z = 3 m)
    write_model(site)
    (site.model_dir / "mesh_full.ply").unlink()
    low = box((-6.0, 0.0, 0.0), (6.0, 1.0, 2.0))
    site.model_dir.mkdir(exist_ok=True)
    low.export(site.model_dir / "mesh_full.ply")
    with pytest.raises(UserError, match="3-4: no shot can be taken"):
        run(site, config=MissionConfig(date="2026-06-01", include_all=True), show_progress=False)
    # a leg that cannot be routed: home behind a 120 m long wall, ceiling below its top
    write_model(site, box((-60.0, 0.0, 0.0), (60.0, 1.0, 6.0)))
    with pytest.raises(UserError, match="no safe route"):
        run(
            site,
            config=MissionConfig(
                date="2026-06-01",
                flight=FlightConfig(home_site_m=(0.0, 12.0, 0.0), max_altitude_m=8.0),
            ),
            show_progress=False,
        )
    # no geodetic origin
    toml = site.config_path.read_text()
    site.config_path.write_text(
        toml.replace("[site.origin]\nlat_deg = 43.55257\nlon_deg = 10.30345\nalt_m = 2.0\n", "")
    )
    with pytest.raises(UserError, match=r"no \[site.origin\]"):
        run(site, config=MissionConfig(date="2026-06-01"), show_progress=False)
    assert written(site) == []
