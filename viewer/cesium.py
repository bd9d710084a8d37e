"""A CesiumJS page for a 3D Tiles export: the tileset on the globe, the overlays layer
(cracks, pairs, sensors coloured by status), offline.

CesiumJS is not a Python package: `scripts/setup.sh --test` installs the npm package
`cesium` (pinned in scripts/node/package-lock.json) into `.venv/node/`; its `Build/Cesium`
is what the page loads, copied beside it, or from `cesium_url` when given.
"""

from __future__ import annotations

import html
import json
import os
from pathlib import Path

from fortezza.errors import UserError

REPO = Path(__file__).resolve().parents[1]
NODE_MODULES = Path(
    os.environ.get("FORTEZZA_NODE_MODULES", REPO / ".venv" / "node" / "node_modules")
)
CESIUM_BUILD = NODE_MODULES / "cesium" / "Build" / "Cesium"
STATUS_CSS = {"normal": "#2e9e44", "watch": "#e6a000", "alert": "#d7263d", "unknown": "#8a8a8a"}

_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<script>window.CESIUM_BASE_URL = {base_json};</script>
<script src="{base}/Cesium.js"></script>
<link rel="stylesheet" href="{base}/Widgets/widgets.css">
<style>html, body, #globe {{ margin: 0; width: 100%; height: 100%; overflow: hidden; }}</style>
</head><body><div id="globe"></div>
<script>
// No imagery nor terrain from the network: the model alone on a plain globe.
const widget = new Cesium.CesiumWidget("globe", {{
  baseLayer: false, skyBox: false, skyAtmosphere: false, requestRenderMode: false,
  contextOptions: {{ webgl: {{ preserveDrawingBuffer: true }} }},
}});
widget.scene.globe.baseColor = Cesium.Color.fromCssColorString("#d8d4cc");
widget.scene.globe.show = {globe};
const COLOURS = {colours};
window.fortezza = {{ ready: false, error: null, widget }};
(async () => {{
  try {{
    const tileset = await Cesium.Cesium3DTileset.fromUrl({tileset_json}, {{ maximumScreenSpaceError: 4 }});
    widget.scene.primitives.add(tileset);
    window.fortezza.tileset = tileset;
    {overlays}
    await widget.camera.flyToBoundingSphere(tileset.boundingSphere, {{ duration: 0 }});
    window.fortezza.ready = true;
  }} catch (e) {{ window.fortezza.error = String(e); }}
}})();
</script></body></html>
"""

_OVERLAYS = """const layer = await Cesium.GeoJsonDataSource.load({url}, {{ clampToGround: false }});
    for (const e of layer.entities.values) {{
      const c = Cesium.Color.fromCssColorString(COLOURS[e.properties.status.getValue()] || "#888");
      if (e.polyline) {{ e.polyline.material = c; e.polyline.width = 4; }}
      if (e.billboard) {{ e.billboard = undefined; e.point = {{ pixelSize: 10, color: c }}; }}
    }}
    widget.dataSources.add(layer);
    window.fortezza.overlays = layer.entities.values.length;"""


def cesium_page(
    *,
    title: str,
    cesium_base: str,
    tileset_url: str = "tileset.json",
    overlays_url: str | None = "overlays.geojson",
    globe: bool = True,
) -> str:
    """The page's HTML; `cesium_base`: URL of CesiumJS's Build/Cesium folder."""
    overlays = _OVERLAYS.format(url=json.dumps(overlays_url)) if overlays_url else ""
    base = cesium_base.rstrip("/")
    return _PAGE.format(
        title=html.escape(title),
        base=html.escape(base),
        base_json=json.dumps(base + "/"),
        tileset_json=json.dumps(tileset_url),
        overlays=overlays,
        globe="true" if globe else "false",
        colours=json.dumps(STATUS_CSS),
    )


def cesium_build() -> Path:
    """CesiumJS's Build/Cesium folder from the local npm install, or `UserError`."""
    if not (CESIUM_BUILD / "Cesium.js").is_file():
        raise UserError(
            f"CesiumJS is not installed ({CESIUM_BUILD} is missing): run "
            "`scripts/setup.sh --test`, or give --cesium-url with the URL of a CesiumJS "
            "Build/Cesium folder"
        )
    return CESIUM_BUILD
