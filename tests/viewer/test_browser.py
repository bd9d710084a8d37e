"""The viewer in a real headless Chromium: the model is drawn, labels show, a click on
a crack opens its chart, pilot buttons move the camera, the static export loads from
a plain file server, ten browsers at once all get the scene."""

from __future__ import annotations

import functools
import http.server
import threading
import time
import urllib.request

import numpy as np
import pytest

from tests.viewer.conftest import (
    VIEWPORT,
    canvas_shot,
    dismiss_notifications,
    open_viewer,
    project,
    settle,
    wait_for,
)

pytestmark = pytest.mark.browser


def _centre(img: np.ndarray) -> np.ndarray:
    """The middle of the view, clear of the panel (right) and notices (top left)."""
    h, w = img.shape[:2]
    return img[int(0.3 * h) : int(0.8 * h), int(0.15 * w) : int(0.6 * w)]


def _drawn_fraction(img: np.ndarray) -> float:
    """Share of the view's centre that is not the empty (near-white) background."""
    return float((_centre(img).min(axis=2) < 200).mean())


def _wait_drawn(page, *, timeout_s: float = 30) -> np.ndarray:
    """Wait until the canvas shows more than background (the model arrived)."""

    def drawn():
        settle(page, frames=2)
        img = canvas_shot(page)
        return img if _drawn_fraction(img) > 0.5 else None

    return wait_for(drawn, timeout_s=timeout_s, what="the model to be drawn")


@pytest.fixture(scope="module")
def engineer(viewer_site):
    from viewer.app import start

    # --presenter: the labels and tools the test drives are the shared ones (each
    # browser's own: test_live_viewer_in_the_browser).
    app = start(viewer_site, port=0, mode="engineer", presenter=True, refresh_s=0)
    yield app
    app.stop()


def test_engineer_view_draws_model_labels_and_opens_crack_chart(engineer, chromium, artifacts_dir):
    import viser

    # The empty scene with the same camera: what "nothing drawn" looks like.
    empty = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    empty.gui.main_panel.dock_right()
    empty.gui.add_markdown("empty scene")
    empty.scene.set_up_direction("+z")
    empty.initial_camera.fov = engineer.camera.fov_rad
    empty.initial_camera.position = engineer.camera.position
    empty.initial_camera.look_at = engineer.camera.look_at
    try:
        page0, _ = open_viewer(chromium, f"http://127.0.0.1:{empty.get_port()}/", empty)
        time.sleep(1.0)
        settle(page0)
        empty_img = canvas_shot(page0, artifacts_dir / "viewer-empty.png")
        page0.close()
    finally:
        empty.stop()

    page, client = open_viewer(chromium, engineer.url, engineer.server)
    img = _wait_drawn(page)
    dismiss_notifications(page)
    settle(page)
    img = canvas_shot(page, artifacts_dir / "viewer-engineer.png")
    assert img.std() > 20, "screenshot is blank"
    differs = np.abs(img.astype(int) - empty_img.astype(int)).max(axis=2) > 30
    assert differs.mean() > 0.1, f"only {differs.mean():.1%} of pixels differ from the empty scene"
    # Textured, not flat: the wall area shows the bricks' contrast.
    assert _centre(img).std() > 20

    # Labels: hiding them server-side changes the pixels around where they are drawn.
    box = page.locator("canvas").first.bounding_box()
    with engineer.server.atomic():
        for ov in engineer.cracks.values():
            ov.handles["label"].visible = False
    time.sleep(0.5)
    settle(page)
    no_labels = canvas_shot(page)
    with engineer.server.atomic():
        for ov in engineer.cracks.values():
            ov.handles["label"].visible = True
    time.sleep(0.5)
    settle(page)
    with_labels = canvas_shot(page)
    for cid, ov in engineer.cracks.items():
        x, y = project(client, ov.label_position, box)
        x, y = int(x - box["x"]), int(y - box["y"])
        win = (slice(max(0, y - 40), y + 10), slice(max(0, x - 120), x + 120))
        d = np.abs(with_labels[win].astype(int) - no_labels[win].astype(int)).max(axis=2)
        assert (d > 40).sum() > 50, f"label of crack {cid} not drawn near its projection"
    # The scene tree lists the label nodes by name.
    assert page.get_by_text("Crack C1").count() >= 1

    # Click the crack C1 tube in 3D: its side panel opens with plotly charts.
    ov = engineer.cracks["C1"]
    x, y = project(client, ov.polyline_site_m[1] + ov.tube_radius_m * ov.normal_site, box)
    page.mouse.click(x, y)
    sel = wait_for(
        lambda: engineer.panels.selections.get(client.client_id), what="the crack's panel"
    )
    assert (sel.kind, sel.id) == ("crack", "C1")
    assert sel.n_charts >= 2  # opening of both pairs (the width chart is C2's)
    page.wait_for_selector(".js-plotly-plot", timeout=30_000)
    assert page.locator(".js-plotly-plot").count() == sel.n_charts
    assert page.get_by_text("Main crack").count() >= 1
    page.screenshot(path=str(artifacts_dir / "viewer-crack-panel.png"))

    # Measure: close the panel, then click two points 2 m apart on the wall.
    page.get_by_role("button", name="Close").click()
    wait_for(lambda: client.client_id not in engineer.panels.selections, what="panel closed")
    time.sleep(0.5)
    box = page.locator("canvas").first.bounding_box()
    engineer.measure.enabled = True
    for target in ((-1.0, -0.4, 1.0), (1.0, -0.4, 1.0)):
        px, py = project(client, target, box)
        page.mouse.click(px, py)
        time.sleep(0.3)
    wait_for(lambda: engineer.measure.distance_mm is not None, what="the measure")
    assert abs(engineer.measure.distance_mm - 2000.0) < 15.0  # pixel-picking error
    engineer.measure.enabled = False
    page.close()


def test_pilot_buttons_move_the_camera(viewer_site, chromium, artifacts_dir):
    from viewer.app import start

    app = start(viewer_site, port=0, mode="pilot")
    try:
        page, client = open_viewer(chromium, app.url, app.server)
        _wait_drawn(page)
        dismiss_notifications(page)
        assert app.pilot is not None and len(app.pilot.viewpoints) >= 2
        settle(page)
        before = canvas_shot(page, artifacts_dir / "viewer-pilot.png")
        vp = app.pilot.viewpoints[0]
        page.get_by_role("button", name="V1:").first.click()
        wait_for(
            lambda: np.allclose(client.camera.position, vp.position, atol=0.05),
            what="the camera to move to V1",
        )
        assert np.allclose(client.camera.look_at, vp.look_at, atol=0.05)

        # The server hears the new pose before a loaded software renderer has drawn
        # it (this once read "did not change" after 0.5 s): wait for the new frame.
        def changed() -> bool:
            settle(page)
            after = canvas_shot(page, artifacts_dir / "viewer-pilot-v1.png")
            diff = np.abs(after.astype(int) - before.astype(int)).max(axis=2) > 30
            return diff.mean() > 0.2

        wait_for(changed, timeout_s=30.0, what="the view to change")
        page.close()
    finally:
        app.stop()


def test_public_mode_tour_and_no_paths(viewer_site, chromium, artifacts_dir):
    from viewer.app import start

    app = start(viewer_site, port=0, mode="public")
    try:
        page, client = open_viewer(chromium, app.url, app.server)
        _wait_drawn(page)
        dismiss_notifications(page)
        page.get_by_role("button", name="Next").click()
        stop = app.cfg.tour[0]
        wait_for(
            lambda: np.allclose(client.camera.position, stop.position, atol=0.05),
            what="the tour's first stop",
        )
        page.get_by_text(stop.title).first.wait_for(timeout=10_000)
        html = page.content()
        assert str(viewer_site.root) not in html and "site.toml" not in html
        assert page.get_by_text("Measure").count() == 0  # engineer tools absent
        time.sleep(0.5)
        settle(page)
        page.screenshot(path=str(artifacts_dir / "viewer-public.png"))
        page.close()
    finally:
        app.stop()


@pytest.mark.parametrize(
    "n_browsers", [4, pytest.param(10, marks=pytest.mark.slow, id="ten")], ids=str
)
def test_browsers_at_once(engineer, chromium, n_browsers):
    """N pages on one server: every one connects, replays the scene and reports its
    camera; the server answers HTTP promptly meanwhile; the last one draws the model.
    Four in the default run (software rendering is the cost); ten with `make test-all`
    and in bench/viewer.py, which times all ten to their first frame."""
    before = set(engineer.server.get_clients())
    pages = []
    try:
        for _ in range(n_browsers):
            p = chromium.new_page()
            p.set_viewport_size({"width": 320, "height": 240})  # ten software renderers
            p.goto(engineer.url, wait_until="commit")
            pages.append(p)

        def ready():
            new = [c for cid, c in engineer.server.get_clients().items() if cid not in before]
            ok = 0
            for c in new:
                try:
                    c.camera.position  # noqa: B018 — set once the client renders its camera
                    ok += 1
                except AssertionError:
                    pass
            return ok if ok >= n_browsers else None

        wait_for(ready, timeout_s=120, what=f"{n_browsers} clients with the scene")
        t = time.monotonic()
        with urllib.request.urlopen(engineer.url, timeout=5) as r:
            assert r.status == 200
        assert time.monotonic() - t < 2.0
        for p in pages[:-1]:
            p.close()
        pages = pages[-1:]
        pages[0].set_viewport_size(VIEWPORT)
        _wait_drawn(pages[0], timeout_s=60)
    finally:
        for p in pages:
            p.close()


def test_static_export_loads_from_a_file_server(viewer_site, tmp_path, chromium, artifacts_dir):
    from viewer.export import export_static

    out = tmp_path / "www"
    export_static(viewer_site, out)
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(out))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        page = chromium.new_page()
        page.goto(f"http://127.0.0.1:{httpd.server_address[1]}/index.html")
        page.wait_for_selector(".js-plotly-plot", timeout=30_000)
        assert page.locator(".js-plotly-plot").count() >= 3
        assert page.get_by_text("Test bastion").count() >= 1
        frame = page.frame_locator("iframe#scene")
        frame.locator("canvas").first.wait_for(timeout=30_000)

        def drawn():
            png = frame.locator("canvas").first.screenshot()
            from io import BytesIO

            from PIL import Image

            img = np.asarray(Image.open(BytesIO(png)).convert("RGB"))
            return img if _drawn_fraction(img) > 0.5 else None

        wait_for(drawn, timeout_s=40, what="the exported scene to be drawn")
        page.screenshot(path=str(artifacts_dir / "viewer-static-export.png"), full_page=True)
        page.close()
    finally:
        httpd.shutdown()


def test_processed_sample_site_end_to_end(processed_site, chromium, artifacts_dir):
    """The quick sample site after every step: the viewer opens on its model."""
    from viewer.app import start

    if not (processed_site.model_dir / "mesh.glb").is_file():
        pytest.skip("the processed sample site has no model/mesh.glb (reconstruct not built)")
    app = start(processed_site, port=0, mode="engineer")
    try:
        page, client = open_viewer(chromium, app.url, app.server)
        dismiss_notifications(page)

        def frame():
            settle(page, frames=2)
            img = canvas_shot(page)
            return img if img.std() > 15 else None

        wait_for(frame, timeout_s=60, what="a frame")
        time.sleep(1.0)
        dismiss_notifications(page)  # the software-WebGL notice comes after the first frame
        settle(page)
        shown = canvas_shot(page, artifacts_dir / "viewer-sample-site.png")
        mesh = app.server.scene.get_handle_by_name("/site/mesh")
        mesh.visible = False
        time.sleep(0.5)
        settle(page)
        hidden = canvas_shot(page)
        mesh.visible = True
        differs = np.abs(shown.astype(int) - hidden.astype(int)).max(axis=2) > 30
        assert differs.mean() > 0.05, "the sample site's model is not drawn"
        page.screenshot(path=str(artifacts_dir / "viewer-sample-site-page.png"))
        drawn = [c.id for c in app.cfg.cracks if c.id in app.cracks]
        assert drawn, "no crack of the sample site could be placed on the model"
        for cid in drawn:
            assert app.cracks[cid].handles["label"].text.startswith(cid)
        page.close()
    finally:
        app.stop()


def test_live_viewer_in_the_browser(tmp_path, chromium, artifacts_dir, monkeypatch):
    """Behind its login, a running viewer shows what arrives while a page is open:
    sensor readings ingested into the store change the sensor's label and its chart,
    a new epoch the crack's label and the slider, each with a notification."""
    import base64

    from overlays.monitoring.pipeline import run as monitor
    from tests.viewer import site_builder as sb
    from tests.viewer.test_live import NEW_EPOCH, ingest_crackmeter, write_new_epoch
    from viewer.app import start

    site = sb.build_site(tmp_path / "s", subdivisions=2)
    monitor(site, show_progress=False)
    monkeypatch.setenv("FORTEZZA_VIEW_PASSWORD", "s3cret")
    app = start(site, port=0, mode="engineer", refresh_s=2.0)
    try:
        page = chromium.new_page()
        # No password: the 401's challenge goes unanswered (headless: no login dialog).
        with pytest.raises(Exception, match="ERR_INVALID_AUTH_CREDENTIALS"):
            page.goto(app.url)
        assert not app.server.get_clients()
        page.close()
        token = base64.b64encode(b"engineer:s3cret").decode()
        before = set(app.server.get_clients())
        page = chromium.new_page()
        # The page's own requests carry the password; its websocket, the cookie it got.
        page.set_extra_http_headers({"Authorization": f"Basic {token}"})
        page.goto(app.url)
        page.wait_for_selector("canvas", timeout=30_000)
        view = wait_for(
            lambda: next((v for c, v in app.views.items() if c not in before), None),
            timeout_s=30,
            what="the page's own view",
        )
        dismiss_notifications(page)
        page.get_by_role("button", name="Sensor CM1").click()
        page.wait_for_selector(".js-plotly-plot", timeout=30_000)
        n_points = "() => document.querySelector('.js-plotly-plot').data[0].x.length"
        n0 = page.evaluate(n_points)
        old_label = view.sensors["CM1"].label
        page.get_by_text(old_label).first.wait_for(timeout=10_000)

        t0 = time.monotonic()
        ingest_crackmeter(site, 3, opening_mm=3.5)
        new_label = wait_for(
            lambda: view.sensors["CM1"].label if "3.5 mm" in view.sensors["CM1"].label else None,
            timeout_s=30,
            what="the new label",
        )
        page.get_by_text(new_label).first.wait_for(timeout=30_000)
        t_label = time.monotonic() - t0
        wait_for(
            lambda: page.evaluate(n_points) == n0 + 3, timeout_s=30, what="the chart's new points"
        )
        t_chart = time.monotonic() - t0
        page.get_by_text("Sensor CM1: 3 new readings").first.wait_for(timeout=10_000)
        assert page.get_by_text(old_label).count() == 0
        page.screenshot(path=str(artifacts_dir / "viewer-live-readings.png"))

        t0 = time.monotonic()
        write_new_epoch(site)
        page.get_by_text(f"New epoch {NEW_EPOCH}").first.wait_for(timeout=30_000)
        t_epoch = time.monotonic() - t0
        page.get_by_text("C1 · opening +1.70 mm").first.wait_for(timeout=10_000)
        assert view.slider.max == len(sb.EPOCHS)
        page.screenshot(path=str(artifacts_dir / "viewer-live-epoch.png"))
        print(
            f"with --refresh 2: ingest → label in page {t_label:.1f} s, chart {t_chart:.1f} s;"
            f" new epoch → notification {t_epoch:.1f} s"
        )
        page.close()
    finally:
        app.stop()
