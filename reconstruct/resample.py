"""Re-sampling a texture onto another mesh of the same surface.

A textured mesh (`SourceTexture`: vertices, UVs, atlas) gives a colour at any point
near its surface; `bake` parametrises a new mesh of that surface (planar charts packed
by xatlas) and fills its atlas from the source through the closest surface point.
Used by the levels of detail (`publish.lod`: every tile re-sampled from the full atlas)
and by `fortezza import-model` (the web mesh decimated from an imported textured mesh).
Frames: whatever frame the two meshes share (metres).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fortezza.errors import UserError


class SourceTexture:
    """A textured mesh and its full atlas: colour at any point near the surface."""

    def __init__(self, V: np.ndarray, F: np.ndarray, uv: np.ndarray, atlas: np.ndarray) -> None:
        """V (N, 3), F (M, 3), uv (N, 2) OBJ convention (v up), atlas (H, W, 3) uint8."""
        import open3d as o3d

        self.V = np.asarray(V, np.float64)
        self.F = np.asarray(F, np.int64)
        self.uv = np.asarray(uv, np.float64)
        self.atlas = np.ascontiguousarray(atlas[..., :3], dtype=np.uint8)
        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(self.V, dtype=np.float32)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(self.F, dtype=np.uint32)),
        )

    @classmethod
    def from_obj(cls, obj_path: Path, *, needed_by: str) -> SourceTexture:
        """The textured OBJ (+ its MTL and image) at `obj_path`; `needed_by` completes
        the message when it has no texture ("levels of detail re-sample the texture")."""
        import trimesh

        m = trimesh.load(obj_path, process=False, force="mesh")
        assert isinstance(m, trimesh.Trimesh)
        uv = getattr(m.visual, "uv", None)
        image = getattr(getattr(m.visual, "material", None), "image", None)
        if uv is None or len(uv) != len(m.vertices) or image is None:
            raise UserError(
                f"{obj_path}: the mesh has no texture coordinates or no texture image; "
                f"{needed_by} and need both"
            )
        return cls(m.vertices, m.faces, uv, np.asarray(image.convert("RGB")))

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
    V: np.ndarray,
    F: np.ndarray,
    src: SourceTexture,
    texel_m: float,
    *,
    max_texture_px: int,
    padding_px: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Parametrise (V, F) and re-sample its texture from `src` at `texel_m`, coarser
    when the atlas would exceed `max_texture_px` on a side (the caller compares the
    texel returned), with `padding_px` texels around each chart.
    Returns (V', F', UV (OBJ convention, v up), image (H, W, 3), texel_m used)."""
    import cv2
    import xatlas

    tri = V[F]
    area = (
        0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    )
    need = math.sqrt(area / 0.55) / texel_m  # xatlas packs ~55-70 % full
    if need > max_texture_px:
        texel_m *= need / max_texture_px
    uv_px, faces_c, chart, cv_vertex = _planar_charts(V, F, texel_m)
    atlas = xatlas.Atlas()
    atlas.add_uv_mesh(
        uv_px.astype(np.float32), faces_c.astype(np.uint32), chart.astype(np.uint32).reshape(-1, 1)
    )
    po = xatlas.PackOptions()
    po.padding = padding_px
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
    for _ in range(padding_px + 1):  # bleed the charts into their padding
        grown = cv2.dilate(img, np.ones((3, 3), np.uint8))
        gm = cv2.dilate(filled.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        new = gm & ~filled
        img[new] = grown[new]
        filled = gm
    UV = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])
    return V2, idx.astype(np.int64), UV, img, texel_m
