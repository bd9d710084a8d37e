"""OGC 3D Tiles 1.1 from the levels of detail (`publish.lod`), placed on the globe.

```
OUT/
  tileset.json        3D Tiles 1.1; the root's transform is the site frame (ENU at
                      site.origin) → ECEF, so every tile's box is in site metres
  tiles/<id>.glb      the LOD tiles as they are in lod/ (glTF, Y up, as 3D Tiles wants)
  overlays.geojson    cracks, marker pairs and sensors (RFC 7946: lon, lat, ellipsoidal
                      height) with their status: the separate layer (written by
                      `viewer.geolayer`, named in tileset.json's extras)
  .fortezza-export    marks the folder as ours (a re-export replaces it)
```
Refinement is REPLACE: a parent's tile is drawn until the camera is close enough for
its children (geometricError, metres: `publish.io.LodTile`).
"""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fortezza.config import GeodeticOrigin
from fortezza.errors import UserError
from fortezza.io import atomic_path, dumps_json
from publish.folders import MARK, check_free_space, check_out_folder
from publish.georef import T_ecef_site
from publish.io import LodIndex, LodTile

logger = logging.getLogger(__name__)

OVERLAYS = "overlays.geojson"
MIN_HALF_EXTENT_M = 0.01
"""A flat tile's box keeps this half thickness (a zero axis is a degenerate box)."""


@dataclass(frozen=True, kw_only=True)
class TilesResult:
    out: Path
    tiles: int
    bytes: int


def _box(t: LodTile) -> list[float]:
    lo, hi = np.asarray(t.box_site_m[0]), np.asarray(t.box_site_m[1])
    c, h = (lo + hi) / 2, np.maximum((hi - lo) / 2, MIN_HALF_EXTENT_M)
    return [float(v) for v in (*c, h[0], 0, 0, 0, h[1], 0, 0, 0, h[2])]


def tileset_json(
    index: LodIndex, origin: GeodeticOrigin, *, extras: dict[str, Any]
) -> dict[str, Any]:
    """The tileset as a dict (3D Tiles 1.1)."""
    tiles = index.by_id()

    def node(t: LodTile) -> dict[str, Any]:
        d: dict[str, Any] = {
            "boundingVolume": {"box": _box(t)},
            "geometricError": t.geometric_error_m,
            "content": {"uri": t.content},
        }
        if t.children:
            d["children"] = [node(tiles[c]) for c in t.children]
        return d

    root = node(index.root)
    root["transform"] = [float(v) for v in T_ecef_site(origin).T.ravel()]  # column-major
    root["refine"] = "REPLACE"
    diag = float(np.linalg.norm(np.subtract(index.root.box_site_m[1], index.root.box_site_m[0])))
    return {
        "asset": {"version": "1.1", "generator": "Fortezza"},
        "geometricError": max(diag, 2 * index.root.geometric_error_m),
        "root": root,
        "extras": extras,
    }


def write_tiles(
    out: Path,
    lod_dir: Path,
    index: LodIndex,
    origin: GeodeticOrigin,
    *,
    overlays: dict[str, Any] | None = None,
    site_name: str = "",
) -> TilesResult:
    """Write the tileset folder `out` (replaced as a whole, or untouched on error)."""
    out = Path(out)
    check_out_folder(out)
    total = sum(t.content_bytes for t in index.tiles)
    check_free_space(out, total + 10**6)
    extras: dict[str, Any] = {"fortezza": {"site": site_name, "origin": origin}}
    if overlays is not None:
        extras["fortezza"]["overlays"] = OVERLAYS
    ts = tileset_json(index, origin, extras=extras)
    with atomic_path(out) as tmp:
        (tmp / "tiles").mkdir(parents=True)
        for t in index.tiles:
            src = lod_dir / t.content
            if not src.is_file():
                raise UserError(f"{src}: missing; run `fortezza build-lod --force`")
            shutil.copyfile(src, tmp / t.content)
        (tmp / "tileset.json").write_text(dumps_json(ts), encoding="utf-8")
        if overlays is not None:
            (tmp / OVERLAYS).write_text(dumps_json(overlays), encoding="utf-8")
        (tmp / MARK).write_text("written by `fortezza export-tiles`\n", encoding="utf-8")
    logger.info("3D Tiles: %d tiles, %.1f MB, written to %s", len(index.tiles), total / 1e6, out)
    return TilesResult(out=out, tiles=len(index.tiles), bytes=total)
