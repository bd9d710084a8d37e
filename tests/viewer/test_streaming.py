"""Streaming the levels of detail: tile selection against the screen-space error and
the byte budget, and a browser that gets the root first and the full-detail leaves
when its camera comes close."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

from publish import lod
from publish.io import load_lod_index
from tests.publish.conftest import add_geo_model
from tests.viewer.conftest import canvas_shot, open_viewer, settle, wait_for
from tests.viewer.site_builder import WALL_Y_M, build_site
from viewer.streaming import StreamingConfig, for_site, select_tiles

FOV = math.radians(50)


@pytest.fixture(scope="module")
def lod_site(tmp_path_factory):
    site = add_geo_model(build_site(tmp_path_factory.mktemp("stream") / "site"))
    lod.run(site, config=lod.LodConfig(max_tile_faces=600), show_progress=False)
    return site


def test_selection_refines_near_and_keeps_the_budget(lod_site):
    index = load_lod_index(lod_site.root / "lod" / "lod.json")
    tiles = index.by_id()
    cfg = StreamingConfig()
    far = select_tiles(index, np.array([0.0, -500.0, 2.0]), FOV, cfg)
    assert far == {index.root.id}
    near_pt = np.array([-2.0, WALL_Y_M[0] - 0.5, 1.0])  # 0.5 m from the wall's face
    near = select_tiles(index, near_pt, FOV, cfg)
    leaves_near = [t for t in near if not tiles[t].children]
    assert any(
        all(np.asarray(tiles[t].box_site_m[0])[[0, 2]] - 1e-6 <= near_pt[[0, 2]])
        and all(near_pt[[0, 2]] <= np.asarray(tiles[t].box_site_m[1])[[0, 2]] + 1e-6)
        for t in leaves_near
    ), "the tile in front of the camera is not at full detail"
    # the chosen tiles cover the surface exactly once: every leaf has one chosen ancestor-or-self
    for leaf in index.leaves():
        path = [leaf.id[:k] for k in range(1, len(leaf.id) + 1)]
        assert sum(p in near for p in path) == 1
    tight = StreamingConfig(max_bytes=index.root.content_bytes)
    assert select_tiles(index, near_pt, FOV, tight) == {index.root.id}
    mid = StreamingConfig(max_bytes=sum(tiles[c].content_bytes for c in index.root.children) + 1)
    assert (
        sum(tiles[t].content_bytes for t in select_tiles(index, near_pt, FOV, mid)) <= mid.max_bytes
    )


def test_a_moved_model_is_not_streamed(lod_site, tmp_path):
    dst = tmp_path / "s"
    shutil.copytree(lod_site.root, dst)
    site = type(lod_site)(dst)
    assert for_site(site) is not None  # copied with its times: still the same model
    (site.model_dir / "texture.png").write_bytes(
        (site.model_dir / "texture.png").read_bytes() + b"\0"
    )
    assert for_site(site) is None


@pytest.mark.browser
def test_browser_gets_root_first_then_leaves_up_close(lod_site, chromium, artifacts_dir):
    from viewer.app import start

    app = start(lod_site, port=0, mode="public")
    try:
        assert app.streamer is not None
        page, client = open_viewer(chromium, app.url, app.server)
        index = app.streamer.index
        wait_for(lambda: app.streamer.sent(client.client_id), what="the first tile")
        assert app.streamer.sent(client.client_id)[0] == index.root.id
        settle(page)
        canvas_shot(page, artifacts_dir / "viewer-streaming-far.png")
        client.camera.position = (-2.0, WALL_Y_M[0] - 0.5, 1.0)
        client.camera.look_at = (-2.0, WALL_Y_M[0], 1.0)
        leaf_ids = {t.id for t in index.leaves()}
        wait_for(lambda: leaf_ids & app.streamer.shown(client.client_id), what="a leaf tile")
        assert app.streamer.held_bytes(client.client_id) <= app.streamer.cfg.max_bytes
        settle(page)
        img = canvas_shot(page, artifacts_dir / "viewer-streaming-near.png")
        assert (img.min(axis=2) < 200).mean() > 0.5, "the close view is empty"
        page.close()
    finally:
        app.stop()


class _FakeClient:
    """What the streamer uses of a viser client: its id, scene.add_glb, atomic()."""

    def __init__(self) -> None:
        import contextlib

        self.client_id = 1
        self.batches: list[list[str]] = []
        self.removed: list[str] = []
        self.scene = self
        self._ctx = contextlib.nullcontext

    def atomic(self):
        self.batches.append([])
        return self._ctx()

    def add_glb(self, name: str, data: bytes, wxyz=None):
        tid = name.rsplit("/", 1)[-1]
        self.batches[-1].append(tid)
        client = self

        class _Handle:
            def remove(self) -> None:
                client.removed.append(tid)

        return _Handle()


def test_tiles_are_paced_coarse_first_and_nothing_is_dropped_before_its_replacement(lod_site):
    import time

    from viewer.streaming import TileStreamer, _ClientState

    index = load_lod_index(lod_site.root / "lod" / "lod.json")
    tiles = index.by_id()
    cfg = StreamingConfig(
        batch_bytes=3 * index.root.content_bytes, batch_interval_s=0.05, batch_growth=1.0
    )
    s = TileStreamer(lod_site.root / "lod", index, config=cfg)
    client, st = _FakeClient(), _ClientState()
    st.want = {index.root.id}
    s._step(client, st)  # type: ignore[arg-type]
    near = select_tiles(index, np.array([-2.0, WALL_Y_M[0] - 0.5, 1.0]), FOV, cfg)
    assert len(near) > 4
    st.want = near
    held, t0 = [], time.monotonic()
    while (set(st.shown) != near) and time.monotonic() - t0 < 20:
        s._step(client, st)  # type: ignore[arg-type]
        held.append(sum(tiles[t].content_bytes for t in st.shown))
        # the surface has no hole: every wanted tile's area is covered by something shown
        for w in near:
            assert any(w.startswith(t) or t.startswith(w) for t in st.shown), w
        time.sleep(0.01)
    assert set(st.shown) == near and index.root.id in client.removed
    sent = [t for b in client.batches for t in b]
    assert sent[0] == index.root.id and sorted(sent[1:]) == sorted(near)
    for b in client.batches[1:]:  # each batch within its bytes (or a single tile)
        assert len(b) <= 1 or sum(tiles[t].content_bytes for t in b) <= cfg.batch_bytes
    levels = [tiles[t].level for t in sent[1:]]
    assert levels == sorted(levels)  # coarse first
    assert max(held) <= cfg.max_bytes


def test_batches_grow_after_the_first_frame_up_to_their_cap(lod_site):
    from viewer.streaming import TileStreamer, _ClientState

    index = load_lod_index(lod_site.root / "lod" / "lod.json")
    tiles = index.by_id()
    root = index.root.content_bytes
    cfg = StreamingConfig(batch_bytes=root, batch_interval_s=0.0, max_batch_bytes=4 * root)
    s = TileStreamer(lod_site.root / "lod", index, config=cfg)
    client, st = _FakeClient(), _ClientState()
    st.want = {index.root.id}
    s._step(client, st)  # type: ignore[arg-type]
    st.want = select_tiles(index, np.array([-2.0, WALL_Y_M[0] - 0.5, 1.0]), FOV, cfg)
    while set(st.shown) != st.want:
        s._step(client, st)  # type: ignore[arg-type]
    batches = [b for b in client.batches[1:] if b]  # the refinement batches
    sizes = [sum(tiles[t].content_bytes for t in b) for b in batches]
    limits = [min(root * 2**k, 4 * root) for k in range(len(sizes))]
    assert len(sizes) >= 3
    assert all(n <= lim or len(b) == 1 for n, lim, b in zip(sizes, limits, batches, strict=True))
    assert max(sizes) > root  # they did grow


def test_refinement_waits_for_a_render_showing_the_root(lod_site):
    from viewer.streaming import TileStreamer

    index = load_lod_index(lod_site.root / "lod" / "lod.json")
    s = TileStreamer(lod_site.root / "lod", index, config=StreamingConfig(ack_timeout_s=5.0))
    renders = [np.full((16, 16, 3), 255, np.uint8)] * 2 + [np.zeros((16, 16, 3), np.uint8)]
    client = _FakeClient()
    client.get_render = lambda h, w, timeout=None: renders.pop(0)  # type: ignore[attr-defined]
    s._ack(client, drawn=True)  # type: ignore[arg-type]
    assert renders == []  # two blank answers, then the model: refinement may start
    renders[:] = [np.full((16, 16, 3), 255, np.uint8)]
    s._ack(client, drawn=False)  # type: ignore[arg-type]
    assert renders == []  # after a batch, any answer will do
