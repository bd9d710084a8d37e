"""The viewer without a browser: data and statuses against the fixture's known truth,
overlays built without a server, section, measure by ray, bad input, export, CLI."""

from __future__ import annotations

import shutil
import socket

import numpy as np
import pytest
import trimesh

from fortezza.errors import UserError
from overlays.monitoring.sensors import read_sensor_csv
from tests.viewer import site_builder as sb


@pytest.fixture(scope="module")
def app(viewer_site):
    from viewer.app import start

    # --presenter: the tools and the epoch on the server, where the tests reach them
    # (each browser's own view: tests/viewer/test_live.py).
    a = start(viewer_site, port=0, mode="engineer", presenter=True, refresh_s=0)
    yield a
    a.stop()


def test_statuses_follow_the_limits_of_site_toml(viewer_site):
    from viewer.data import load_site_data

    d = load_site_data(viewer_site)
    assert d.epochs == list(sb.EPOCHS)
    # 27-20 opened 0.7 mm (watch ≥ 0.5), 11-12 1.2 mm (alert ≥ 1.0); C2 0.26 mm > 0.8 × 0.3.
    assert d.pair_status("27-20", None) == "watch"
    assert d.pair_status("11-12", None) == "alert"
    assert d.crack_status("C1", None) == "alert"
    assert d.width_status("C2", None) == "watch"
    first = sb.EPOCHS[0]
    assert d.crack_status("C1", first) == "normal" and d.width_status("C2", first) == "normal"
    assert d.pair_state("11-12", sb.EPOCHS[1]).opening_mm == pytest.approx(0.2)
    # Crackmeter: 2.000 → 2.796 mm over 200 days: +0.8 mm, watch.
    assert d.sensor_status("CM1", None) == "watch"
    assert d.sensor_status("TH1", None) == "normal"
    (temp, hum) = d.sensors["TH1"]
    assert (temp.name, temp.unit, hum.unit) == ("temperature", "°C", "%")
    assert len(temp.times) == 200
    from viewer import describe

    assert describe.public_crack_label(d, "C1") == "Main crack · opened 1.2 mm · beyond its limit"
    assert "0.26 mm wide at its widest; the limit is 0.30 mm" in describe.plain_crack_text(d, "C2")


def test_malformed_sensor_csv_names_the_line(tmp_path):
    from viewer.data import load_site_data

    site = sb.build_site(tmp_path / "s", model=False)
    p = site.root / "sensors" / "CM1.csv"
    p.write_text("time,opening [mm]\n2026-01-01T00:00,1.0\nyesterday,2\n", encoding="utf-8")
    with pytest.raises(UserError, match="CM1.csv:3: 'yesterday' is not an ISO 8601 time"):
        read_sensor_csv(p)
    d = load_site_data(site)
    assert "CM1" not in d.sensors and "Sensor CM1: readings could not be read." in d.notes


def test_overlays_are_built_without_a_server_then_installed(app):
    from overlays.scene.cracks import CrackOverlay
    from overlays.scene.geometry import tube_mesh

    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.5, 0.0, 2.0]])
    v, f = tube_mesh(pts, radius_m=0.02, sides=8)
    assert v.shape == (24, 3) and f.shape == (2 * 8 * 2, 3)
    # Every ring vertex lies at the radius from its centre point.
    r = np.linalg.norm(v.reshape(3, 8, 3) - pts[:, None], axis=2)
    assert np.allclose(r, 0.02, atol=1e-6)
    ov = CrackOverlay(crack_id="X", polyline_site_m=pts, normal_site=np.array([0, -1.0, 0]))
    assert ov.handles == {}  # nothing drawn until installed
    # The app installed its overlays under named scene paths.
    for name in (
        "/site/mesh",
        "/overlays/cracks/C1/line",
        "/overlays/cracks/C1/label",
        "/overlays/pairs/27-20/link",
        "/overlays/pairs/11-12/moving",
        "/overlays/sensors/TH1/icon",
    ):
        assert app.server.scene.get_handle_by_name(name) is not None, name
    assert app.cracks["C1"].handles["label"].text.startswith("C1 · opening +1.20 mm")
    assert app.cracks["C2"].label == "C2 · width 0.26 mm · watch"


def test_crack_drawn_on_the_wall_surface(app):
    ov = app.cracks["C1"]
    # The front face is y = -0.4; the normal points out of it (towards -y).
    assert np.allclose(ov.polyline_site_m[:, 1], sb.WALL_Y_M[0], atol=1e-4)
    assert ov.normal_site @ np.array([0.0, -1.0, 0.0]) > 0.99


def test_epoch_slider_shows_earlier_states(app):
    app.set_epoch(sb.EPOCHS[0])
    try:
        assert app.cracks["C1"].status == "normal"
        assert "+0.00 mm" in app.cracks["C1"].handles["label"].text
        moving = app.pairs["27-20"].handles["moving"].position
        assert moving[0] == pytest.approx(0.25, abs=1e-9)
    finally:
        app.set_epoch(sb.EPOCHS[-1])
    assert app.pairs["27-20"].handles["moving"].position[0] == pytest.approx(0.2507, abs=1e-6)


def test_measure_from_click_rays(app):
    # Rays from a camera 5 m in front of the wall through two points 1.5 m apart.
    eye = np.array([0.0, -5.0, 2.0])
    hits = [app.surface.cast(eye, np.array(p) - eye) for p in ((-0.5, -0.4, 1.5), (1.0, -0.4, 1.5))]
    assert app.surface.cast(eye, np.array([0.0, -1.0, 0.0])) is None  # looking away
    app.measure.clear()
    for h in hits:
        app.measure.add_point(h)
    assert app.measure.distance_mm == pytest.approx(1500.0, abs=0.5)
    app.measure.clear()


def test_section_plane_cuts_the_model(app):
    sec = app.section
    sec.apply(enabled=True, axis=0, offset_m=3.0, flip=False)  # x = 0, keep x >= 0
    assert sec.n_outline_segments > 0
    node = app.server.scene.get_handle_by_name("/tools/section/outline")
    assert node is not None
    sec.apply(enabled=False, axis=0, offset_m=0, flip=False)
    assert app.server.scene.get_handle_by_name("/tools/section/outline") is None


def test_clip_mesh_is_exact_and_keeps_uvs():
    from viewer.section import clip_mesh, section_outline

    m = sb.wall_mesh(subdivisions=2)
    cut = clip_mesh(m, np.array([0.7, 0, 0]), np.array([1.0, 0, 0]))
    assert cut.bounds[0][0] == pytest.approx(0.7) and cut.bounds[1][0] == pytest.approx(3.0)
    assert cut.visual.uv.shape == (len(cut.vertices), 2)
    # The kept front face is (3 - 0.7) m × 4 m; its UVs still map x linearly.
    front = cut.area_faces[cut.face_normals[:, 1] < -0.99].sum()
    assert front == pytest.approx(2.3 * 4.0, rel=1e-6)
    u_expected = (cut.vertices[:, 0] + 3.0) / 6.0
    on_front = np.isclose(cut.vertices[:, 1], -0.4)
    assert np.allclose(cut.visual.uv[on_front, 0], u_expected[on_front], atol=1e-9)
    outline = section_outline(m, np.array([0.7, 0, 0]), np.array([1.0, 0, 0]))
    assert np.allclose(outline[..., 0], 0.7)
    # Perimeter of the 0.8 m × 4 m section.
    assert np.linalg.norm(outline[:, 1] - outline[:, 0], axis=1).sum() == pytest.approx(9.6)
    assert clip_mesh(m, np.array([5.0, 0, 0]), np.array([1.0, 0, 0])) is None


def test_pilot_mode_plans_viewpoints_for_what_exceeds_limits(viewer_site):
    from viewer.app import start

    a = start(viewer_site, port=0, mode="pilot")
    try:
        vps = a.pilot.viewpoints
        subjects = {(v.kind, v.subject_id) for v in vps}
        assert ("pair", "11-12") in subjects and ("crack", "C2") in subjects
        assert vps[0].status == "alert"  # most severe first
        for v in vps:  # in front of the wall, looking at it
            assert v.position[1] < sb.WALL_Y_M[0] and v.look_at[1] == pytest.approx(-0.4, abs=0.06)
        assert a.server.scene.get_handle_by_name("/overlays/pilot/viewpoints/1/frustum")
        assert len(a.pilot.buttons) == len(vps)
        assert not a.pairs  # marker frames are for engineers
    finally:
        a.stop()


def test_a_site_with_only_a_model(tmp_path):
    from viewer.app import start

    site = sb.build_site(tmp_path / "s", monitoring=False)
    a = start(site, port=0, mode="engineer")
    try:
        assert not a.data.has_monitoring
        assert "No monitoring data yet: no charts to show." in a.data.notes
        assert not a.pairs and set(a.cracks) == {"C1", "C2"}  # polylines from site.toml
        assert a.sensors["TH1"].label == "TH1"  # no readings
    finally:
        a.stop()


def test_bad_input_gives_one_line_errors(tmp_path, viewer_site):
    from viewer.app import ViewerApp, check_port_free

    no_model = sb.build_site(tmp_path / "a", model=False, monitoring=False)
    with pytest.raises(UserError, match="no model yet"):
        ViewerApp(no_model)
    corrupt = sb.build_site(tmp_path / "b", monitoring=False)
    glb = corrupt.model_dir / "mesh.glb"
    glb.write_bytes(glb.read_bytes()[:200])
    with pytest.raises(UserError, match="cannot be read as glTF|not a GLB"):
        ViewerApp(corrupt)
    glb.write_bytes(b"PK\x03\x04 a zip file")
    with pytest.raises(UserError, match="not a GLB"):
        ViewerApp(corrupt)
    with pytest.raises(UserError, match="--mode"):
        ViewerApp(viewer_site, mode="tourist")  # type: ignore[arg-type]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(UserError, match="in use"):
            check_port_free("127.0.0.1", s.getsockname()[1])


def test_untextured_model_is_drawn_and_said(tmp_path, caplog):
    from viewer.scene import load_model

    site = sb.build_site(tmp_path / "s", textured=False, monitoring=False)
    m = load_model(site)
    assert not m.textured
    assert "no texture" in caplog.text
    assert isinstance(m.mesh, trimesh.Trimesh)


def test_cli_errors_are_one_line(tmp_path, capsys):
    from fortezza.cli import main

    site = sb.build_site(tmp_path / "s", model=False, monitoring=False)
    assert main(["view", str(site.root)]) == 2
    assert main(["export-static", str(site.root), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "no model yet" in err and "Traceback" not in err
    assert main(["view", "--help"]) == 0
    assert main(["export-static", "--help"]) == 0


def test_static_export_is_self_contained(viewer_site, tmp_path):
    from viewer.export import MARK, export_static

    out = tmp_path / "www"
    res = export_static(viewer_site, out)
    for f in ("index.html", "plotly.min.js", "viewer/index.html", "viewer/scene.viser", MARK):
        assert (out / f).is_file(), f
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "cdn." not in page and "https://" not in page  # offline
    assert str(viewer_site.root) not in page
    assert res.n_charts >= 5 and page.count('class="plotly-graph-div"') == res.n_charts
    assert "Guided tour" in page and "The main crack" in page
    assert (out / "viewer" / "scene.viser").stat().st_size == res.scene_bytes > 10_000
    export_static(viewer_site, out)  # a re-export replaces its own folder
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    with pytest.raises(UserError, match="not a Fortezza export"):
        export_static(viewer_site, foreign)
    assert (foreign / "keep.txt").exists()
    shutil.rmtree(out)


def test_statuses_from_the_monitoring_store(tmp_path):
    """With monitoring.sqlite the store's verdicts colour the latest epoch; earlier
    epochs still use the limits (the store judges the present)."""
    from overlays.monitoring.pipeline import run as monitor
    from viewer.data import load_site_data

    site = sb.build_site(tmp_path / "s")
    res = monitor(site, show_progress=False)
    d = load_site_data(site)
    assert d.store_statuses[("pair", "11-12")] == res.statuses["pair"]["11-12"] == "alert"
    assert d.crack_status("C1", None) == res.statuses["crack"]["C1"]
    assert d.crack_status("C2", None) == res.statuses["crack"]["C2"]
    assert d.crack_status("C1", sb.EPOCHS[0]) == "normal"


def test_sensor_readings_from_the_monitoring_store(tmp_path):
    """Once `fortezza monitor` has taken the CSV readings in, the viewer reads them
    from the store: the same values, in the CSV's column order, even with the CSV
    gone (a PostgreSQL store need not sit beside the files)."""
    from overlays.monitoring.pipeline import run as monitor
    from viewer.data import load_site_data, sensor_series

    site = sb.build_site(tmp_path / "s")
    monitor(site, show_progress=False)
    csv_th = sensor_series(read_sensor_csv(site.root / "sensors" / "TH1.csv"))
    (site.root / "sensors" / "TH1.csv").unlink()
    d = load_site_data(site)
    got = d.sensors["TH1"]
    assert [s.name for s in got] == [s.name for s in csv_th] == ["temperature", "humidity"]
    for a, b in zip(got, csv_th, strict=True):
        assert a.unit == b.unit and a.times == b.times
        np.testing.assert_allclose(a.values, b.values)
    assert not any("TH1" in n for n in d.notes)
