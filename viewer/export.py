"""`export_static(site, out)`: a folder any static web server can host, no Python.

```
OUT/
  index.html           site name, description, the 3D scene (iframe), the cracks'
                       and sensors' charts and plain-language text, the tour
  index.<code>.html    the same page in each other language the site translates
                       ([i18n.<code>] in site.toml, viewer/i18n.py), linked both ways
  plotly.min.js        from the plotly package (offline: no CDN)
  viewer/index.html    viser's built client (one file, shipped inside viser)
  viewer/scene.viser   the public-mode scene, serialised by viser
  viewer/scene.<code>.viser  the same with the crack labels in that language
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
from dataclasses import dataclass, field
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
from viewer import describe, i18n

logger = logging.getLogger(__name__)

VISER_CLIENT = Path(viser.__file__).parent / "client" / "build" / "index.html"
PLOTLY_JS = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


@dataclass(frozen=True, kw_only=True)
class ExportResult:
    out: Path
    scene_bytes: int
    n_charts: int
    """On the English page (each language's page has the same charts)."""
    languages: list[str] = field(default_factory=lambda: [i18n.DEFAULT])
    """The pages written: `index.html` (English) and `index.<code>.html`."""


def _vec(v) -> str:
    return ",".join(f"{float(x):.3f}" for x in v)


def scene_url(
    position, look_at, fov_rad: float | None = None, *, scene: str = "scene.viser"
) -> str:
    params = {
        "playbackPath": scene,
        "initialCameraPosition": _vec(position),
        "initialCameraLookAt": _vec(look_at),
        "initialCameraUp": "0,0,1",
        "hideViserLogo": "",
    }
    if fov_rad is not None:
        params["initialCameraFov"] = f"{fov_rad:.4f}"
    return "viewer/index.html?" + urlencode(params)


def page_name(lang: str) -> str:
    """`index.html` for English, `index.<code>.html` for the other languages."""
    return "index.html" if lang == i18n.DEFAULT else f"index.{lang}.html"


def scene_name(lang: str) -> str:
    return "scene.viser" if lang == i18n.DEFAULT else f"scene.{lang}.viser"


_PAGE = """<!doctype html>
<html lang="{lang}"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<script src="plotly.min.js"></script>
<style>
body {{ font-family: system-ui, sans-serif; margin: 0; color: #222; background: #faf8f5; }}
header {{ padding: 1rem 2rem; background: #6e4a2a; color: #fff; }}
header p {{ margin: .3rem 0 0; opacity: .9; }}
header nav a {{ color: #fff; margin-right: .8rem; }}
main {{ padding: 1rem 2rem; max-width: 1100px; }}
#scene {{ width: 100%; height: 65vh; border: 1px solid #ccc; background: #fff; }}
section {{ margin: 1.5rem 0; }}
.status {{ font-weight: 600; }}
.tour button {{ margin: .2rem .4rem .2rem 0; }}
.note {{ color: #666; font-style: italic; }}
</style></head>
<body>
<header><h1>{title}</h1><p>{description}</p>{languages}</header>
<main>
<iframe id="scene" src="{scene_src}" title="{scene_title}"></iframe>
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
    langs = i18n.offered(app.cfg)
    scenes: dict[str, bytes] = {}
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        app.build(server)
        for lang in langs:  # the crack labels in each language, the rest as is
            for cid, ov in app.cracks.items():
                if (label := ov.handles.get("label")) is not None:
                    label.text = describe.public_crack_label(app.data, cid, lang)
            scenes[lang] = server.get_scene_serializer().serialize()
    finally:
        server.stop()
    pages = {lang: _page(app, lang, langs, globe is not None, show_progress) for lang in langs}
    n_charts = pages[i18n.DEFAULT][1]
    with atomic_path(out) as tmp:
        (tmp / "viewer").mkdir(parents=True)
        shutil.copyfile(VISER_CLIENT, tmp / "viewer" / "index.html")
        for lang, scene in scenes.items():
            (tmp / "viewer" / scene_name(lang)).write_bytes(scene)
            (tmp / page_name(lang)).write_text(pages[lang][0], encoding="utf-8")
        shutil.copyfile(PLOTLY_JS, tmp / "plotly.min.js")
        if globe is not None:
            _write_globe(tmp, site, globe, title=app.cfg.site.name, cesium_url=cesium_url)
        (tmp / MARK).write_text("written by `fortezza export-static`\n", encoding="utf-8")
    scene = scenes[i18n.DEFAULT]
    logger.info("static site written to %s (scene %.1f MB; %s)", out, len(scene) / 1e6,
                ", ".join(page_name(lang) for lang in langs))  # fmt: skip
    return ExportResult(out=out, scene_bytes=len(scene), n_charts=n_charts, languages=langs)


def _page(
    app: Any, lang: str, langs: list[str], globe: bool, show_progress: bool
) -> tuple[str, int]:
    """(index page in `lang`, number of charts on it)."""
    data = app.data
    cfg = i18n.translated(app.cfg, lang)
    sections, n_charts = [], 0
    items = [("crack", c.id) for c in cfg.cracks] + [("sensor", s.id) for s in cfg.sensors]
    for kind, oid in track(items, f"charts ({lang})", show=show_progress):
        if kind == "crack":
            text = describe.plain_crack_text(data, oid, lang)
            figs = describe.crack_charts(data, oid, None, lang)
            for p in data.crack_pairs(oid):
                figs += describe.pair_charts(data, p, None, lang)[:1]
        else:
            text = describe.plain_sensor_text(data, oid, lang)
            figs = describe.sensor_charts(data, oid, None, lang)
        charts = "\n".join(
            chart_html(f, div_id=f"chart-{kind}-{oid}-{i}") for i, f in enumerate(figs)
        )
        n_charts += len(figs)
        sections.append(
            f'<section id="{kind}-{html.escape(oid)}"><p>{_md(text)}</p>{charts}</section>'
        )
    if not data.has_monitoring:
        sections.append(f'<p class="note">{html.escape(i18n.tr(lang, "no_data"))}</p>')
    scene = scene_name(lang)
    tour = ""
    if cfg.tour:
        buttons = "".join(
            f"<button onclick=\"goTo('{scene_url(s.position, s.look_at, scene=scene)}')\">"
            f"{i}. {html.escape(s.title)}</button>"
            for i, s in enumerate(cfg.tour, start=1)
        )
        texts = "".join(
            f"<li><strong>{html.escape(s.title)}</strong> — {html.escape(s.text)}</li>"
            for s in cfg.tour
        )
        tour = (
            f'<section class="tour"><h2>{html.escape(i18n.tr(lang, "tour"))}</h2>{buttons}'
            f"<ol>{texts}</ol></section>"
        )
    languages = ""
    if len(langs) > 1:
        links = " ".join(
            f'<a href="{page_name(code)}" hreflang="{code}" lang="{code}">'
            f"{html.escape(i18n.NAMES[code])}</a>"
            for code in langs
            if code != lang
        )
        languages = f"<nav>{links}</nav>"
    cam = app.camera
    page = _PAGE.format(
        lang=lang,
        title=html.escape(cfg.site.name),
        description=html.escape(cfg.site.description),
        languages=languages,
        scene_title=html.escape(i18n.tr(lang, "page.scene")),
        scene_src=scene_url(cam.position, cam.look_at, cam.fov_rad, scene=scene),
        tour=tour,
        body="\n".join(sections),
        globe=(
            f'<p><a href="globe.html">{html.escape(i18n.tr(lang, "page.globe"))}</a> · '
            '<a href="tiles/tileset.json">tileset.json</a></p>'
            if globe
            else ""
        ),
    )
    return page, n_charts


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
