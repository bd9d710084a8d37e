"""Step 6: texture atlas baked from the photos.

Frames: mesh in the site frame (metres); photos are the working images
(OpenCV pixels), projected with their SfM cameras (distortion included, so no
undistorted copies are needed).

1. **View selection per face**: a photo is a candidate when the face is in its
   frame, faces it, and a ray cast from the camera centre reaches the face
   first (open3d RaycastingScene); its quality is the face's projected area in
   pixels (resolution on the surface and viewing angle at once).
2. **Smoothness**: labels are relaxed by iterated conditional modes: each face
   takes, among its 4 best photos, the one minimising
   ``(1 - q / q_best) + smoothness · (neighbours with another photo)``,
   so charts are large and seams few.
3. **Charts** are the connected same-photo patches; their UVs are the faces'
   projections into that photo, so texels come from the photo at its own
   resolution, never re-sampled twice.
4. **Packing** of these charts into one atlas by xatlas (`add_uv_mesh`); letting
   xatlas cut the charts itself is slower and resamples (bench/reconstruct.py).
5. **Seam levelling**: one colour gain per chart and channel, least squares on
   the colour differences of the two photos at vertices shared by neighbouring
   charts (regularised towards 1).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pycolmap
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import lsqr

from fortezza.progress import track
from reconstruct.render import mesh_scene
from reconstruct.sfm import image_camera

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class TextureConfig:
    """View selection, packing and atlas size."""

    max_atlas_px: int = 8192
    """Largest side of the atlas; charts are scaled down uniformly to fit."""
    min_cos: float = 0.15
    """Faces seen more obliquely than acos(min_cos) from a photo don't take it."""
    smoothness: float = 0.5
    """Weight of the label-change penalty against the quality term (ICM)."""
    icm_iterations: int = 6
    max_colour_dev: float = 60.0
    """RGB distance from the candidates' median colour beyond which a photo is
    taken to see an occluder at that face (it is then avoided)."""
    padding_px: int = 2
    """Gutter between charts in the atlas, texels."""
    level_seams: bool = True
    """Per-chart colour gains to hide exposure differences between photos."""


@dataclass(frozen=True, kw_only=True)
class TexturedMesh:
    vertices: np.ndarray
    """(V', 3) site frame; vertices are split along chart borders."""
    faces: np.ndarray
    uv: np.ndarray
    """(V', 2) OBJ/trimesh convention (v up)."""
    atlas: np.ndarray
    """(H, W, 3) RGB uint8."""
    n_charts: int
    textured_fraction: float
    """Share of the surface area that some photo sees."""


@dataclass(frozen=True, kw_only=True)
class View:
    name: str
    camera: pycolmap.Camera
    """At the working image size."""
    T_cam_site: np.ndarray
    image: np.ndarray
    """(H, W, 3) RGB."""

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) OpenCV pixels and (N,) depth of site points `X`."""
        Xc = X @ self.T_cam_site[:3, :3].T + self.T_cam_site[:3, 3]
        z = Xc[:, 2]
        safe = np.where(z > 1e-9, z, 1e-9)
        px = self.camera.img_from_cam(np.column_stack([Xc[:, :2] / safe[:, None], np.ones(len(z))]))
        return np.asarray(px) - 0.5, z

    @property
    def centre(self) -> np.ndarray:
        R, t = self.T_cam_site[:3, :3], self.T_cam_site[:3, 3]
        return -R.T @ t


def load_views(rec: pycolmap.Reconstruction, image_dir: Path) -> list[View]:
    views = []
    for i in sorted(rec.reg_image_ids()):
        img = rec.image(i)
        rgb = cv2.imread(str(image_dir / img.name), cv2.IMREAD_COLOR)
        if rgb is None:
            continue
        cam = pycolmap.Camera(image_camera(img).todict())
        cam.rescale(rgb.shape[1], rgb.shape[0])
        T = np.eye(4)
        T[:3] = img.cam_from_world().matrix()
        views.append(View(name=img.name, camera=cam, T_cam_site=T, image=rgb[..., ::-1].copy()))
    return views


def _face_adjacency(F: np.ndarray) -> np.ndarray:
    """(E, 2) pairs of faces sharing an edge."""
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    fid = np.tile(np.arange(len(F)), 3)
    key = e[:, 0].astype(np.int64) * (F.max() + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    k, f = key[order], fid[order]
    same = k[1:] == k[:-1]
    return np.column_stack([f[:-1][same], f[1:][same]])


def select_views(
    V: np.ndarray, F: np.ndarray, views: list[View], cfg: TextureConfig, *, show_progress: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Top-4 candidate photos per face: (F, 4) view index (-1 none), (F, 4) quality."""
    import open3d as o3d

    scene = mesh_scene(V, F)
    tri = V[F]
    cen = tri.mean(1)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    K = 4
    best_v = np.full((len(F), K), -1, np.int32)
    best_q = np.zeros((len(F), K), np.float32)
    for k, view in enumerate(track(views, "texture: visibility", show=show_progress)):
        d = cen - view.centre
        dist = np.linalg.norm(d, axis=1)
        cos = -(d * n).sum(1) / np.maximum(dist, 1e-12)
        px, z = view.project(cen)
        h, w = view.image.shape[:2]
        cand = (cos > cfg.min_cos) & (z > 0) & (px[:, 0] >= 1) & (px[:, 1] >= 1)
        cand &= (px[:, 0] < w - 2) & (px[:, 1] < h - 2)
        idx = np.nonzero(cand)[0]
        if len(idx) == 0:
            continue
        rays = np.column_stack(
            [np.broadcast_to(view.centre, (len(idx), 3)), d[idx] / dist[idx, None]]
        ).astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        t_hit = hit["t_hit"].numpy()
        prim = hit["primitive_ids"].numpy()
        vis = (prim == idx) | (np.abs(t_hit - dist[idx]) < 1e-4 * dist[idx] + 1e-4)
        idx = idx[vis]
        p3 = [view.project(tri[idx, j])[0] for j in range(3)]
        area = 0.5 * np.abs(
            (p3[1][:, 0] - p3[0][:, 0]) * (p3[2][:, 1] - p3[0][:, 1])
            - (p3[2][:, 0] - p3[0][:, 0]) * (p3[1][:, 1] - p3[0][:, 1])
        )
        # insert into the per-face top-K lists
        q = area.astype(np.float32)
        slot = np.argmin(best_q[idx], axis=1)
        better = q > best_q[idx, slot]
        best_q[idx[better], slot[better]] = q[better]
        best_v[idx[better], slot[better]] = k
    order = np.argsort(-best_q, axis=1)
    best_v = np.take_along_axis(best_v, order, 1)
    best_q = np.take_along_axis(best_q, order, 1)
    # photo-consistency: a candidate whose colour at the face differs much from the
    # median of the candidates sees an occluder the mesh lacks (tree, person)
    col = np.full((len(F), K, 3), np.nan)
    for k, view in enumerate(views):
        sel = best_v == k
        if sel.any():
            col[sel] = _sample(view.image, view.project(cen[np.nonzero(sel)[0]])[0])
    n_c = (best_v >= 0).sum(1)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(col, axis=1)
        dev = np.linalg.norm(col - med[:, None], axis=2)
    outlier = (n_c[:, None] >= 3) & (dev > cfg.max_colour_dev)
    best_q[outlier] *= 0.05
    return best_v, best_q


def smooth_labels(
    cand_v: np.ndarray, cand_q: np.ndarray, adj: np.ndarray, cfg: TextureConfig
) -> np.ndarray:
    """ICM over the face graph; returns (F,) view index per face (-1 unseen)."""
    qn = cand_q / np.maximum(cand_q[:, :1], 1e-12)
    data = np.where(cand_v >= 0, 1.0 - qn, np.inf)
    label = cand_v[:, 0].copy()
    a, b = np.concatenate([adj[:, 0], adj[:, 1]]), np.concatenate([adj[:, 1], adj[:, 0]])
    for _ in range(cfg.icm_iterations):
        cost = data.copy()
        for s in range(cand_v.shape[1]):
            diff = (cand_v[a, s] != label[b]).astype(np.float64)
            pen = np.bincount(a, weights=diff, minlength=len(label))
            cost[:, s] += cfg.smoothness * pen
        new = np.take_along_axis(cand_v, np.argmin(cost, 1)[:, None], 1)[:, 0]
        changed = int((new != label).sum())
        label = new
        if changed == 0:
            break
    return label


def _charts(label: np.ndarray, adj: np.ndarray) -> np.ndarray:
    same = label[adj[:, 0]] == label[adj[:, 1]]
    e = adj[same]
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(label), len(label)))
    return connected_components(g, directed=False)[1]


def _sample(img: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Bilinear colours (N, 3) at OpenCV pixels (N, 2)."""
    h, w = img.shape[:2]
    x = np.clip(px[:, 0], 0, w - 1.001)
    y = np.clip(px[:, 1], 0, h - 1.001)
    x0, y0 = x.astype(np.int64), y.astype(np.int64)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    im = img.astype(np.float64)
    return (
        im[y0, x0] * (1 - fx) * (1 - fy)
        + im[y0, x0 + 1] * fx * (1 - fy)
        + im[y0 + 1, x0] * (1 - fx) * fy
        + im[y0 + 1, x0 + 1] * fx * fy
    )


def level_gains(
    F: np.ndarray,
    adj: np.ndarray,
    label: np.ndarray,
    chart: np.ndarray,
    V: np.ndarray,
    views: list[View],
    n_charts: int,
) -> np.ndarray:
    """(n_charts, 3) multiplicative colour gains that hide seams between charts."""
    cross = adj[
        (chart[adj[:, 0]] != chart[adj[:, 1]]) & (label[adj[:, 0]] >= 0) & (label[adj[:, 1]] >= 0)
    ]
    if len(cross) == 0:
        return np.ones((n_charts, 3))
    fa, fb = cross[:, 0], cross[:, 1]
    # one shared vertex per adjacent pair (the first vertex of a that b also has)
    sv = np.array(
        [np.intersect1d(F[x], F[y])[0] for x, y in zip(fa[:20000], fb[:20000], strict=True)]
    )
    fa, fb = fa[: len(sv)], fb[: len(sv)]
    ca, cb = np.zeros((len(sv), 3)), np.zeros((len(sv), 3))
    for k, view in enumerate(views):
        for f_, out in ((fa, ca), (fb, cb)):
            sel = label[f_] == k
            if sel.any():
                out[sel] = _sample(view.image, view.project(V[sv[sel]])[0])
    ok = (ca.min(1) > 8) & (cb.min(1) > 8) & (ca.max(1) < 250) & (cb.max(1) < 250)
    ia, ib = chart[fa[ok]], chart[fb[ok]]
    diff = np.log(cb[ok]) - np.log(ca[ok])  # want log g_a - log g_b = diff
    m = len(diff)
    if m == 0:
        return np.ones((n_charts, 3))
    rows = np.concatenate([np.arange(m), np.arange(m), m + np.arange(n_charts)])
    cols = np.concatenate([ia, ib, np.arange(n_charts)])
    vals = np.concatenate([np.ones(m), -np.ones(m), np.full(n_charts, 1.0)])
    A = coo_matrix((vals, (rows, cols)), shape=(m + n_charts, n_charts)).tocsr()
    g = np.ones((n_charts, 3))
    for c in range(3):
        rhs = np.concatenate([diff[:, c], np.zeros(n_charts)])
        x = lsqr(A, rhs, atol=1e-6, btol=1e-6)[0]
        g[:, c] = np.exp(np.clip(x - np.median(x), -0.7, 0.7))  # no global tint
    return g


def bake_texture(
    V: np.ndarray,
    F: np.ndarray,
    views: list[View],
    cfg: TextureConfig,
    *,
    show_progress: bool = True,
) -> TexturedMesh:
    """Select views, cut charts, pack them with xatlas, bake and level the atlas."""
    import xatlas

    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    adj = _face_adjacency(F)
    cand_v, cand_q = select_views(V, F, views, cfg, show_progress=show_progress)
    label = smooth_labels(cand_v, cand_q, adj, cfg)
    chart = _charts(label, adj)
    n_charts = int(chart.max()) + 1 if len(chart) else 0
    # chart-local vertices: one copy of a mesh vertex per chart that uses it
    key = chart[np.repeat(np.arange(len(F)), 3)].astype(np.int64) * len(V) + F.ravel()
    uniq, inv = np.unique(key, return_inverse=True)
    cv_chart = (uniq // len(V)).astype(np.int64)
    cv_vertex = (uniq % len(V)).astype(np.int64)
    chart_label = np.full(n_charts, -1)
    chart_label[chart] = label
    uv_px = np.zeros((len(uniq), 2))
    for k, view in enumerate(views):
        sel = chart_label[cv_chart] == k
        if sel.any():
            uv_px[sel] = view.project(V[cv_vertex[sel]])[0]
    unseen = chart_label[cv_chart] < 0
    uv_px[unseen] = 0.0
    faces_c = inv.reshape(-1, 3).astype(np.uint32)
    # scale charts down uniformly when their total area exceeds the atlas budget
    tri = uv_px[faces_c]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    budget = 0.55 * cfg.max_atlas_px**2
    tpu = float(min(1.0, np.sqrt(budget / max(area, 1.0))))
    seen_faces = label >= 0
    atlas = xatlas.Atlas()
    atlas.add_uv_mesh(
        (uv_px[:, :] + 0.5).astype(np.float32),  # continuous pixel coordinates
        faces_c[seen_faces] if (~seen_faces).any() else faces_c,
        (chart[seen_faces] if (~seen_faces).any() else chart).astype(np.uint32).reshape(-1, 1),
    )
    po = xatlas.PackOptions()
    po.padding = cfg.padding_px
    po.texels_per_unit = tpu
    po.bilinear = True
    po.rotate_charts = False
    atlas.generate(pack_options=po)
    vmap, idx_out, uv_out = atlas[0]
    Wa, Ha = atlas.width, atlas.height
    if max(Wa, Ha) > cfg.max_atlas_px * 1.05:
        logger.warning("atlas %d×%d exceeds the %d px budget", Wa, Ha, cfg.max_atlas_px)
    gains = np.ones((n_charts, 3))
    if cfg.level_seams:
        gains = level_gains(F, adj, label, chart, V, views, n_charts)
    Hg = Ha + 4  # a grey strip at the bottom for faces no photo sees
    img = np.full((Hg, Wa, 3), 0, np.uint8)
    img[Ha:] = 128
    dst_px = uv_out * [Wa, Ha] - 0.5  # OpenCV pixels in the atlas
    src_px = uv_px[vmap]
    face_chart = chart[seen_faces] if (~seen_faces).any() else chart
    face_order = np.argsort(face_chart, kind="stable")
    bounds = np.searchsorted(face_chart[face_order], np.arange(n_charts + 1))
    for c in track(range(n_charts), "texture: baking charts", show=show_progress):
        fs = face_order[bounds[c] : bounds[c + 1]]
        if len(fs) == 0 or chart_label[c] < 0:
            continue
        view = views[chart_label[c]]
        vids = np.unique(idx_out[fs])
        s, d = src_px[vids], dst_px[vids]
        A = np.column_stack([s, np.ones(len(s))])
        M = np.linalg.lstsq(A, d, rcond=None)[0].T  # (2, 3): src → atlas
        x0, y0 = np.floor(d.min(0)).astype(int) - cfg.padding_px
        x1, y1 = np.ceil(d.max(0)).astype(int) + cfg.padding_px + 1
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, Wa), min(y1, Ha)
        if x1 <= x0 or y1 <= y0:
            continue
        Mt = M.copy()
        Mt[:, 2] -= [x0, y0]
        patch = cv2.warpAffine(
            view.image,
            Mt,
            (x1 - x0, y1 - y0),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        polys = np.round((dst_px[idx_out[fs]] - [x0, y0]) * 4).astype(np.int32)
        cv2.fillPoly(mask, list(polys), 255, shift=2)
        if cfg.padding_px > 0:
            mask = cv2.dilate(mask, np.ones((3, 3), np.uint8), iterations=cfg.padding_px)
        patch = np.clip(patch * gains[c], 0, 255).astype(np.uint8)
        region = img[y0:y1, x0:x1]
        region[mask > 0] = patch[mask > 0]
    # assemble the output mesh (unseen faces point at the grey strip)
    verts = [V[cv_vertex[vmap]]]
    uvs = [np.column_stack([uv_out[:, 0], 1.0 - uv_out[:, 1] * Ha / Hg])]
    faces = [idx_out.astype(np.int64)]
    if (~seen_faces).any():
        un = faces_c[~seen_faces].astype(np.int64)
        used, inv_u = np.unique(un, return_inverse=True)
        verts.append(V[cv_vertex[used]])
        uvs.append(np.tile([[0.5, 1.0 - (Ha + 2) / Hg]], (len(used), 1)))
        faces.append(inv_u.reshape(-1, 3) + len(verts[0]))
    tri3 = V[F]
    a3 = 0.5 * np.linalg.norm(np.cross(tri3[:, 1] - tri3[:, 0], tri3[:, 2] - tri3[:, 0]), axis=1)
    frac = float(a3[seen_faces].sum() / max(a3.sum(), 1e-12))
    logger.info(
        "texture: %d charts, atlas %d×%d, %.1f %% of the area seen", n_charts, Wa, Hg, 100 * frac
    )
    return TexturedMesh(
        vertices=np.concatenate(verts),
        faces=np.concatenate(faces),
        uv=np.concatenate(uvs),
        atlas=img,
        n_charts=n_charts,
        textured_fraction=frac,
    )
