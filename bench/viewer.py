"""Viewer benchmark: URL opened → first textured frame in headless Chromium, and the
GLB size, for the web-budget mesh against the full-resolution mesh; ten browsers on
one server.

    python -m bench.viewer [--site SITE]

SITE defaults to the processed sample site in demo-site/ (`make demo`); without one,
the viewer tests' wall (tests/viewer/site_builder.py) is used, its "full-resolution"
baseline being the same wall subdivided 64 times finer. A frame counts as drawn
when the middle of the view is covered by the model (screenshots polled, so times
carry ~0.1 s of polling granularity).
"""

from __future__ import annotations

import contextlib
import io
import os
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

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


def _chromium_cpu_s(profile: str) -> float:
    """CPU seconds used so far by the Chromium started with `profile` and all its
    child processes (from /proc): unlike wall time, barely changed by other users'
    load on a shared machine."""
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
    roots = {pid for pid, (_, _, cmd) in procs.items() if profile.encode() in cmd}
    family, grew = set(roots), True
    while grew:
        kids = {pid for pid, (ppid, _, _) in procs.items() if ppid in family} - family
        family |= kids
        grew = bool(kids)
    return sum(procs[p][1] for p in family) / os.sysconf("SC_CLK_TCK")


PROFILE = tempfile.mkdtemp(prefix="bench-chromium-")


def time_to_first_frame(
    ctx, url: str, *, timeout_s: float = 90, empty: bool = False
) -> tuple[float, float]:
    """(wall seconds, Chromium CPU seconds) from page.goto to the first screenshot
    showing the model (for the empty scene: to the first frame at all)."""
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
            page.close()
            return dt, cpu
    page.close()
    return float("nan"), float("nan")


def _empty_server():
    import viser

    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    server.gui.main_panel.dock_right()
    server.gui.add_markdown("empty scene")
    return server


def main() -> None:
    main_guard("viewer")
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    from tests.viewer.conftest import CHROMIUM_ARGS, VIEWPORT
    from viewer.app import ViewerApp

    site, full_glb, baseline = _site()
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
    rows = {}
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            PROFILE,
            executable_path="/usr/bin/chromium",
            headless=True,
            args=CHROMIUM_ARGS,
            viewport=VIEWPORT,
        )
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
        for name, a in timed:
            rows[name] = [time_to_first_frame(ctx, a.url) for _ in range(3)]
            print(name, rows[name], flush=True)
        load_1min = os.getloadavg()[0]
        # Ten browsers at once on the web-budget server.
        pages = []
        t0 = time.perf_counter()
        for _ in range(10):
            pg = ctx.new_page()
            pg.set_viewport_size({"width": 480, "height": 360})
            pg.goto(app.url, wait_until="commit")
            pages.append(pg)

        def n_ready() -> int:
            n = 0
            for c in app.server.get_clients().values():
                with contextlib.suppress(AssertionError):
                    c.camera.position  # noqa: B018 — set once the client has rendered
                    n += 1
            return n

        while n_ready() < 10 and time.perf_counter() - t0 < 180:
            time.sleep(0.05)
        ready_s = time.perf_counter() - t0
        t = time.perf_counter()
        with urllib.request.urlopen(app.url, timeout=10) as r:
            r.read()
        http_s = time.perf_counter() - t
        n_clients = len(app.server.get_clients())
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
    for a in (app, full_app, *(a for a, _ in variants.values())):
        a.stop()

    t1 = Table(
        "URL opened → first textured frame, headless Chromium (SwiftShader)",
        ["mesh", "faces", "GLB MB", "median s", "runs s", "Chromium CPU s", "ratio vs baseline"],
        note=f"Baseline: {baseline}. Target ≤ 5 s for the sample site. Load average "
        f"during the runs: {load_1min:.1f} on {os.cpu_count()} cores (the machine is shared): "
        "wall times stretch with it; Chromium's CPU seconds (all its processes) do not.",
    )

    def wall(name: str) -> list[float]:
        return [w for w, _ in rows[name]]

    def cpu(name: str) -> float:
        return statistics.median(c for _, c in rows[name])

    base = statistics.median(wall("full-resolution (baseline)"))
    for name, glb_mb, nf in (
        ("empty scene (client start-up floor)", 0.0, 0),
        ("full-resolution (baseline)", len(full_glb) / 1e6, n_faces_full),
        *((name, len(g) / 1e6, n_faces) for name, (_, g) in variants.items()),
        ("web-budget mesh.glb", len(web_glb) / 1e6, n_faces),
    ):
        med = statistics.median(wall(name))
        runs = " / ".join(f"{x:.2f}" for x in wall(name))
        t1.add(name, nf, glb_mb, med, runs, cpu(name), med / base)
    t2 = Table(
        "Ten browsers at once on one server (web-budget mesh)",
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
        [t1, t2],
        command="python -m bench.viewer" + (f" --site {site_arg}" if site_arg else ""),
        intro=f"Site: {site.load_config().site.name}.",
    )


if __name__ == "__main__":
    main()
