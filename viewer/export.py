"""`export_static(site, out)`: a folder any static web server can host, no Python.

```
OUT/
  index.html           site name, description, the 3D scene (iframe), the cracks'
                       and sensors' charts and plain-language text, the tour
  plotly.min.js        from the plotly package (offline: no CDN)
  viewer/index.html    viser's built client (one file, shipped inside viser)
  viewer/scene.viser   the public-mode scene, serialised by viser
  .fortezza-export     marks the folder as ours (a re-export replaces it)
```
With `tiles=True` (`fortezza export-static --tiles`) the page can also show the model
on the globe, in CesiumJS, from the levels of detail (`fortezza build-lod`):
```
  tiles/               the 3D Tiles export (publish.tiles: tileset.json, GLBs, overlays)
  globe.html           a CesiumJS page showing it (viewer.cesium)
  cesium/              CesiumJS's Build/Cesium, unless `cesium_url` points elsewhere
```
viser's scene serialisation drops GUI panels, so the charts live in index.html.
"""

from __future__ import annotations

import contextlib
import html
import io
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

import plotly
import viser

from fortezza.config import GeodeticOrigin
from fortezza.io import atomic_path
from fortezza.progress import track
from fortezza.site import SiteFolder
from overlays.charts import chart_html
from publish.folders import MARK, check_out_folder
from publish.io import LodIndex
from viewer import describe

logger = logging.getLogger(__name__)

VISER_CLIENT = Path(viser.__file__).parent / "client" / "build" / "index.html"
PLOTLY_JS = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


@dataclass(frozen=True, kw_only=True)
class ExportResult:
    out: Path
    scene_bytes: int
    n_charts: int


def _vec(v) -> str:
    return ",".join(f"{float(x):.3f}" for x in v)


def scene_url(position, look_at, fov_rad: float | None = None) -> str:
    params = {
        "playbackPath": "scene.viser",
        "initialCameraPosition": _vec(position),
        "initialCameraLookAt": _vec(look_at),
        "initialCameraUp": "0,0,1",
        "hideViserLogo": "",
    }
    if fov_rad is not None:
        params["initialCameraFov"] = f"{fov_rad:.4f}"
    return "viewer/index.html?" + urlencode(params)


_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<script src="plotly.min.js"></script>
<style>
body {{ font-family: system-ui, sans-serif; margin: 0; color: #222; background: #faf8f5; }}
header {{ padding: 1rem 2rem; background: #6e4a2a; color: #fff; }}
header p {{ margin: .3rem 0 0; opacity: .9; }}
main {{ padding: 1rem 2rem; max-width: 1100px; }}
#scene {{ width: 100%; height: 65vh; border: 1px solid #ccc; background: #fff; }}
section {{ margin: 1.5rem 0; }}
.status {{ font-weight: 600; }}
.tour button {{ margin: .2rem .4rem .2rem 0; }}
.note {{ color: #666; font-style: italic; }}
</style></head>
<body>
<header><h1>{title}</h1><p>{description}</p></header>
<main>
<iframe id="scene" src="{scene_src}" title="3D model"></iframe>
{globe}
{tour}
{body}
</main>
<script>
function goTo(src) {{ document.getElementById("scene").src = src; }}
</script>
</body></html>
"""


def _md(text: str) -> str:
    """The few Markdown marks describe.py uses (**bold**), as HTML."""
    parts = html.escape(text).split("**")
    return "".join(f"<strong>{p}</strong>" if i % 2 else p for i, p in enumerate(parts))


def export_static(
    site: SiteFolder,
    out: Path,
    *,
    show_progress: bool = False,
    tiles: bool = False,
    cesium_url: str | None = None,
) -> ExportResult:
    """Write the static site to `out` (replaced if it is a previous export); with
    `tiles`, the 3D Tiles of `lod/` and a CesiumJS page too (`cesium_url`: where the
    page loads CesiumJS from; None copies the local npm install beside it)."""
    from viewer.app import ViewerApp

    out = Path(out)
    check_out_folder(out)
    globe = _globe_parts(site, cesium_url) if tiles else None
    app = ViewerApp(site, mode="public")
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        app.build(server)
        scene = server.get_scene_serializer().serialize()
    finally:
        server.stop()

    data, cfg = app.data, app.cfg
    sections, n_charts = [], 0
    items = [("crack", c.id) for c in cfg.cracks] + [("sensor", s.id) for s in cfg.sensors]
    for kind, oid in track(items, "charts", show=show_progress):
        if kind == "crack":
            text = describe.plain_crack_text(data, oid)
            figs = describe.crack_charts(data, oid, None)
            for p in data.crack_pairs(oid):
                figs += describe.pair_charts(data, p, None)[:1]
        else:
            text = describe.plain_sensor_text(data, oid)
            figs = describe.sensor_charts(data, oid, None)
        charts = "\n".join(
            chart_html(f, div_id=f"chart-{kind}-{oid}-{i}") for i, f in enumerate(figs)
        )
        n_charts += len(figs)
        sections.append(
            f'<section id="{kind}-{html.escape(oid)}"><p>{_md(text)}</p>{charts}</section>'
        )
    if not data.has_monitoring:
        sections.append('<p class="note">No monitoring data yet: no charts to show.</p>')
    tour = ""
    if cfg.tour:
        buttons = "".join(
            f"<button onclick=\"goTo('{scene_url(s.position, s.look_at)}')\">"
            f"{i}. {html.escape(s.title)}</button>"
            for i, s in enumerate(cfg.tour, start=1)
        )
        texts = "".join(
            f"<li><strong>{html.escape(s.title)}</strong> — {html.escape(s.text)}</li>"
            for s in cfg.tour
        )
        tour = f'<section class="tour"><h2>Guided tour</h2>{buttons}<ol>{texts}</ol></section>'
    cam = app.camera
    page = _PAGE.format(
        title=html.escape(cfg.site.name),
        description=html.escape(cfg.site.description),
        scene_src=scene_url(cam.position, cam.look_at, cam.fov_rad),
        tour=tour,
        body="\n".join(sections),
        globe=(
            '<p><a href="globe.html">The model on the globe (CesiumJS, 3D Tiles)</a> · '
            '<a href="tiles/tileset.json">tileset.json</a></p>'
            if globe
            else ""
        ),
    )
    with atomic_path(out) as tmp:
        (tmp / "viewer").mkdir(parents=True)
        shutil.copyfile(VISER_CLIENT, tmp / "viewer" / "index.html")
        (tmp / "viewer" / "scene.viser").write_bytes(scene)
        shutil.copyfile(PLOTLY_JS, tmp / "plotly.min.js")
        (tmp / "index.html").write_text(page, encoding="utf-8")
        if globe is not None:
            _write_globe(tmp, site, globe, title=cfg.site.name, cesium_url=cesium_url)
        (tmp / MARK).write_text("written by `fortezza export-static`\n", encoding="utf-8")
    logger.info("static site written to %s (scene %.1f MB)", out, len(scene) / 1e6)
    return ExportResult(out=out, scene_bytes=len(scene), n_charts=n_charts)


@dataclass(frozen=True, kw_only=True)
class _Globe:
    index: LodIndex
    origin: GeodeticOrigin
    overlays: dict[str, Any]


def _globe_parts(site: SiteFolder, cesium_url: str | None) -> _Globe:
    """What the globe page needs, checked before anything is written."""
    from publish.georef import georeferenced_origin
    from publish.io import load_lod_index
    from viewer.cesium import cesium_build
    from viewer.data import load_site_data
    from viewer.geolayer import overlays_geojson

    origin = georeferenced_origin(site)
    index = load_lod_index(site.root / "lod" / "lod.json")
    if cesium_url is None:
        cesium_build()
    return _Globe(
        index=index, origin=origin, overlays=overlays_geojson(load_site_data(site), origin)
    )


def _write_globe(
    tmp: Path, site: SiteFolder, g: _Globe, *, title: str, cesium_url: str | None
) -> None:
    from publish.tiles import write_tiles
    from viewer.cesium import cesium_build, cesium_page

    write_tiles(
        tmp / "tiles", site.root / "lod", g.index, g.origin, overlays=g.overlays, site_name=title
    )
    if cesium_url is None:
        shutil.copytree(cesium_build(), tmp / "cesium")
    page = cesium_page(
        title=title,
        cesium_base=cesium_url or "cesium",
        tileset_url="tiles/tileset.json",
        overlays_url="tiles/overlays.geojson",
    )
    (tmp / "globe.html").write_text(page, encoding="utf-8")
