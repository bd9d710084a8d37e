"""Fixtures for the viewer tests: a small known site, a headless Chromium (Debian's
package, never downloaded), helpers to wait for the scene and project points."""

from __future__ import annotations

import contextlib
import math
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.viewer.site_builder import build_site

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-gl=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
VIEWPORT = {"width": 1000, "height": 700}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond: Callable[[], object], *, timeout_s: float = 20.0, what: str = "condition"):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        v = cond()
        if v is not None and v is not False:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


@pytest.fixture(scope="session")
def viewer_site(tmp_path_factory: pytest.TempPathFactory):
    """The viewer's own small site (textured wall, two cracks, pairs, sensors, tour)."""
    return build_site(tmp_path_factory.mktemp("viewer") / "site")


@pytest.fixture(scope="session")
def chromium() -> Iterator[object]:
    """A headless Chromium context (fresh profile); skips when Chromium is absent."""
    if not CHROMIUM.exists():
        pytest.skip(
            "browser tests need Debian's chromium at /usr/bin/chromium "
            "(`apt-get install chromium`, or `scripts/setup.sh --test` as root)"
        )
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    profile = Path(tempfile.mkdtemp(prefix="fortezza-chromium-"))
    with sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile),
            executable_path=str(CHROMIUM),
            headless=True,
            args=CHROMIUM_ARGS,
            viewport=VIEWPORT,
        )
        try:
            yield ctx
        finally:
            ctx.close()
    shutil.rmtree(profile, ignore_errors=True)


def open_viewer(ctx, url: str, server) -> tuple[object, object]:
    """Open `url` in a new page; wait until its client is connected with a camera.
    Returns (page, viser ClientHandle)."""
    before = set(server.get_clients())
    page = ctx.new_page()
    page.goto(url)
    page.wait_for_selector("canvas", timeout=30_000)

    def new_client():
        for cid, c in server.get_clients().items():
            if cid not in before:
                try:
                    c.camera.position  # noqa: B018 — raises until the first camera message
                except AssertionError:
                    return None
                return c
        return None

    client = wait_for(new_client, timeout_s=30, what="the browser's camera state")
    return page, client


def canvas_shot(page, path: Path | None = None) -> np.ndarray:
    """Screenshot of the 3D canvas as an (H, W, 3) uint8 array."""
    from io import BytesIO

    from PIL import Image

    # page.screenshot with a clip does not wait for the canvas to be "stable"
    # (it never is: it redraws every frame).
    box = page.locator("canvas").first.bounding_box()
    png = page.screenshot(path=str(path) if path else None, clip=box)
    return np.asarray(Image.open(BytesIO(png)).convert("RGB"))


def settle(page, *, frames: int = 6) -> None:
    """Let the client render a few frames."""
    page.evaluate(
        "n => new Promise(r => { let k = 0; const f = () => (++k >= n ? r() : "
        "requestAnimationFrame(f)); requestAnimationFrame(f); })",
        frames,
    )


def project(client, point_site_m, canvas_box: dict) -> tuple[float, float]:
    """Page pixel coordinates of a site point seen by the client's camera (OpenCV
    camera: +z forward, +y down; viser's wxyz/position give T_world_camera)."""
    import viser.transforms as vtf

    cam = client.camera
    R = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
    p = R.T @ (np.asarray(point_site_m, dtype=float) - np.asarray(cam.position))
    assert p[2] > 0, "point behind the camera"
    w, h = canvas_box["width"], canvas_box["height"]
    f = (h / 2) / math.tan(cam.fov / 2)
    return canvas_box["x"] + w / 2 + f * p[0] / p[2], canvas_box["y"] + h / 2 + f * p[1] / p[2]


def dismiss_notifications(page) -> None:
    """Close the "software WebGL" notice so screenshots show the scene."""
    for btn in page.locator(".mantine-Notification-root button").all():
        with contextlib.suppress(Exception):
            btn.click(timeout=1000)


class FakeBrowser:
    """A viser client without a browser: a real websocket to the server that reports
    a camera (viser counts a client as connected from its first camera message),
    moves GUI inputs as the web client does, and keeps what the server sends."""

    def __init__(self, url: str, *, headers: dict[str, str] | None = None) -> None:
        import threading

        import viser
        from websockets.sync.client import connect

        self.ws = connect(
            url.replace("http://", "ws://"),
            subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
            additional_headers=headers,
            max_size=None,
        )
        self.received: list[dict] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        from viser import _messages as m

        self.send(
            m.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0),
                position=(0.0, -6.0, 2.0),
                fov=1.0,
                near=0.01,
                far=100.0,
                image_height=700,
                image_width=1000,
                look_at=(0.0, 0.0, 2.0),
                up_direction=(0.0, 0.0, 1.0),
            )
        )

    def _read(self) -> None:
        """Decode viser's frames: two little-endian uint64 sizes, zstd-compressed
        msgpack {"messages": [...]}, then raw binary buffers (ignored here)."""
        import msgspec
        import zstandard

        unzstd = zstandard.ZstdDecompressor()
        with contextlib.suppress(Exception):
            for raw in self.ws:
                if not isinstance(raw, bytes):
                    continue
                size = int.from_bytes(raw[0:8], "little")
                n = int.from_bytes(raw[8:16], "little")
                inner = unzstd.decompress(raw[16 : 16 + n], max_output_size=size)
                batch = msgspec.msgpack.decode(inner).get("messages", [])
                self.received.extend(x for x in batch if isinstance(x, dict))

    def send(self, message) -> None:
        import msgspec

        self.ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def set_gui(self, handle, value) -> None:
        """Move a GUI input as the user would in the page."""
        from viser import _messages as m

        self.send(m.GuiUpdateMessage(uuid=handle._impl.uuid, updates={"value": value}))

    def notifications(self) -> list[dict]:
        return [m["props"] for m in self.received if m.get("type") == "NotificationShowMessage"]

    def close(self) -> None:
        self.ws.close()
