"""The levels-of-detail index `lod/lod.json`: one typed record, one write/load pair.

```
lod/
  lod.json          LodIndex: the tile tree (format version inside)
  tiles/<id>.glb    one tile: glTF 2.0 binary, Y UP as glTF says (x_gltf, y_gltf,
                    z_gltf) = (x_site, z_site, -y_site), one JPEG base-colour texture
```
Tile ids spell the path from the root: ``r``, ``r0`` … ``r3``, ``r01`` …
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from fortezza.errors import UserError
from fortezza.io import atomic_write_json, read_json

FORMAT = "fortezza-lod"
VERSION = 1


@dataclass(frozen=True, kw_only=True)
class LodTile:
    id: str
    level: int
    """0 at the root."""
    box_site_m: tuple[tuple[float, float, float], tuple[float, float, float]]
    """Min and max corner of the tile's geometry, metres, site frame."""
    geometric_error_m: float
    """What drawing this tile instead of the full detail loses, metres: the larger of
    its surface's deviation from the full mesh (99th percentile) and its texel; 0 for
    leaves (the full mesh with the full-resolution texture)."""
    faces: int
    texture_px: tuple[int, int]
    """Width, height of its texture."""
    texel_m: float
    """Texel size on the surface, metres."""
    content: str
    """GLB path relative to `lod/`."""
    content_bytes: int
    children: tuple[str, ...]


@dataclass(frozen=True, kw_only=True)
class LodIndex:
    fingerprint: str
    """Of the inputs and options it was built from."""
    inputs_fingerprint: str
    """Of the inputs alone (the model files): whether it is still the model's."""
    source_faces: int
    """Faces of the full mesh (what the leaves hold together)."""
    source_texel_m: float
    """Texel size of the full atlas on the surface, metres."""
    tiles: tuple[LodTile, ...]
    """Root first, then breadth first."""
    warnings: tuple[str, ...] = ()

    @property
    def root(self) -> LodTile:
        return self.tiles[0]

    def by_id(self) -> dict[str, LodTile]:
        return {t.id: t for t in self.tiles}

    def leaves(self) -> list[LodTile]:
        return [t for t in self.tiles if not t.children]


def write_lod_index(path: Path, index: LodIndex) -> None:
    body = {"format": FORMAT, "version": VERSION, **asdict(index)}
    atomic_write_json(path, body)


def load_lod_index(path: Path) -> LodIndex:
    """Read `lod/lod.json`; `UserError` when absent or of another format."""
    try:
        d = read_json(path)
    except FileNotFoundError:
        raise UserError(f"{path}: no levels of detail yet; run `fortezza build-lod`") from None
    if d.get("format") != FORMAT or d.get("version") != VERSION:
        raise UserError(f"{path}: not a {FORMAT} v{VERSION} file; run `fortezza build-lod --force`")
    try:
        return _index(d)
    except (KeyError, TypeError) as e:
        raise UserError(f"{path}: malformed ({e}); run `fortezza build-lod --force`") from None


def _index(d: dict) -> LodIndex:
    tiles = tuple(
        LodTile(
            **{
                **t,
                "box_site_m": tuple(map(tuple, t["box_site_m"])),
                "texture_px": tuple(t["texture_px"]),
                "children": tuple(t["children"]),
            }
        )
        for t in d["tiles"]
    )
    return LodIndex(
        fingerprint=d["fingerprint"],
        inputs_fingerprint=d["inputs_fingerprint"],
        source_faces=d["source_faces"],
        source_texel_m=d["source_texel_m"],
        tiles=tiles,
        warnings=tuple(d.get("warnings", ())),
    )
