"""Streaming the levels of detail (`lod/`, `fortezza build-lod`): each browser gets the
tiles its own camera needs, coarse first, finer as it comes closer, within a budget.

Selection is the one 3D Tiles viewers make (REPLACE refinement): starting from the
root, a tile whose geometric error would cover more than `max_error_px` pixels on
the screen is replaced by its children, the largest on-screen error first, while the
tiles chosen stay under `max_bytes` (what one browser holds). A client starts with
the root alone (its first frame); each camera update sets the tiles it now needs,
which a thread per client sends in batches of at most `batch_bytes`, coarse levels
first, `batch_interval_s` apart (the browser decodes and draws one batch before the
next arrives: viser gives no decode feedback), under `/site/lod/<tile id>` in that
client's own scene. A tile no longer needed is removed only once the tiles replacing
it (its needed descendants, or its needed ancestor) have been sent one interval
before, so that the surface never has a hole while they decode.
"""

from __future__ import annotations

import heapq
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import viser

from fortezza.site import SiteFolder
from publish.io import LodIndex, LodTile, load_lod_index

logger = logging.getLogger(__name__)

GLTF_Y_UP_WXYZ = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)
"""Rotation (+90° about x) taking a tile's glTF Y-up coordinates to the site frame."""


@dataclass(frozen=True, kw_only=True)
class StreamingConfig:
    max_error_px: float = 1.5
    """A tile is refined while its geometric error covers more than this on screen."""
    max_bytes: int = 96_000_000
    """Most tile bytes one browser is sent to hold at once."""
    canvas_px: int = 800
    """Canvas height assumed for the screen-space error (browsers do not report it)."""
    batch_bytes: int = 2_000_000
    """Most tile bytes sent in one batch (at least one tile); the rest of a selection
    follows in later batches, coarse levels first. The browser decodes a batch on its
    main thread and draws nothing meanwhile: a 6 MB batch right after the first frame
    froze the page for seconds on a software renderer (docs/bench/viewer_streaming.md)."""
    batch_interval_s: float = 0.25
    """Least time between two batches (the browser's render answer paces them too)."""
    ack_renders: bool = True
    """Pace the batches by the browser itself: after the root, refine only once a tiny
    render the client returns (`get_render`, 16×16 px) shows the model; after each
    batch, wait for such a render before the next (viser has no "decoded" callback, and
    a render request is answered only when the browser's main thread is free again).
    Sending the whole selection at once kept the first frame waiting for all of it
    (docs/bench/viewer_streaming.md)."""
    ack_timeout_s: float = 60.0
    """Longest wait for one such render (then streaming goes on regardless)."""


def box_distance_m(t: LodTile, p: np.ndarray) -> float:
    lo, hi = np.asarray(t.box_site_m[0]), np.asarray(t.box_site_m[1])
    return float(np.linalg.norm(np.maximum(0, np.maximum(lo - p, p - hi))))


def screen_error_px(
    t: LodTile, camera_m: np.ndarray, fov_rad: float, cfg: StreamingConfig
) -> float:
    d = max(box_distance_m(t, camera_m), 1e-3)
    return t.geometric_error_m * cfg.canvas_px / (2 * d * math.tan(fov_rad / 2))


def select_tiles(
    index: LodIndex, camera_m: np.ndarray, fov_rad: float, cfg: StreamingConfig
) -> set[str]:
    """The ids of the tiles to draw for a camera at `camera_m` (site frame)."""
    tiles = index.by_id()
    chosen = {index.root.id}
    used = index.root.content_bytes
    heap = [(-screen_error_px(index.root, camera_m, fov_rad, cfg), index.root.id)]
    while heap:
        neg, tid = heapq.heappop(heap)
        t = tiles[tid]
        if -neg <= cfg.max_error_px or not t.children:
            continue
        kids = [tiles[c] for c in t.children]
        extra = sum(k.content_bytes for k in kids) - t.content_bytes
        if used + extra > cfg.max_bytes:
            continue  # this branch stays coarser: the budget is spent
        chosen.discard(tid)
        used += extra
        for k in kids:
            chosen.add(k.id)
            heapq.heappush(heap, (-screen_error_px(k, camera_m, fov_rad, cfg), k.id))
    return chosen


@dataclass
class _ClientState:
    shown: dict[str, object] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    bytes_sent: int = 0
    sent: list[str] = field(default_factory=list)
    """Tile ids in the order they were sent."""
    sent_at: dict[str, float] = field(default_factory=dict)
    """Tile id → when it was last sent (monotonic seconds)."""
    want: set[str] = field(default_factory=set)
    """The tiles the client's camera needs (the latest selection)."""
    wake: threading.Event = field(default_factory=threading.Event)
    closed: bool = False
    last_batch: float = -math.inf
    """When the last tiles were sent (monotonic seconds)."""


def _covers(a: str, b: str) -> bool:
    """Whether tiles `a` and `b` overlap: one is the other's ancestor (ids are paths)."""
    return a.startswith(b) or b.startswith(a)


class TileStreamer:
    """Per-client streaming of `lod/` (an overlay-like object: `install(server)`)."""

    def __init__(
        self, lod_dir: Path, index: LodIndex, *, config: StreamingConfig | None = None
    ) -> None:
        self.lod_dir = Path(lod_dir)
        self.index = index
        self.cfg = config or StreamingConfig()
        self._tiles = index.by_id()
        self._glb: dict[str, bytes] = {}
        self._glb_lock = threading.Lock()
        self._clients: dict[int, _ClientState] = {}
        self.peak_bytes: dict[int, int] = {}
        """Most tile bytes each client has held at once (after each batch)."""

    def _bytes(self, tid: str) -> bytes:
        with self._glb_lock:
            if tid not in self._glb:
                self._glb[tid] = (self.lod_dir / self._tiles[tid].content).read_bytes()
            return self._glb[tid]

    def install(self, server: viser.ViserServer) -> None:
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        st = self._clients.pop(client.client_id, None)
        if st is not None:
            st.closed = True
            st.wake.set()

    def held_bytes(self, client_id: int) -> int:
        """Tile bytes the client holds now."""
        st = self._clients.get(client_id)
        return 0 if st is None else sum(self._tiles[t].content_bytes for t in list(st.shown))

    def shown(self, client_id: int) -> set[str]:
        st = self._clients.get(client_id)
        return set() if st is None else set(st.shown)

    def sent(self, client_id: int) -> list[str]:
        """Tile ids sent to the client, in order (the root first)."""
        st = self._clients.get(client_id)
        return [] if st is None else list(st.sent)

    def _connect(self, client: viser.ClientHandle) -> None:
        st = self._clients.setdefault(client.client_id, _ClientState())
        st.want = {self.index.root.id}
        self._step(client, st)  # the first frame: the root alone, now

        @client.camera.on_update
        def _(cam: viser.CameraHandle) -> None:
            st.want = select_tiles(
                self.index, np.asarray(cam.position, float), float(cam.fov), self.cfg
            )
            st.wake.set()

        threading.Thread(
            target=self._run, args=(client, st), name=f"lod-client-{client.client_id}", daemon=True
        ).start()

    def _ack(self, client: viser.ClientHandle, *, drawn: bool) -> None:
        """Wait until `client` answers a tiny render (`drawn`: one showing the model)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.cfg.ack_timeout_s:
            img = client.get_render(16, 16, timeout=self.cfg.ack_timeout_s)
            if not drawn or (np.asarray(img)[..., :3].min(axis=2) < 245).mean() > 0.02:
                return
            time.sleep(0.2)
        logger.info("client %d: no render within %.0f s; streaming on", client.client_id,
                    self.cfg.ack_timeout_s)  # fmt: skip

    def _run(self, client: viser.ClientHandle, st: _ClientState) -> None:
        """Send `client` its tiles, batch by batch, until it disconnects."""
        try:
            if self.cfg.ack_renders:
                self._ack(client, drawn=True)  # the root drawn: the first frame is there
        except Exception:  # a client gone meanwhile
            logger.debug("client %d: gone before its first frame", client.client_id)
            return
        while not st.closed:
            st.wake.wait(timeout=self.cfg.batch_interval_s)
            st.wake.clear()
            if st.closed:
                return
            try:
                n_sent = len(st.sent)
                busy = self._step(client, st)
                if self.cfg.ack_renders and len(st.sent) > n_sent:
                    self._ack(client, drawn=False)  # decoded: the browser answers again
            except Exception:  # a client gone mid-batch: its sends fail
                logger.debug("client %d: streaming stopped", client.client_id, exc_info=True)
                return
            if busy:  # more to send, or tiles waiting to be dropped: look again shortly
                time.sleep(min(0.2, self.cfg.batch_interval_s))
                st.wake.set()

    def _step(self, client: viser.ClientHandle, st: _ClientState) -> bool:
        """Send one batch towards `st.want` and drop what it has replaced; True while
        there is more to do."""
        with st.lock:
            want = set(st.want)
            now = time.monotonic()
            pending = sorted(want - st.shown.keys(), key=lambda t: (self._tiles[t].level, t))
            add: list[str] = []
            size = 0
            if now - st.last_batch < self.cfg.batch_interval_s:
                pending = []  # the last batch is still being decoded
            for tid in pending:  # coarse first, within the batch's bytes
                nbytes = self._tiles[tid].content_bytes
                if add and size + nbytes > self.cfg.batch_bytes:
                    break
                add.append(tid)
                size += nbytes
            settled = {
                t
                for t in want
                if t in st.shown and now - st.sent_at.get(t, now) >= self.cfg.batch_interval_s
            }
            held = sum(self._tiles[t].content_bytes for t in st.shown)
            drop = [
                t
                for t in st.shown
                if t not in want
                and (
                    held + size > self.cfg.max_bytes  # the budget first: drop them now
                    or all(w in settled for w in want if _covers(w, t))
                )
            ]
            if add or drop:
                with client.atomic():
                    for tid in add:
                        data = self._bytes(tid)
                        st.shown[tid] = client.scene.add_glb(
                            f"/site/lod/{tid}", data, wxyz=GLTF_Y_UP_WXYZ
                        )
                        st.bytes_sent += len(data)
                        st.sent.append(tid)
                        st.sent_at[tid] = now
                        st.last_batch = now
                    for tid in drop:
                        handle = st.shown.pop(tid)
                        handle.remove()  # type: ignore[attr-defined]
                held = sum(self._tiles[t].content_bytes for t in st.shown)
                self.peak_bytes[client.client_id] = max(
                    self.peak_bytes.get(client.client_id, 0), held
                )
                logger.debug("client %d: +%d −%d tiles", client.client_id, len(add), len(drop))
            return bool(want - st.shown.keys()) or any(t not in want for t in st.shown)


def for_site(site: SiteFolder, *, config: StreamingConfig | None = None) -> TileStreamer | None:
    """A streamer over the site's `lod/` when it exists and is the current model's
    (else None: the viewer shows `model/mesh.glb`, as before)."""
    from fortezza.errors import UserError
    from publish.lod import MODEL_FILES, model_fingerprint

    path = site.root / "lod" / "lod.json"
    if not path.is_file():
        return None
    try:
        index = load_lod_index(path)
    except UserError as e:
        logger.warning("%s; showing model/mesh.glb", e)
        return None
    present = all((site.model_dir / n).is_file() for n in MODEL_FILES)
    if not present or model_fingerprint(site) != index.inputs_fingerprint:
        logger.warning(
            "%s: built from another model; showing model/mesh.glb (run `fortezza build-lod %s`)",
            path,
            site.root,
        )
        return None
    return TileStreamer(site.root / "lod", index, config=config)
