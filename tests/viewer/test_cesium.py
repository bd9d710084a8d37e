"""CesiumJS (npm `cesium`, served from the local install, no network) draws the 3D
Tiles export in headless Chromium: non-blank, textured, and where the origin says."""

from __future__ import annotations

import http.server
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

from fortezza.config import GeodeticOrigin
from publish import lod
from publish.tiles import T_ecef_site
from reconstruct.export import read_ply
from tests.publish.conftest import ORIGIN, add_geo_model
from tests.viewer.site_builder import build_site
from viewer.cesium import CESIUM_BUILD, cesium_page

ORIG = GeodeticOrigin(**ORIGIN)


@pytest.fixture(scope="module")
def tiles_out(tmp_path_factory):
    from fortezza.cli import main

    if not (CESIUM_BUILD / "Cesium.js").is_file() or shutil.which("node") is None:
        pytest.skip(f"CesiumJS absent ({CESIUM_BUILD}): `scripts/setup.sh --test` installs it")
    root = tmp_path_factory.mktemp("cesium")
    site = add_geo_model(build_site(root / "site"))
    lod.run(site, config=lod.LodConfig(max_tile_faces=600), show_progress=False)
    assert main(["export-tiles", str(site.root), str(root / "tiles")]) == 0
    return site, root / "tiles"


def _serve(routes: dict[str, Path]):
    class Handler(http.server.SimpleHTTPRequestHandler):
        def translate_path(self, path: str) -> str:
            p = path.split("?", 1)[0]
            for prefix, root in routes.items():
                if p.startswith(prefix):
                    return str(root / p[len(prefix) :].lstrip("/"))
            return super().translate_path(path)

        def log_message(self, *args: object) -> None:
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd


@pytest.mark.browser
def test_cesium_draws_the_tileset_where_the_origin_says(
    tiles_out, chromium, tmp_path, artifacts_dir
):
    import open3d as o3d

    lod_site, tiles_out = tiles_out
    page_dir = tmp_path / "page"
    page_dir.mkdir()
    (page_dir / "index.html").write_text(
        cesium_page(
            title="test",
            cesium_base="/cesium",
            tileset_url="/tiles/tileset.json",
            overlays_url="/tiles/overlays.geojson",
            globe=False,
        )
    )
    httpd = _serve({"/cesium/": CESIUM_BUILD, "/tiles/": tiles_out, "/": page_dir})
    page = chromium.new_page()
    try:
        page.goto(f"http://127.0.0.1:{httpd.server_address[1]}/index.html")
        page.wait_for_function(
            "window.fortezza && (window.fortezza.ready || window.fortezza.error)", timeout=90_000
        )
        assert page.evaluate("window.fortezza.error") is None
        page.wait_for_function("window.fortezza.tileset.tilesLoaded", timeout=90_000)
        page.wait_for_timeout(500)
        png = page.screenshot(path=str(artifacts_dir / "cesium-tileset.png"))
        # what Cesium draws at the centre of the view (ECEF), and the camera's ray
        res = page.evaluate(
            """() => { const w = window.fortezza.widget, c = w.scene.canvas;
            const p = w.scene.pickPosition(new Cesium.Cartesian2(c.clientWidth / 2, c.clientHeight / 2));
            const o = w.camera.positionWC, d = w.camera.directionWC;
            return { hit: p ? [p.x, p.y, p.z] : null, cam: [o.x, o.y, o.z], dir: [d.x, d.y, d.z],
                     overlays: window.fortezza.overlays }; }"""
        )
    finally:
        page.close()
        httpd.shutdown()
    from io import BytesIO

    from PIL import Image

    img = np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(int)
    drawn = img.sum(axis=2) > 30  # background black: no globe, no sky
    assert drawn.mean() > 0.05, "Cesium drew nothing"
    r, g, b = img[drawn].mean(axis=0)
    assert r > b + 20, (r, g, b)  # the brick texture, not a flat grey
    assert res["overlays"] > 0
    assert res["hit"] is not None, "nothing under the centre of the view"
    T = T_ecef_site(ORIG)
    R, o = T[:3, :3], T[:3, 3]
    hit = R.T @ (np.asarray(res["hit"]) - o)
    cam, d = R.T @ (np.asarray(res["cam"]) - o), R.T @ np.asarray(res["dir"])
    V, F, _ = read_ply(lod_site.model_dir / "mesh_full.ply")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    t = scene.cast_rays(o3d.core.Tensor(np.concatenate([cam, d])[None].astype(np.float32)))[
        "t_hit"
    ].numpy()[0]
    assert np.isfinite(t), "the true wall is not under the centre of Cesium's view"
    err = float(np.linalg.norm(hit - (cam + t * d)))
    assert err < 1.0, f"Cesium draws the wall {err:.2f} m from where the origin puts it"
