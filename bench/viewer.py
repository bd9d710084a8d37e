"""Viewer benchmark: URL opened → first textured frame in headless Chromium, and the
GLB size, for the web-budget mesh against the full-resolution mesh; with `lod/` (fortezza
build-lod), the streamed levels of detail side by side (first frame, then the camera
0.5 m from the wall: seconds until the full-detail leaf is drawn, bytes held, Chromium's
memory); ten browsers on one server.

    python -m bench.viewer [--site SITE]
    python -m bench.viewer --site SITE --first-frame [--runs N]
    python -m bench.viewer --site SITE --pacing [--runs N]

`--first-frame` times only the first frame, the web mesh against the streamed `lod/`
as it was sent before (the whole selection at once) and as it is sent now (paced
batches), N runs each (default 5) in rotating order, with what the streamer had sent
when the frame appeared (docs/bench/viewer_streaming.md). `--pacing` times the
batch pacing variants to the first frame and then to the full-detail leaves up close
(docs/bench/viewer_pacing.md).

SITE defaults to the processed sample site in demo-site/ (`make demo`); without one,
the viewer tests' wall (tests/viewer/site_builder.py) is used, its "full-resolution"
baseline being the same wall subdivided 64 times finer. A frame counts as drawn
when the middle of the view is covered by the model (screenshots polled, so times
carry ~0.1 s of polling granularity).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from PIL import Image

from bench.harness import Table, main_guard, write_tables
from fortezza.site import SiteFolder

REPO = Path(__file__).resolve().parents[1]


def _site() -> tuple[SiteFolder, bytes, str]:
    """(site, full-resolution GLB, what the baseline is)."""
    args = sys.argv[1:]
    root = Path(args[args.index("--site") + 1]) if "--site" in args else REPO / "demo-site"
    if (root / "model" / "mesh.glb").is_file():
        full = root / "model" / "mesh_full.ply"
        if full.is_file():
            glb = trimesh.load(full, force="mesh").export(file_type="glb")
            return SiteFolder(root), glb, f"{full.relative_to(root)} (vertex colours) as GLB"
        return SiteFolder(root), (root / "model" / "mesh.glb").read_bytes(), "mesh.glb itself"
    from tests.viewer import site_builder

    tmp = Path(tempfile.mkdtemp(prefix="bench-viewer-"))
    site = site_builder.build_site(tmp / "site", subdivisions=3)
    glb = site_builder.wall_mesh(subdivisions=6).export(file_type="glb")
    return site, glb, "test wall subdivided 64x finer (textured)"


def _drawn(img: np.ndarray) -> bool:
    h, w = img.shape[:2]
    centre = img[int(0.3 * h) : int(0.8 * h), int(0.15 * w) : int(0.6 * w)]
    return float((centre.min(axis=2) < 200).mean()) > 0.5


def _shot(page) -> np.ndarray:
    box = page.locator("canvas").first.bounding_box()
    return np.asarray(Image.open(io.BytesIO(page.screenshot(clip=box))).convert("RGB"))


def _chromium_procs() -> dict[int, tuple[int, int, bytes]]:
    """pid → (parent pid, CPU ticks, command line) of every process (from /proc)."""
    procs = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        procs[int(d.name)] = (int(stat[1]), int(stat[11]) + int(stat[12]), cmd)
    return procs


def _chromium_family(
    profile: str, procs: dict[int, tuple[int, int, bytes]] | None = None
) -> set[int]:
    """The Chromium started with `profile` and all its child processes."""
    procs = procs if procs is not None else _chromium_procs()
    family = {pid for pid, (_, _, cmd) in procs.items() if profile.encode() in cmd}
    grew = True
    while grew:
        kids = {pid for pid, (ppid, _, _) in procs.items() if ppid in family} - family
        family |= kids
        grew = bool(kids)
    return family


def _chromium_cpu_s(profile: str) -> float:
    """CPU seconds used so far by the Chromium started with `profile` and all its
    child processes (from /proc): unlike wall time, barely changed by other users'
    load on a shared machine."""
    procs = _chromium_procs()
    return sum(procs[p][1] for p in _chromium_family(profile, procs)) / os.sysconf("SC_CLK_TCK")


PROFILE = tempfile.mkdtemp(prefix="bench-chromium-")


def _chromium_rss_mb(profile: str) -> float:
    """Resident memory of that Chromium and its children, MB (shared pages counted in
    each process: an upper bound)."""
    pages = 0
    for pid in _chromium_family(profile):
        with contextlib.suppress(OSError):
            pages += int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


FIRST_DRAW_JS = """
(() => {
  window.__fortezzaFirstDraw = null;
  const mark = (count) => {
    if (window.__fortezzaFirstDraw === null && count >= 30000) {
      window.__fortezzaFirstDraw = performance.now();
    }
  };
  for (const C of [window.WebGLRenderingContext, window.WebGL2RenderingContext]) {
    if (!C) continue;
    for (const name of ["drawElements", "drawArrays"]) {
      const orig = C.prototype[name];
      C.prototype[name] = function (...a) { mark(a[name === "drawElements" ? 1 : 2]);
        return orig.apply(this, a);
      };
    }
  }
})();
"""
"""Put in every page (`add_init_script`): the time (ms since navigation) of the first
WebGL draw call of 10,000 triangles or more, i.e. the model (overlays, labels and
helpers draw far fewer). The screenshot-based time can be later than this: a
screenshot needs the page's next frame, which waits while the page decodes what
arrived after the first one (the next tiles)."""


def _chromium(p: Any) -> Any:
    """Headless Chromium (a playwright `BrowserContext` of `p`, `sync_playwright()`'s)
    as the viewer tests run it, every page timing its first draw (`FIRST_DRAW_JS`)."""
    from tests.viewer.conftest import CHROMIUM_ARGS, VIEWPORT

    ctx = p.chromium.launch_persistent_context(
        PROFILE, executable_path="/usr/bin/chromium", headless=True,
        args=CHROMIUM_ARGS, viewport=VIEWPORT,
    )  # fmt: skip
    ctx.add_init_script(FIRST_DRAW_JS)
    return ctx


def _first_draw_s(page) -> float:
    v = page.evaluate("window.__fortezzaFirstDraw")
    return float("nan") if v is None else float(v) / 1000


def time_to_first_frame(
    ctx, url: str, *, timeout_s: float = 90, empty: bool = False
) -> tuple[float, float, float]:
    """(wall seconds, Chromium CPU seconds, in-page seconds) from page.goto to the
    first screenshot showing the model (for the empty scene: to the first frame at
    all), and to the page's first draw call of the model (`FIRST_DRAW_JS`)."""
    page = ctx.new_page()
    cpu0 = _chromium_cpu_s(PROFILE)
    t0 = time.perf_counter()
    page.goto(url)
    page.wait_for_selector("canvas", timeout=timeout_s * 1000)
    from playwright.sync_api import Error as PlaywrightError

    while time.perf_counter() - t0 < timeout_s:
        try:
            drawn = empty or _drawn(_shot(page))
        except PlaywrightError:  # a renderer busy for 30 s with a huge mesh: try again
            continue
        if drawn:
            dt = time.perf_counter() - t0
            cpu = _chromium_cpu_s(PROFILE) - cpu0
            first = _first_draw_s(page)
            page.close()
            return dt, cpu, first
    page.close()
    return float("nan"), float("nan"), float("nan")


def _empty_server():
    import viser

    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    server.gui.main_panel.dock_right()
    server.gui.add_markdown("empty scene")
    return server


def _close_up(page, a, pos: np.ndarray | None = None, target: np.ndarray | None = None) -> float:
    """Put the page's camera 0.5 m from the framed point of the wall (or at `pos`
    looking at `target`); seconds until the streamed leaves arrive there (0 for a
    non-streamed scene)."""
    cam = a.camera
    if pos is None or target is None:
        look = np.asarray(cam.look_at, float)
        d = np.asarray(cam.position, float) - look
        hit = a.surface.cast(np.asarray(cam.position, float), -d)
        target = np.asarray(hit if hit is not None else look)
        pos = target + 0.5 * d / np.linalg.norm(d)
    (client,) = [c for c in a.server.get_clients().values()][-1:]
    t0 = time.perf_counter()
    client.camera.position, client.camera.look_at = tuple(pos), tuple(target)
    if a.streamer is None:
        return 0.0
    leaves = {t.id for t in a.streamer.index.leaves()}
    from viewer.streaming import select_tiles

    want = {
        t for t in select_tiles(a.streamer.index, pos, cam.fov_rad, a.streamer.cfg) if t in leaves
    }
    while time.perf_counter() - t0 < 120:
        if want and want <= a.streamer.shown(client.client_id):
            return time.perf_counter() - t0
        time.sleep(0.05)
    return float("nan")


N_MARKERS = 4
"""Markers the close-up walk visits (the reference marker of the first pairs)."""


def _marker_walk(
    page, a, out_dir: Path | None = None
) -> list[tuple[int, float, bool, float, float]]:
    """The camera 0.5 m in front of each of the first `N_MARKERS` pairs' reference
    markers in turn, overlays hidden: per marker (id, s until the leaves there arrived,
    whether OpenCV decodes that id in the screenshot, tile MB held, Chromium RSS MB).
    Decoding the id needs each of its cells resolved: the legibility test."""
    import cv2

    from reconstruct.detect import detect_markers

    (client,) = [c for c in a.server.get_clients().values()][-1:]
    view = a.views.get(client.client_id, a.shared)
    for ov in [*view.labelled_overlays, *a.shared.labelled_overlays]:
        ov.set_visible(False)
    dictionary = a.cfg.markers.dictionary
    out = []
    for pair in a.cfg.pairs[:N_MARKERS]:
        pov = a.pairs.get(pair.id)
        if pov is None:
            continue
        T = np.asarray(pov.T_site_ref, float)
        centre, normal = T[:3, 3], T[:3, 2]
        secs = _close_up(page, a, centre + 0.5 * normal, centre)
        time.sleep(2.0)  # the last tiles decoded and drawn
        img = None
        from playwright.sync_api import Error as PlaywrightError

        t0 = time.perf_counter()
        while img is None and time.perf_counter() - t0 < 60:
            with contextlib.suppress(PlaywrightError):
                img = _shot(page)
        ok = False
        if img is not None:
            found = detect_markers(cv2.cvtColor(img, cv2.COLOR_RGB2BGR), dictionary)
            ok = pair.markers[0] in {m.id for m in found}
            if out_dir is not None:
                Image.fromarray(img).save(out_dir / f"closeup-{pair.markers[0]}.png")
        held = (
            a.streamer.held_bytes(client.client_id) / 1e6 if a.streamer else len(a.model.glb) / 1e6
        )
        out.append((pair.markers[0], secs, ok, held, _chromium_rss_mb(PROFILE)))
        print("marker", pair.markers[0], out[-1], flush=True)
    return out


def _web_texel_mm(site: SiteFolder) -> float:
    """Texel of mesh.glb's atlas on the surface: the full atlas's, times its downscale."""
    from reconstruct.export import WEB_TEXTURE_PX
    from reconstruct.resample import SourceTexture

    src = SourceTexture.from_obj(
        site.model_dir / "mesh.obj", needed_by="the bench measures its texel"
    )
    return src.texel_m * 1000 * max(1.0, max(src.atlas.shape[:2]) / WEB_TEXTURE_PX)


def _streamed_first_frame(ctx, a) -> tuple[float, float, int, float, float]:
    """(wall s, Chromium CPU s, tiles sent, MB sent, in-page s of the first draw) when
    the first frame appears, for a streaming app `a` (its newest client)."""
    before = set(a.server.get_clients())
    page = ctx.new_page()
    cpu0 = _chromium_cpu_s(PROFILE)
    t0 = time.perf_counter()
    page.goto(a.url)
    page.wait_for_selector("canvas", timeout=90_000)
    from playwright.sync_api import Error as PlaywrightError

    out = (float("nan"), float("nan"), 0, float("nan"), float("nan"))
    while time.perf_counter() - t0 < 120:
        try:
            drawn = _drawn(_shot(page))
        except PlaywrightError:
            continue
        if drawn:
            dt, cpu = time.perf_counter() - t0, _chromium_cpu_s(PROFILE) - cpu0
            new = [c for c in a.server.get_clients() if c not in before]
            sent = a.streamer.sent(new[-1]) if new else []
            nbytes = sum(a.streamer.index.by_id()[t].content_bytes for t in sent)
            out = (dt, cpu, len(sent), nbytes / 1e6, _first_draw_s(page))
            break
    page.close()
    return out


def first_frame_main() -> None:
    """`--first-frame`: the web mesh, streaming as before and as now, side by side."""
    from playwright.sync_api import sync_playwright

    from viewer import streaming
    from viewer.app import ViewerApp

    args = sys.argv[1:]
    runs = int(args[args.index("--runs") + 1]) if "--runs" in args else 5
    site, _, _ = _site()
    cfg = streaming.StreamingConfig()
    before = streaming.StreamingConfig(batch_bytes=10**15, batch_interval_s=0.0, ack_renders=False)
    paced = dataclasses.replace(cfg, batch_bytes=6_000_000, batch_interval_s=1.0, ack_renders=False)
    acked = dataclasses.replace(cfg, batch_bytes=6_000_000, batch_interval_s=1.0)

    def streamed(c: streaming.StreamingConfig) -> ViewerApp:
        s = streaming.for_site(site, config=c)
        if s is None:
            raise SystemExit(f"{site.root}: no current lod/ (run `fortezza build-lod`)")
        from unittest import mock

        with mock.patch.object(streaming, "for_site", return_value=s):
            return ViewerApp(site, mode="engineer").start(port=0)

    from unittest import mock

    with mock.patch.object(streaming, "for_site", return_value=None):
        web = ViewerApp(site, mode="engineer").start(port=0)
    apps = {
        "web-budget mesh.glb (baseline)": web,
        "streamed lod/, whole selection at once (before)": streamed(before),
        "streamed lod/, batches ≤ 6 MB every 1 s": streamed(paced),
        "streamed lod/, root until drawn, then ≤ 6 MB batches each after the browser's "
        "render answer, ≥ 1 s apart (last session)": streamed(acked),
        f"the same, batches from {cfg.batch_bytes / 1e6:.0f} MB growing ×{cfg.batch_growth:g} "
        f"to {cfg.max_batch_bytes / 1e6:.0f} MB, ≥ {cfg.batch_interval_s:g} s apart (now)": streamed(
            cfg
        ),
    }
    res: dict[str, list[tuple[float, float, int, float, float]]] = {k: [] for k in apps}
    loads = []
    with sync_playwright() as p:
        ctx = _chromium(p)
        time_to_first_frame(ctx, web.url)  # warm Chromium's caches once
        names = list(apps)
        for r in range(runs):
            for name in names[r % len(names) :] + names[: r % len(names)]:
                a = apps[name]
                if a.streamer is None:
                    w, c, f = time_to_first_frame(ctx, a.url, timeout_s=120)
                    res[name].append((w, c, 1, len(a.model.glb) / 1e6, f))
                else:
                    res[name].append(_streamed_first_frame(ctx, a))
                loads.append(os.getloadavg()[0])
                print(name, res[name][-1], flush=True)
        ctx.close()
    for a in apps.values():
        a.stop()
    t = Table(
        "URL opened → first textured frame, streamed lod/ before and now",
        ["mesh", "screenshot median s", "runs s", "ratio vs baseline",
         "first draw in-page median s", "runs s", "ratio vs baseline",
         "Chromium CPU s (median)", "tiles sent by then", "MB sent by then"],
        note=f"{runs} runs each, in rotating order. Load average during the runs "
        f"{min(loads):.0f}–{max(loads):.0f} on {os.cpu_count()} cores (shared machine: wall "
        "times stretch with it; compare within the table). 'Screenshot': from page.goto to "
        "the first screenshot showing the model (as the earlier tables); 'first draw "
        "in-page': from the navigation to the page's first WebGL draw call of ≥ 10,000 "
        "triangles (the model), read in the page. A screenshot needs the page's next "
        "frame, which waits while it decodes what arrived after the first one. CPU and "
        "'sent by then': at the screenshot; 'tiles sent by then': what the streamer had "
        "sent the client (the root is 1 tile).",
    )  # fmt: skip
    base = statistics.median(w for w, *_ in res[names[0]])
    base_f = statistics.median(r[4] for r in res[names[0]])
    for name in names:
        walls = [w for w, *_ in res[name]]
        firsts = [r[4] for r in res[name]]
        med, med_f = statistics.median(walls), statistics.median(firsts)
        t.add(
            name, med, " / ".join(f"{w:.1f}" for w in walls), med / base,
            med_f, " / ".join(f"{f:.1f}" for f in firsts), med_f / base_f,
            statistics.median(r[1] for r in res[name]),
            statistics.median(r[2] for r in res[name]),
            statistics.median(r[3] for r in res[name]),
        )  # fmt: skip
    _write_runs_table("viewer_streaming", t, "--first-frame", runs, args, site)


def pacing_main() -> None:
    """`--pacing`: the batch pacing variants side by side, each page timed to its first
    frame (screenshot and first draw) and then to the full-detail leaves 0.5 m from the
    framed point of the wall (docs/bench/viewer_streaming.md)."""
    from unittest import mock

    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    from viewer import streaming
    from viewer.app import ViewerApp

    args = sys.argv[1:]
    runs = int(args[args.index("--runs") + 1]) if "--runs" in args else 2
    site, _, _ = _site()
    now = streaming.StreamingConfig()
    cfgs = {
        "6 MB batches, ≥ 1 s apart (last session)": dataclasses.replace(
            now, batch_bytes=6_000_000, batch_interval_s=1.0, batch_growth=1.0
        ),
        f"{now.batch_bytes / 1e6:.0f} MB batches throughout, ≥ {now.batch_interval_s:g} s apart": (
            dataclasses.replace(now, batch_growth=1.0)
        ),
        f"{now.batch_bytes / 1e6:.0f} MB growing ×{now.batch_growth:g} to "
        f"{now.max_batch_bytes / 1e6:.0f} MB, ≥ {now.batch_interval_s:g} s apart (now)": now,
    }
    apps = {}
    for name, c in cfgs.items():
        s = streaming.for_site(site, config=c)
        if s is None:
            raise SystemExit(f"{site.root}: no current lod/ (run `fortezza build-lod`)")
        with mock.patch.object(streaming, "for_site", return_value=s):
            apps[name] = ViewerApp(site, mode="engineer").start(port=0)
    res: dict[str, list[tuple[float, float, float]]] = {k: [] for k in apps}
    loads = []
    with sync_playwright() as p:
        ctx = _chromium(p)
        names = list(apps)
        for r in range(runs):
            for name in names[r % len(names) :] + names[: r % len(names)]:
                a = apps[name]
                pg = ctx.new_page()
                t0 = time.perf_counter()
                pg.goto(a.url)
                pg.wait_for_selector("canvas", timeout=90_000)
                ok = False
                while not ok and time.perf_counter() - t0 < 120:
                    with contextlib.suppress(PlaywrightError):
                        ok = _drawn(_shot(pg))
                shot = time.perf_counter() - t0 if ok else float("nan")
                res[name].append((shot, _first_draw_s(pg), _close_up(pg, a)))
                loads.append(os.getloadavg()[0])
                print(name, res[name][-1], flush=True)
                pg.close()
        ctx.close()
    for a in apps.values():
        a.stop()
    t = Table(
        "Pacing of the batches: first frame, then full detail up close",
        ["pacing", "screenshot s", "first draw in-page s", "s until the leaves 0.5 m away"],
        note=f"{runs} runs each (listed), in rotating order; load average "
        f"{min(loads):.0f}–{max(loads):.0f} on {os.cpu_count()} cores. After the first frame "
        "the camera is put 0.5 m from the framed point of the wall; 'n.a.': not all its "
        "leaves arrived within 120 s.",
    )  # fmt: skip
    for name in names:
        t.add(
            name,
            *(
                " / ".join(f"{r[k]:.1f}" if r[k] == r[k] else "n.a." for r in res[name])
                for k in range(3)
            ),
        )  # fmt: skip
    _write_runs_table("viewer_pacing", t, "--pacing", runs, args, site)


def _write_runs_table(
    name: str, t: Table, flag: str, runs: int, args: list[str], site: SiteFolder
) -> None:
    """docs/bench/<name>.md for `--first-frame` / `--pacing`, with the command that made it."""
    site_arg = args[args.index("--site") + 1] if "--site" in args else None
    write_tables(
        name,
        [t],
        command="python -m bench.viewer"
        + (f" --site {site_arg}" if site_arg else "")
        + f" {flag} --runs {runs}",
        intro=f"Site: {site.load_config().site.name}.",
    )


def main() -> None:
    main_guard("viewer")
    if "--first-frame" in sys.argv:
        first_frame_main()
        return
    if "--pacing" in sys.argv:
        pacing_main()
        return
    from unittest import mock

    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    from tests.viewer.conftest import VIEWPORT
    from viewer import streaming
    from viewer.app import ViewerApp

    site, full_glb, baseline = _site()
    stream_app = ViewerApp(site, mode="engineer").start(port=0)
    if stream_app.streamer is None:
        stream_app.stop()
        stream_app = None
    # every other row shows model/mesh.glb, as the viewer did before streaming
    no_stream = mock.patch.object(streaming, "for_site", return_value=None)
    no_stream.start()
    app = ViewerApp(site, mode="engineer").start(port=0)
    web_glb = app.model.glb
    full_app = ViewerApp(site, mode="engineer").start(port=0)
    full_app.server.scene.add_glb("/site/mesh", full_glb)
    n_faces = len(app.model.mesh.faces)
    n_faces_full = len(trimesh.load(io.BytesIO(full_glb), file_type="glb", force="mesh").faces)
    # What the first frame cost before: the same mesh under an environment map (the
    # viewer's lighting until 2026-12-15), and with the full atlas as a PNG texture.
    env_app = ViewerApp(site, mode="engineer").start(port=0)
    env_app.server.scene.configure_environment_map("warehouse", environment_intensity=0.5)
    variants = {"web-budget mesh.glb under an environment map": (env_app, web_glb)}
    atlas = site.model_dir / "texture.png"
    if atlas.is_file():
        from reconstruct.export import glb_replace_image

        png_glb = glb_replace_image(web_glb, atlas.read_bytes(), "image/png")
        png_app = ViewerApp(site, mode="engineer").start(port=0)
        png_app.server.scene.add_glb("/site/mesh", png_glb)
        with Image.open(atlas) as im:
            variants[f"web-budget mesh, full {im.width}×{im.height} PNG atlas"] = (png_app, png_glb)
    no_stream.stop()
    rows = {}
    rss: dict[str, float] = {}
    near: dict[str, float] = {}
    walks: dict[str, list[tuple[int, float, bool, float, float]]] = {}
    with sync_playwright() as p:
        ctx = _chromium(p)
        time_to_first_frame(ctx, app.url)  # warm Chromium's caches once
        empty = _empty_server()
        empty_url = f"http://127.0.0.1:{empty.get_port()}/"
        rows["empty scene (client start-up floor)"] = [
            time_to_first_frame(ctx, empty_url, empty=True) for _ in range(3)
        ]
        print("empty", rows["empty scene (client start-up floor)"], flush=True)
        empty.stop()
        timed = [("full-resolution (baseline)", full_app)]
        timed += [(name, a) for name, (a, _) in variants.items()] + [("web-budget mesh.glb", app)]
        if stream_app is not None:
            timed.append(("streamed lod/ (root tile first)", stream_app))
        for name, a in timed:
            rows[name] = [time_to_first_frame(ctx, a.url) for _ in range(3)]
            print(name, rows[name], flush=True)
        for name, a in timed:  # memory once the first frame is drawn, one page at a time
            pg = ctx.new_page()
            pg.goto(a.url)
            pg.wait_for_selector("canvas", timeout=90_000)
            t, ok = time.perf_counter(), False
            while not ok and time.perf_counter() - t < 120:
                with contextlib.suppress(PlaywrightError):
                    ok = _drawn(_shot(pg))
            rss[name] = _chromium_rss_mb(PROFILE)
            if a is stream_app or a is app:
                near[name] = _close_up(pg, a)
                rss[name + " (close up)"] = _chromium_rss_mb(PROFILE)
                shots = Path(tempfile.mkdtemp(prefix="bench-viewer-closeups-"))
                walks[name] = _marker_walk(pg, a, shots)
                print("close-up screenshots in", shots, flush=True)
            pg.close()
        load_1min = os.getloadavg()[0]
        # Ten browsers at once on one server: the streamed one where the site has lod/.
        ten_app = stream_app or app
        pages = []
        t0 = time.perf_counter()
        for _ in range(10):
            pg = ctx.new_page()
            pg.set_viewport_size({"width": 480, "height": 360})
            pg.goto(ten_app.url, wait_until="commit")
            pages.append(pg)

        def n_ready() -> int:
            n = 0
            for c in ten_app.server.get_clients().values():
                with contextlib.suppress(AssertionError):
                    c.camera.position  # noqa: B018 — set once the client has rendered
                    n += 1
            return n

        while n_ready() < 10 and time.perf_counter() - t0 < 180:
            time.sleep(0.05)
        ready_s = time.perf_counter() - t0
        t = time.perf_counter()
        with urllib.request.urlopen(ten_app.url, timeout=10) as r:
            r.read()
        http_s = time.perf_counter() - t
        n_clients = len(ten_app.server.get_clients())
        # Background tabs do not paint: bring each to the front in turn, and close it
        # once it has drawn the model (ten software renderers drawing at once on two
        # cores would measure the machine, not the server).
        drawn_at = []
        for pg in pages:
            pg.bring_to_front()
            pg.set_viewport_size(VIEWPORT)
            ok = False
            while not ok and time.perf_counter() - t0 < 300:
                with contextlib.suppress(PlaywrightError):
                    ok = _drawn(_shot(pg))
            drawn_at.append(time.perf_counter() - t0 if ok else float("nan"))
            pg.close()
        print("ten", n_clients, ready_s, drawn_at, http_s, flush=True)
        ctx.close()
    for a in (
        app,
        full_app,
        *(a for a, _ in variants.values()),
        *([stream_app] if stream_app else []),
    ):
        a.stop()

    t1 = Table(
        "URL opened → first textured frame, headless Chromium (SwiftShader)",
        [
            "mesh",
            "faces",
            "GLB MB",
            "median s",
            "runs s",
            "Chromium CPU s",
            "Chromium RSS MB",
            "ratio vs baseline",
        ],
        note=f"Baseline: {baseline}. Target ≤ 5 s for the sample site. Load average "
        f"during the runs: {load_1min:.1f} on {os.cpu_count()} cores (the machine is shared): "
        "wall times stretch with it; Chromium's CPU seconds (all its processes) do not.",
    )

    def wall(name: str) -> list[float]:
        return [r[0] for r in rows[name]]

    def cpu(name: str) -> float:
        return statistics.median(r[1] for r in rows[name])

    base = statistics.median(wall("full-resolution (baseline)"))
    for name, glb_mb, nf in (
        ("empty scene (client start-up floor)", 0.0, 0),
        ("full-resolution (baseline)", len(full_glb) / 1e6, n_faces_full),
        *((name, len(g) / 1e6, n_faces) for name, (_, g) in variants.items()),
        ("web-budget mesh.glb", len(web_glb) / 1e6, n_faces),
        *(
            [
                (
                    "streamed lod/ (root tile first)",
                    stream_app.streamer.index.root.content_bytes / 1e6,
                    stream_app.streamer.index.root.faces,
                )
            ]
            if stream_app is not None and stream_app.streamer is not None
            else []
        ),
    ):
        med = statistics.median(wall(name))
        runs = " / ".join(f"{x:.2f}" for x in wall(name))
        t1.add(name, nf, glb_mb, med, runs, cpu(name), rss.get(name, float("nan")), med / base)
    t3 = Table(
        "Camera 0.5 m from the wall: what the browser draws up close",
        ["mesh", "s until drawn at full detail", "bytes held MB", "texel mm", "Chromium RSS MB"],
        note="The camera is put 0.5 m in front of the framed point of the wall. Streamed: "
        "seconds until a leaf tile (the full mesh, full-resolution texture) is shown "
        "there, and the tile bytes the client holds (its budget is "
        f"{streaming.StreamingConfig().max_bytes / 1e6:.0f} MB). Web mesh: nothing more "
        "arrives; its texel is the 2048 px JPEG atlas's.",
    )
    for name, secs in near.items():
        if (
            name.startswith("streamed")
            and stream_app is not None
            and stream_app.streamer is not None
        ):
            st = stream_app.streamer
            held = max(st.peak_bytes.values(), default=0) / 1e6
            texel = st.index.source_texel_m * 1000
        else:
            held, texel = len(web_glb) / 1e6, _web_texel_mm(site)
        t3.add(name, secs, held, texel, rss.get(name + " (close up)", float("nan")))
    t4 = Table(
        f"Camera 0.5 m in front of a marker, {N_MARKERS} markers in turn: legible? memory bounded?",
        ["mesh", "marker", "s until its leaves arrived", "id decoded from the screenshot",
         "tile MB held", "Chromium RSS MB"],
        note="Overlays hidden; the camera looks straight at each pair's reference marker "
        "from 0.5 m. 'Decoded': OpenCV's ArUco detection (reconstruct.detect) finds that "
        "marker's id in the browser's screenshot (1000×700 px canvas), i.e. every cell of "
        "it is legible. Tile MB held: what the streamer's client holds then (budget "
        f"{streaming.StreamingConfig().max_bytes / 1e6:.0f} MB); RSS: all Chromium's "
        "processes (shared pages counted in each: an upper bound).",
    )  # fmt: skip
    for name, walk in walks.items():
        for mid, secs, ok, held, mb in walk:
            t4.add(name, mid, secs, "yes" if ok else "no", held, mb)
    t2 = Table(
        "Ten browsers at once on one server ("
        + ("streamed lod/" if stream_app is not None else "web-budget mesh")
        + ")",
        [
            "clients",
            "all connected with a camera after s",
            "all seen drawn after s",
            "HTTP GET meanwhile s",
        ],
        note="Pages opened together, all connected at once; the HTTP request is made while "
        "all ten are connected. Each is then brought to the front and checked, and closed "
        "once drawn (headless background tabs do not paint), so the third column is an "
        "upper bound.",
    )
    all_drawn = max(drawn_at) if all(d == d for d in drawn_at) else float("nan")
    t2.add(n_clients, ready_s, all_drawn, http_s)  # n.a. if one never drew
    site_arg = sys.argv[sys.argv.index("--site") + 1] if "--site" in sys.argv else None
    write_tables(
        "viewer",
        [t1, t3, t4, t2] if near else [t1, t2],
        command="python -m bench.viewer" + (f" --site {site_arg}" if site_arg else ""),
        intro=f"Site: {site.load_config().site.name}.",
    )


if __name__ == "__main__":
    main()
