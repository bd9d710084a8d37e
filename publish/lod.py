"""`fortezza build-lod SITE`: levels of detail of the model, stored in `lod/`.

From the full mesh (`model/mesh_full.ply`) and the full texture (`model/mesh.obj` +
`texture.png`, the lossless atlas), a tree of tiles:

- **split**: a quadtree over the structure: a tile with more than `max_tile_faces`
  faces of the full mesh is cut in four at the middle of its two longest sides (by
  face centroid), until every leaf holds at most that many;
- **leaves** are the full mesh itself, cut; each **parent** is its four children
  together, decimated (quadric) back to `max_tile_faces`;
- **texture**: every tile is parametrised afresh (xatlas) and its texture re-sampled
  from the full atlas through the closest point of the textured mesh, at the full
  atlas's texel size on the leaves and twice the children's texel on each parent;
- **geometric error** per tile (metres): the larger of its surface's deviation from
  the full mesh below it (99th percentile over its vertices) and its texel size; 0
  on the leaves.

The tiles are glTF 2.0 binaries Y up (`publish.io`), ready as OGC 3D Tiles content.
Sibling tiles are decimated apart, so their borders may not meet exactly on the
coarse levels (gaps of about the parent's geometric error); the leaves meet exactly.
"""

from __future__ import annotations

import io
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from fortezza.errors import UserError
from fortezza.io import atomic_path, fingerprint, remove_stale_temporaries
from fortezza.progress import track
from fortezza.site import SiteFolder, writes_site
from publish.io import LodIndex, LodTile, load_lod_index, write_lod_index
from reconstruct.resample import SourceTexture, bake

logger = logging.getLogger(__name__)

LOD_DIR = "lod"
JPEG_QUALITY = 90
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
"""(x, y, z)_gltf = this @ (x, y, z)_site."""


@dataclass(frozen=True, kw_only=True)
class LodConfig:
    max_tile_faces: int = 60_000
    """Faces per tile, every level (a leaf holds at most this many of the full mesh)."""
    max_texture_px: int = 4096
    """Largest side of a tile's texture; a tile that would need more gets a coarser
    texel, with a warning."""
    padding_px: int = 2
    """Texels around each chart (bilinear filtering and mip-mapping read them)."""


@dataclass(frozen=True, kw_only=True)
class LodResult:
    report: Path
    index: LodIndex
    folder: Path
    skipped: bool = False


@dataclass
class _Node:
    id: str
    level: int
    faces_full: np.ndarray
    """Indices into the full mesh's faces (the whole subtree)."""
    children: list[_Node] = field(default_factory=list)
    V: np.ndarray | None = None
    F: np.ndarray | None = None
    texel_m: float = 0.0


def tile_glb(V: np.ndarray, F: np.ndarray, UV: np.ndarray, image: np.ndarray) -> bytes:
    """A tile as glTF binary, Y up, with its texture as JPEG."""
    from reconstruct.export import textured_glb

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG", quality=JPEG_QUALITY)
    return textured_glb(V @ Z_UP_TO_Y_UP.T, F, UV, image, buf.getvalue(), material="fortezza_tile")


def _split(node: _Node, centroids: np.ndarray, cfg: LodConfig) -> None:
    if len(node.faces_full) <= cfg.max_tile_faces:
        return
    c = centroids[node.faces_full]
    lo, hi = c.min(0), c.max(0)
    a, b = np.argsort(hi - lo)[::-1][:2]
    mid = (lo + hi) / 2
    quad = (c[:, a] > mid[a]).astype(int) * 2 + (c[:, b] > mid[b]).astype(int)
    for q in range(4):
        sel = node.faces_full[quad == q]
        if len(sel):
            node.children.append(_Node(id=f"{node.id}{q}", level=node.level + 1, faces_full=sel))
    if len(node.children) == 1:  # all centroids on one side (degenerate): stop here
        node.children = []
        logger.warning("tile %s: cannot be split further (%d faces)", node.id, len(node.faces_full))
        return
    for ch in node.children:
        _split(ch, centroids, cfg)


def _post_order(node: _Node) -> list[_Node]:
    return [n for ch in node.children for n in _post_order(ch)] + [node]


def _deviation_m(V: np.ndarray, F: np.ndarray, P: np.ndarray) -> float:
    """99th percentile distance from points P to the mesh (V, F), metres."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(V, dtype=np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(F, dtype=np.uint32)),
    )
    d = scene.compute_distance(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(P, dtype=np.float32))
    ).numpy()
    return float(np.percentile(d, 99)) if len(d) else 0.0


def _estimate_bytes(n_faces: int, texture_png: Path) -> int:
    # a leaf face: ~1.5 vertices × 20 B + 12 B; parents add a third; JPEG ≈ the PNG
    return int(n_faces * 42 * 4 / 3 + texture_png.stat().st_size * 1.5)


MODEL_FILES = ("mesh_full.ply", "mesh.obj", "texture.png")


def model_fingerprint(site: SiteFolder) -> str:
    """Of the model files the tiles are made from (names, sizes, times; not where the
    site folder is, so a moved site keeps its tiles)."""
    stats = {}
    for n in MODEL_FILES:
        st = (site.model_dir / n).stat()
        stats[n] = [st.st_size, st.st_mtime_ns]
    return fingerprint(options=stats)


def _current(folder: Path) -> LodIndex | None:
    try:
        return load_lod_index(folder / "lod.json")
    except UserError:
        return None


@writes_site("build_lod")
def run(
    site: SiteFolder,
    *,
    config: LodConfig | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> LodResult:
    """Build `lod/` from the full mesh and the full texture. Skipped when built from
    the same model files and `config`; with `config=None`, when built from the same
    model files with any options (what `export-tiles` wants: the tiles there are)."""
    from publish.folders import check_free_space
    from reconstruct.export import read_ply
    from reconstruct.mesh import decimate

    cfg = config or LodConfig()
    folder = site.root / LOD_DIR
    full, obj = site.model_dir / "mesh_full.ply", site.model_dir / "mesh.obj"
    for p in (site.model_dir / n for n in MODEL_FILES):
        if not p.is_file():
            raise UserError(f"{p}: missing; run `fortezza reconstruct {site.root}` first")
    remove_stale_temporaries(folder)  # what a killed run left (we hold the site lock)
    inputs = [full, obj, site.model_dir / "texture.png"]
    fp_in = model_fingerprint(site)
    fp = fingerprint(files=inputs, options={"cfg": cfg, "model": fp_in})
    old = _current(folder)
    if (
        not force
        and old is not None
        and (old.fingerprint == fp or (config is None and old.inputs_fingerprint == fp_in))
    ):
        logger.info("%s: up to date", folder)
        return LodResult(
            report=site.report_path("build_lod"), index=old, folder=folder, skipped=True
        )
    V, F, _ = read_ply(full)
    check_free_space(folder, _estimate_bytes(len(F), site.model_dir / "texture.png"))
    src = SourceTexture.from_obj(obj, needed_by="levels of detail re-sample the texture")
    texel0 = src.texel_m
    centroids = V[F].mean(axis=1)
    root = _Node(id="r", level=0, faces_full=np.arange(len(F)))
    _split(root, centroids, cfg)
    nodes = _post_order(root)
    tiles: dict[str, LodTile] = {}
    warnings: list[str] = []
    with atomic_path(folder) as tmp:
        (tmp / "tiles").mkdir(parents=True)
        for n in track(nodes, "levels of detail", show=show_progress):
            if not n.children:
                used, inv = np.unique(F[n.faces_full], return_inverse=True)
                n.V, n.F, n.texel_m = V[used], inv.reshape(-1, 3), texel0
                err = 0.0
            else:
                parts = [(ch.V, ch.F) for ch in n.children if ch.V is not None and ch.F is not None]
                offs = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
                Vc = np.concatenate([v for v, _ in parts])
                Fc = np.concatenate([f + o for (_, f), o in zip(parts, offs, strict=True)])
                n.V, n.F, _ = decimate(Vc, Fc, np.zeros((len(Vc), 3), np.uint8), cfg.max_tile_faces)
                n.texel_m = 2 * max(ch.texel_m for ch in n.children)
                sub = n.faces_full[:: max(1, len(n.faces_full) // 20000)]
                err = _deviation_m(n.V, n.F, centroids[sub])
            assert n.V is not None and n.F is not None
            Vt, Ft, UV, img, texel = bake(
                n.V, n.F, src, n.texel_m,
                max_texture_px=cfg.max_texture_px, padding_px=cfg.padding_px,
            )  # fmt: skip
            if texel > n.texel_m * 1.001:
                w = (
                    f"tile {n.id}: texture capped at {cfg.max_texture_px} px, texel "
                    f"{texel * 1000:.2f} mm instead of {n.texel_m * 1000:.2f} mm"
                )
                logger.warning(w)
                warnings.append(w)
            glb = tile_glb(Vt, Ft, UV, img)
            rel = f"tiles/{n.id}.glb"
            (tmp / rel).write_bytes(glb)
            tiles[n.id] = LodTile(
                id=n.id,
                level=n.level,
                box_site_m=(tuple(map(float, n.V.min(0))), tuple(map(float, n.V.max(0)))),  # type: ignore[arg-type]
                geometric_error_m=0.0 if not n.children else max(err, texel),
                faces=len(Ft),
                texture_px=(img.shape[1], img.shape[0]),
                texel_m=texel,
                content=rel,
                content_bytes=len(glb),
                children=tuple(ch.id for ch in n.children),
            )
            for ch in n.children:  # children's arrays are no longer needed
                ch.V = ch.F = None
        order, queue = [], ["r"]
        while queue:
            t = tiles[queue.pop(0)]
            order.append(t)
            queue += list(t.children)
        index = LodIndex(
            fingerprint=fp,
            inputs_fingerprint=fp_in,
            source_faces=len(F),
            source_texel_m=texel0,
            tiles=tuple(order),
            warnings=tuple(warnings),
        )
        write_lod_index(tmp / "lod.json", index)
    levels = max(t.level for t in index.tiles) + 1
    report = site.write_report(
        "build_lod",
        {
            "tiles": len(index.tiles),
            "levels": levels,
            "source_faces": len(F),
            "source_texel_mm": texel0 * 1000,
            "max_tile_faces": cfg.max_tile_faces,
            "bytes": sum(t.content_bytes for t in index.tiles),
            "root_geometric_error_m": index.root.geometric_error_m,
            "warnings": warnings,
        },
    )
    logger.info(
        "levels of detail: %d tiles in %d levels, %.1f MB, leaves at %.2f mm texel",
        len(index.tiles),
        levels,
        sum(t.content_bytes for t in index.tiles) / 1e6,
        texel0 * 1000,
    )
    return LodResult(report=report, index=index, folder=folder)
