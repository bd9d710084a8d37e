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
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from fortezza.errors import UserError
from fortezza.io import atomic_path, fingerprint, remove_stale_temporaries
from fortezza.progress import track
from fortezza.site import SiteFolder, writes_site
from publish.io import LodIndex, LodTile, load_lod_index, write_lod_index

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


class SourceTexture:
    """The textured mesh and its full atlas: colour at any point near the surface."""

    def __init__(self, obj_path: Path) -> None:
        import open3d as o3d
        import trimesh

        m = trimesh.load(obj_path, process=False, force="mesh")
        assert isinstance(m, trimesh.Trimesh)
        uv = getattr(m.visual, "uv", None)
        image = getattr(getattr(m.visual, "material", None), "image", None)
        if uv is None or len(uv) != len(m.vertices) or image is None:
            raise UserError(
                f"{obj_path}: the mesh has no texture coordinates or no texture image; "
                "levels of detail re-sample the texture and need both"
            )
        self.V = np.asarray(m.vertices, np.float64)
        self.F = np.asarray(m.faces, np.int64)
        self.uv = np.asarray(uv, np.float64)
        self.atlas = np.asarray(image.convert("RGB"))
        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(self.V, dtype=np.float32)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(self.F, dtype=np.uint32)),
        )

    @property
    def texel_m(self) -> float:
        """Texel size of the atlas on the surface: √(surface area / atlas area used)."""
        tri = self.V[self.F]
        a3 = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        h, w = self.atlas.shape[:2]
        t = self.uv[self.F] * [w, h]
        e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        a2 = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        return float(math.sqrt(a3.sum() / max(a2.sum(), 1e-12)))

    def colours(self, P: np.ndarray) -> np.ndarray:
        """(N, 3) uint8 atlas colours (bilinear) at the closest surface points to P."""
        import cv2

        q = self._scene.compute_closest_points(
            self._o3d.core.Tensor.from_numpy(np.ascontiguousarray(P, dtype=np.float32))
        )
        tri = q["primitive_ids"].numpy().astype(np.int64)
        bu, bv = q["primitive_uvs"].numpy().T.astype(np.float64)
        uvt = self.uv[self.F[tri]]
        uv = (1 - bu - bv)[:, None] * uvt[:, 0] + bu[:, None] * uvt[:, 1] + bv[:, None] * uvt[:, 2]
        h, w = self.atlas.shape[:2]
        n, row = len(P), 4096  # remap wants maps under 32767 on a side
        pad = -n % row
        mx = np.pad(uv[:, 0] * w - 0.5, (0, pad)).astype(np.float32).reshape(-1, row)
        my = np.pad((1 - uv[:, 1]) * h - 0.5, (0, pad)).astype(np.float32).reshape(-1, row)
        out = cv2.remap(self.atlas, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(-1, 3)[:n]


AXES = np.vstack([np.eye(3), -np.eye(3)])


def _planar_charts(
    V: np.ndarray, F: np.ndarray, texel_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Charts for re-sampling: faces grouped by the nearest of the six axes to their
    normal, split into connected pieces, each projected orthographically on the plane
    across its mean normal, in texels. Returns (uv_px (K, 2) per chart-local vertex,
    faces (F, 3) into them, chart id per face, mesh vertex per chart-local vertex).
    Faster than xatlas's own charting by far on 10⁵ faces; stretch ≤ 1/cos 55°."""
    from reconstruct.texture import _charts, _face_adjacency

    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    label = np.argmax(n @ AXES.T, axis=1)
    chart = _charts(label, _face_adjacency(F))
    n_ch = int(chart.max()) + 1
    mean_n = np.zeros((n_ch, 3))
    np.add.at(mean_n, chart, n)
    mean_n /= np.maximum(np.linalg.norm(mean_n, axis=1, keepdims=True), 1e-12)
    # an in-plane basis per chart: e1 ⟂ normal, e2 = normal × e1
    helper = np.where(np.abs(mean_n[:, [2]]) < 0.9, [[0.0, 0, 1]], [[1.0, 0, 0]])
    e1 = np.cross(helper, mean_n)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(mean_n, e1)
    key = chart[np.repeat(np.arange(len(F)), 3)].astype(np.int64) * len(V) + F.ravel()
    uniq, inv = np.unique(key, return_inverse=True)
    cv_chart, cv_vertex = uniq // len(V), uniq % len(V)
    P = V[cv_vertex]
    uv_px = np.column_stack([(P * e1[cv_chart]).sum(1), (P * e2[cv_chart]).sum(1)]) / texel_m
    return uv_px, inv.reshape(-1, 3), chart, cv_vertex


def bake(
    V: np.ndarray, F: np.ndarray, src: SourceTexture, texel_m: float, cfg: LodConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Parametrise (V, F) and re-sample its texture from `src` at `texel_m`.
    Returns (V', F', UV (OBJ convention, v up), image (H, W, 3), texel_m used)."""
    import cv2
    import xatlas

    tri = V[F]
    area = (
        0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    )
    need = math.sqrt(area / 0.55) / texel_m  # xatlas packs ~55-70 % full
    if need > cfg.max_texture_px:
        texel_m *= need / cfg.max_texture_px
    uv_px, faces_c, chart, cv_vertex = _planar_charts(V, F, texel_m)
    atlas = xatlas.Atlas()
    atlas.add_uv_mesh(
        uv_px.astype(np.float32), faces_c.astype(np.uint32), chart.astype(np.uint32).reshape(-1, 1)
    )
    po = xatlas.PackOptions()
    po.padding = cfg.padding_px
    po.texels_per_unit = 1.0  # the charts are already in texels
    po.bilinear = True
    po.rotate_charts = False
    atlas.generate(pack_options=po)
    vmap, idx, uv = atlas[0]
    vmap = cv_vertex[vmap]
    W, H = max(atlas.width, 1), max(atlas.height, 1)
    px = uv * [W, H]  # continuous pixel coordinates, (0, 0) the top-left corner
    # which triangle covers each texel: ids drawn as 24-bit colours
    ids = np.zeros((H, W, 3), np.uint8)
    corners = np.round(px[idx] * 16).astype(np.int32)  # 4 bits of sub-pixel
    code = np.arange(1, len(idx) + 1)
    for k in range(len(idx)):
        c = int(code[k])
        cv2.fillConvexPoly(ids, corners[k], (c & 255, (c >> 8) & 255, c >> 16), shift=4)
    t = (
        ids[..., 0].astype(np.int64)
        | ids[..., 1].astype(np.int64) << 8
        | ids[..., 2].astype(np.int64) << 16
    )
    ys, xs = np.nonzero(t)
    tk = t[ys, xs] - 1
    p = np.column_stack([xs + 0.5, ys + 0.5])
    a, b, c3 = px[idx[tk, 0]], px[idx[tk, 1]], px[idx[tk, 2]]
    m00, m01 = b[:, 0] - a[:, 0], c3[:, 0] - a[:, 0]
    m10, m11 = b[:, 1] - a[:, 1], c3[:, 1] - a[:, 1]
    det = m00 * m11 - m01 * m10
    det = np.where(np.abs(det) < 1e-12, 1e-12, det)
    dx, dy = p[:, 0] - a[:, 0], p[:, 1] - a[:, 1]
    l1 = np.clip((m11 * dx - m01 * dy) / det, 0, 1)
    l2 = np.clip((-m10 * dx + m00 * dy) / det, 0, 1)
    s = l1 + l2
    over = s > 1
    l1[over], l2[over] = l1[over] / s[over], l2[over] / s[over]
    V2 = V[vmap]
    X = (
        (1 - l1 - l2)[:, None] * V2[idx[tk, 0]]
        + l1[:, None] * V2[idx[tk, 1]]
        + l2[:, None] * V2[idx[tk, 2]]
    )
    img = np.zeros((H, W, 3), np.uint8)
    img[ys, xs] = src.colours(X)
    filled = t > 0
    for _ in range(cfg.padding_px + 1):  # bleed the charts into their padding
        grown = cv2.dilate(img, np.ones((3, 3), np.uint8))
        gm = cv2.dilate(filled.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        new = gm & ~filled
        img[new] = grown[new]
        filled = gm
    UV = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])
    return V2, idx.astype(np.int64), UV, img, texel_m


def tile_glb(V: np.ndarray, F: np.ndarray, UV: np.ndarray, image: np.ndarray) -> bytes:
    """A tile as glTF binary, Y up, with its texture as JPEG."""
    import trimesh

    from reconstruct.export import glb_replace_image

    mat = trimesh.visual.material.PBRMaterial(
        name="fortezza_tile",
        baseColorTexture=Image.fromarray(image[:1, :1]),  # replaced below
        metallicFactor=0.0,
        roughnessFactor=1.0,
        doubleSided=True,
    )
    mesh = trimesh.Trimesh(
        vertices=V @ Z_UP_TO_Y_UP.T,
        faces=F,
        visual=trimesh.visual.TextureVisuals(uv=UV, material=mat),
        process=False,
    )
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG", quality=JPEG_QUALITY)
    glb = mesh.export(file_type="glb")
    assert isinstance(glb, bytes)
    return glb_replace_image(glb, buf.getvalue(), "image/jpeg")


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
    src = SourceTexture(obj)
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
            Vt, Ft, UV, img, texel = bake(n.V, n.F, src, n.texel_m, cfg)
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
