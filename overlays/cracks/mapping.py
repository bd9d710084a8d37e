"""The façade crack map's geometry: survey photos → crack centre lines on the model.

1. *Per photo* (`segment_view`): the crack segmentation (`learned.segment_auto`) at
   ≤ `max_side_px`, the site's ArUco markers and their white cards excluded; its
   skeleton gives centre-line pixels, each with an approximate width in pixels, the
   darkness deficit ∑(1 − I/B) around it per pixel of centre line over the crack
   contrast (the area-deficit idea of `single.crack_width`, coarse: survey photos
   rarely resolve a crack).
2. *Projection* (`project_views`): each centre-line pixel's ray through the SfM camera
   (`model/sparse`, lens distortion included) is cast onto the model's mesh (open3d
   ray casting); a hit seen at grazing incidence is dropped. Its pixel footprint on
   the wall is ``range / f / sqrt(cos θ)`` (the square root of the footprint's area),
   which turns the width in pixels into millimetres.
3. *Merging* (`vote`): the hits are pooled on a voxel grid; a voxel is a crack when at
   least `min_views` photos see it as crack *and* at least `min_agreement` of the
   photos that see that spot unoccluded, facing them and fine enough (`coarse_ratio`),
   agree (their crack mask, dilated by `agree_px`, covers its projection). A leaf, a
   shadow edge or a glint is in one photo's mask, not in the others'. Centre-line
   pixels next to a depth edge of the model in their photo (sky, silhouettes) are not
   cast, and a voxel on a crease of the model (`on_crease`: a cordon's underside, a
   corner) is not a crack.
4. *Chaining* (`chain`): the crack voxels, linked within `link_m`, are trees (minimum
   spanning); each tree's longest path is a polyline, its branches are more; a
   polyline shorter than `min_length_m` goes, and so does a *straight* one (RMS
   distance to its own line under `straight_rms_m` over at least `straight_min_m`):
   mortar joints, a cordon's shadow line and the edges of the model are ruler-straight
   in 3D, a crack meanders.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import pycolmap
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra, minimum_spanning_tree
from scipy.spatial import cKDTree
from skimage.morphology import skeletonize

from fortezza.errors import UserError
from overlays.cracks.learned import segment_auto

logger = logging.getLogger(__name__)

SegmentMethod = Literal["auto", "learned", "classical"]


@dataclass(frozen=True, kw_only=True)
class CrackMapConfig:
    """Options of the façade crack map (`fortezza cracks map SITE`)."""

    method: SegmentMethod = "auto"
    """Segmentation: the learned model when shipped ("auto"), or the classical method."""
    max_side_px: int = 1400
    """Photos are segmented at most this large (longest side), pixels."""
    saturated_fraction: float = 0.05
    """A photo with more than this share of clipped pixels is skipped (a warning)."""
    marker_card: float = 0.45
    """The markers' white cards, excluded from the segmentation: the black square grown
    by this fraction of its side on every side."""
    min_cos: float = 0.2
    """Hits and votes at a steeper incidence than acos(min_cos) are not used."""
    min_views: int = 3
    """A crack point must be in the crack mask of at least this many photos ..."""
    min_agreement: float = 0.3
    """... and of at least this share of the photos that see it."""
    agree_px: float = 2.0
    """Tolerance of the agreement, pixels of the segmentation (mask dilation radius)."""
    coarse_ratio: float = 2.5
    """A photo whose pixel footprint at a point is coarser than this many times the
    finest that saw it crack there has no say on it unless it agrees (a 3 mm crack
    seen at 1.3 mm/px from 3 m is invisible at 7 mm/px from 10 m)."""
    edge_px: float = 4.0
    """Centre-line pixels within this distance (segmentation pixels) of a depth edge
    of the model in the photo (sky, a silhouette, a jump of more than 10 % in range) are
    not used: the edge's contrast is not a crack."""
    occlusion_m: float = 0.03
    """A point is hidden from a photo when the photo's ray hits the model this much
    before it, metres."""
    voxel_m: float = 0.01
    """Grid on which the photos' hits are pooled, metres."""
    link_m: float = 0.06
    """Crack voxels closer than this are chained, metres."""
    min_length_m: float = 0.20
    """Shortest polyline kept, metres."""
    straight_min_m: float = 0.4
    """Length from which the straightness test applies, metres ..."""
    straight_rms_m: float = 0.006
    """... and the RMS distance to its own line under which a polyline is taken for a
    joint, a shadow line or an edge of the model, metres."""
    max_tilt_deg: float = 45.0
    """The façade: faces within this angle of vertical (ground and roofs are left out,
    of the map and of its covered area)."""
    crease_m: float = 0.05
    """Probe distance of the crease test, metres: a point where the model's surface turns
    by more than `crease_deg` within this distance (a cordon's underside, a corner, the
    wall's foot or top) is not a crack: shadows and silhouettes line the creases."""
    crease_deg: float = 20.0
    shadow_m: float = 0.5
    """A stretch of line that runs parallel to a crease of the model (`crease_deg`) this
    close to it, on either side, is not a crack: the shadow under a cordon, the black
    crust under the coping, the damp line at the wall's foot follow the crease; a crack
    crosses it. 0 turns the test off. Metres."""
    parallel_deg: float = 30.0
    """A line is parallel to a crease when their directions are within this angle."""
    contrast: float = 0.85
    """Crack contrast 1 − floor/background assumed for the widths (the real-profile
    calibration's prior mean, overlays/cracks/model/profile_calibration.json)."""


@dataclass(frozen=True, kw_only=True)
class ViewCracks:
    """The crack centre lines of one photo."""

    name: str
    """Image name in the SfM model (relative to the epoch's photo folder)."""
    mask: np.ndarray
    """(h, w) bool, crack pixels at the segmentation's size."""
    scale: float
    """Segmentation pixels per photo pixel (≤ 1)."""
    centre_px: np.ndarray
    """(N, 2) float, centre-line pixels, OpenCV convention, photo pixels."""
    width_px: np.ndarray
    """(N,) float, approximate crack width at each, photo pixels."""


@dataclass(frozen=True, kw_only=True)
class PosedView:
    """A photo's SfM camera: COLMAP intrinsics at the photo's size and its pose."""

    name: str
    camera: pycolmap.Camera
    T_cam_site: np.ndarray
    """(4, 4) site → camera."""

    @property
    def centre(self) -> np.ndarray:
        R, t = self.T_cam_site[:3, :3], self.T_cam_site[:3, 3]
        return -R.T @ t

    @property
    def size(self) -> tuple[int, int]:
        return int(self.camera.width), int(self.camera.height)

    def rays(self, px: np.ndarray) -> np.ndarray:
        """(N, 3) unit directions, site frame, of OpenCV pixels `px` (N, 2)."""
        xy = np.asarray(self.camera.cam_from_img(np.asarray(px, float) + 0.5))
        d = np.column_stack([xy, np.ones(len(xy))]) @ self.T_cam_site[:3, :3]
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) OpenCV pixels and (N,) depth of site points `X` (N, 3)."""
        Xc = X @ self.T_cam_site[:3, :3].T + self.T_cam_site[:3, 3]
        z = Xc[:, 2]
        safe = np.where(z > 1e-9, z, 1e-9)
        uv = np.column_stack([Xc[:, :2] / safe[:, None], np.ones(len(z))])
        return np.asarray(self.camera.img_from_cam(uv)) - 0.5, z


class MeshRays:
    """Ray casting against the model (site frame, metres): open3d's BVH, built once."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.vertices = np.asarray(vertices, float)
        self.faces = np.asarray(faces, np.int64)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(self.vertices, dtype=np.float32)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(self.faces, dtype=np.uint32)),
        )
        V, Fc = self.vertices, self.faces
        n = np.cross(V[Fc[:, 1]] - V[Fc[:, 0]], V[Fc[:, 2]] - V[Fc[:, 0]])
        self._normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def face_normals(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) unit normal of the triangle nearest to each point (unoriented)."""
        q = self._o3d.core.Tensor.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
        ids = self.scene.compute_closest_points(q)["primitive_ids"].numpy().astype(np.int64)
        return self._normals[ids]

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) distance to the first hit (inf on a miss) and (N, 3) unit face normals."""
        if len(dirs) == 0:
            return np.zeros(0), np.zeros((0, 3))
        o = np.broadcast_to(np.asarray(origins, float), dirs.shape)
        rays = np.ascontiguousarray(np.hstack([o, dirs]), dtype=np.float32)
        ans = self.scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays))
        t = ans["t_hit"].numpy().astype(float)
        n = ans["primitive_normals"].numpy().astype(float)
        return t, n


# --- 1. per photo ----------------------------------------------------------------------


def marker_exclusion(image: np.ndarray, dictionary: str, card: float) -> np.ndarray:
    """(H, W) bool: the site's ArUco markers with their cards (never a crack)."""
    from reconstruct.detect import detect_markers

    out = np.zeros(image.shape[:2], np.uint8)
    for det in detect_markers(image, dictionary, refine="none"):
        c = np.asarray(det.corners_px, float)
        centre = c.mean(axis=0)
        grown = centre + (c - centre) * (1.0 + 2.0 * card)
        cv2.fillConvexPoly(out, np.round(grown).astype(np.int32), 1)
    return out.astype(bool)


def saturated_share(image: np.ndarray) -> float:
    """Share of the photo's pixels clipped in every channel (≥ 250 of 255)."""
    g = image if image.ndim == 2 else image.min(axis=2)
    return float(np.count_nonzero(g >= 250)) / g.size


def segment_view(
    name: str, image: np.ndarray, cfg: CrackMapConfig, *, dictionary: str | None
) -> ViewCracks:
    """Crack mask and centre-line pixels (with widths) of one photo (BGR uint8)."""
    h, w = image.shape[:2]
    s = min(1.0, cfg.max_side_px / max(h, w))
    small = image if s == 1.0 else cv2.resize(image, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    exclude = marker_exclusion(small, dictionary, cfg.marker_card) if dictionary else None
    seg = segment_auto(small, method=cfg.method, exclude=exclude)
    mask = seg.mask
    skel = skeletonize(mask)
    ys, xs = np.nonzero(skel)
    # Darkness deficit per pixel of centre line, in a 7×7 window around each.
    deficit = cv2.boxFilter((seg.darkness * cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8))).astype(
        np.float32), -1, (7, 7), normalize=False)  # fmt: skip
    count = cv2.boxFilter(skel.astype(np.float32), -1, (7, 7), normalize=False)
    width_small = deficit[ys, xs] / np.maximum(count[ys, xs], 1.0) / cfg.contrast
    centre = (np.column_stack([xs, ys]).astype(float) + 0.5) / s - 0.5
    return ViewCracks(name=name, mask=mask, scale=s, centre_px=centre, width_px=width_small / s)


# --- 2. projection ---------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Hits:
    """Centre-line pixels of every photo cast onto the model."""

    points: np.ndarray
    """(N, 3) metres, site frame."""
    normals: np.ndarray
    """(N, 3) unit normals of the model at the hits."""
    view: np.ndarray
    """(N,) int, index of the photo."""
    width_mm: np.ndarray
    """(N,) approximate crack width."""
    footprint_mm: np.ndarray
    """(N,) pixel footprint on the wall (range / f / sqrt(cos θ)), mm."""


def project_views(
    views: Sequence[ViewCracks], posed: Sequence[PosedView], mesh: MeshRays, cfg: CrackMapConfig
) -> Hits:
    """Cast every view's centre-line pixels onto the model (`posed[i]` is `views[i]`'s
    camera)."""
    out: list[tuple[np.ndarray, ...]] = []
    for i, (v, p) in enumerate(zip(views, posed, strict=True)):
        if len(v.centre_px) == 0:
            continue
        d = p.rays(v.centre_px)
        t, n = mesh.cast(p.centre, d)
        r = cfg.edge_px / v.scale
        edge = np.zeros(len(t), bool)
        for off in ((r, 0.0), (-r, 0.0), (0.0, r), (0.0, -r)):
            t2, _ = mesh.cast(p.centre, p.rays(v.centre_px + np.array(off)))
            with np.errstate(invalid="ignore"):
                edge |= ~np.isfinite(t2) | (np.abs(t2 - t) > 0.1 * t)
        cos = -np.einsum("ij,ij->i", d, n)
        steep = np.abs(n[:, 2]) <= np.sin(np.radians(cfg.max_tilt_deg))
        ok = np.isfinite(t) & (np.abs(cos) >= cfg.min_cos) & steep & ~edge
        n = np.where((cos < 0)[:, None], -n, n)  # normals towards the camera
        f = 0.5 * (float(p.camera.focal_length_x) + float(p.camera.focal_length_y))
        foot = 1000.0 * t / f / np.sqrt(np.abs(cos).clip(cfg.min_cos, 1.0))
        X = p.centre + d * t[:, None]
        out.append((X[ok], n[ok], np.full(int(ok.sum()), i), v.width_px[ok] * foot[ok], foot[ok]))
    if not out:
        z = np.zeros((0, 3))
        return Hits(points=z, normals=z, view=np.zeros(0, int), width_mm=np.zeros(0),
                    footprint_mm=np.zeros(0))  # fmt: skip
    cols = [np.concatenate([o[k] for o in out]) for k in range(5)]
    return Hits(points=cols[0], normals=cols[1], view=cols[2].astype(int), width_mm=cols[3],
                footprint_mm=cols[4])  # fmt: skip


# --- 3. merging ------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Voxels:
    """The hits pooled on the grid, with the photos' vote."""

    points: np.ndarray
    """(M, 3) mean hit per voxel, metres, site frame."""
    normals: np.ndarray
    """(M, 3) mean normal of the model at the voxel's hits (towards the photos)."""
    width_mm: np.ndarray
    """(M,) median width of the voxel's hits from its finest-footprint photo."""
    footprint_mm: np.ndarray
    """(M,) finest pixel footprint among the voxel's hits, mm."""
    n_agree: np.ndarray
    """(M,) photos whose crack mask covers the voxel."""
    n_seen: np.ndarray
    """(M,) photos that see the voxel (unoccluded, facing, in frame)."""
    crease: np.ndarray
    """(M,) bool, on a crease of the model (`on_crease`)."""


def pool(hits: Hits, voxel_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(points, normals, width_mm, footprint_mm) per occupied voxel."""
    key = np.floor(hits.points / voxel_m).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    m = int(inv.max()) + 1 if len(inv) else 0
    cnt = np.bincount(inv, minlength=m).astype(float)
    pts = np.column_stack([np.bincount(inv, hits.points[:, k], m) for k in range(3)]) / cnt[:, None]
    nrm = np.column_stack([np.bincount(inv, hits.normals[:, k], m) for k in range(3)]).astype(float)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    foot = np.full(m, np.inf)
    np.minimum.at(foot, inv, hits.footprint_mm)
    # The width from the finest photos at the voxel (within 1.5× its finest footprint).
    fine = hits.footprint_mm <= 1.5 * foot[inv]
    width = np.zeros(m)
    order = np.argsort(inv[fine], kind="stable")
    idx, w = inv[fine][order], hits.width_mm[fine][order]
    starts = np.searchsorted(idx, np.arange(m))
    ends = np.searchsorted(idx, np.arange(m), side="right")
    for j in range(m):
        width[j] = float(np.median(w[starts[j] : ends[j]]))
    return pts, nrm, width, foot


def vote(
    hits: Hits,
    views: Sequence[ViewCracks],
    posed: Sequence[PosedView],
    mesh: MeshRays,
    cfg: CrackMapConfig,
) -> Voxels:
    """Pool the hits and count, per voxel, the photos that see it and those that agree."""
    pts, nrm, width, foot = pool(hits, cfg.voxel_m)
    n_agree = np.zeros(len(pts), int)
    n_seen = np.zeros(len(pts), int)
    r = max(1, int(round(cfg.agree_px)))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    for v, p in zip(views, posed, strict=True):
        if len(pts) == 0:
            break
        px, z = p.project(pts)
        w, h = p.size
        inside = (
            (z > 0) & (px[:, 0] >= 0) & (px[:, 1] >= 0) & (px[:, 0] < w - 1) & (px[:, 1] < h - 1)
        )
        to = pts - p.centre
        dist = np.linalg.norm(to, axis=1)
        d = to / np.maximum(dist, 1e-12)[:, None]
        facing = -np.einsum("ij,ij->i", d, nrm) >= cfg.min_cos
        cand = np.nonzero(inside & facing)[0]
        if len(cand) == 0:
            continue
        t, _ = mesh.cast(p.centre, d[cand])
        seen = cand[t >= dist[cand] - cfg.occlusion_m]
        dil = cv2.dilate(v.mask.astype(np.uint8), disk).astype(bool)
        q = np.round((px[seen] + 0.5) * v.scale - 0.5).astype(int)
        q[:, 0] = q[:, 0].clip(0, dil.shape[1] - 1)
        q[:, 1] = q[:, 1].clip(0, dil.shape[0] - 1)
        agree = dil[q[:, 1], q[:, 0]]
        f = 0.5 * (float(p.camera.focal_length_x) + float(p.camera.focal_length_y))
        cos = (-np.einsum("ij,ij->i", d[seen], nrm[seen])).clip(cfg.min_cos, 1.0)
        foot_j = 1000.0 * dist[seen] / f / np.sqrt(cos)
        say = agree | (foot_j <= cfg.coarse_ratio * foot[seen])
        n_seen[seen[say]] += 1
        n_agree[seen[agree]] += 1
    return Voxels(points=pts, normals=nrm, width_mm=width, footprint_mm=foot, n_agree=n_agree, n_seen=n_seen,
                  crease=on_crease(pts, nrm, mesh, cfg))  # fmt: skip


def on_crease(
    points: np.ndarray, normals: np.ndarray, mesh: MeshRays, cfg: CrackMapConfig
) -> np.ndarray:
    """(N,) bool: the model's surface turns by more than `crease_deg` within `crease_m`
    of the point (probes at ±crease_m along the two tangent directions)."""
    if len(points) == 0:
        return np.zeros(0, bool)
    ref = np.where(np.abs(normals[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t1 = np.cross(normals, ref)
    t1 /= np.maximum(np.linalg.norm(t1, axis=1, keepdims=True), 1e-12)
    t2 = np.cross(normals, t1)
    n0 = mesh.face_normals(points)
    cos_max = np.cos(np.radians(cfg.crease_deg))
    bad = np.zeros(len(points), bool)
    for t in (t1, -t1, t2, -t2):
        n = mesh.face_normals(points + cfg.crease_m * t)
        bad |= np.abs(np.einsum("ij,ij->i", n, n0)) < cos_max
    return bad


def confirmed(vox: Voxels, cfg: CrackMapConfig) -> np.ndarray:
    """(M,) bool: the voxels the photos agree are crack, off the model's creases."""
    return (
        (vox.n_agree >= cfg.min_views)
        & (vox.n_agree >= cfg.min_agreement * np.maximum(vox.n_seen, 1))
        & ~vox.crease
    )


# --- 4. chaining -----------------------------------------------------------------------


def _tree_path(tree: csr_matrix, nodes: np.ndarray) -> np.ndarray:
    """Longest path (node indices) through the tree spanning `nodes` (two sweeps)."""
    sub = tree[nodes][:, nodes]
    d0 = dijkstra(sub, directed=False, indices=0)
    a = int(np.argmax(np.where(np.isfinite(d0), d0, -1)))
    da, pred = dijkstra(sub, directed=False, indices=a, return_predecessors=True)
    b = int(np.argmax(np.where(np.isfinite(da), da, -1)))
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    return nodes[np.array(path[::-1])]


def polyline_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def _extent(p: np.ndarray) -> float:
    return float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))


def straight_nodes(p: np.ndarray, cfg: CrackMapConfig) -> np.ndarray:
    """(N,) bool: the points of polyline `p` inside a stretch of at least
    `straight_min_m` that lies within `straight_rms_m` (RMS) of its own line."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    half = 0.5 * cfg.straight_min_m
    out = np.zeros(len(p), bool)
    if s[-1] < cfg.straight_min_m:
        return out
    lo = np.searchsorted(s, s - half, side="left")
    hi = np.searchsorted(s, s + half, side="right")
    for i in range(len(p)):
        a, b = lo[i], hi[i]
        if s[b - 1] - s[a] < 0.9 * cfg.straight_min_m:
            continue  # the window runs off an end
        c = p[a:b] - p[a:b].mean(axis=0)
        ev = np.linalg.eigvalsh(c.T @ c / len(c))
        if np.sqrt(max(ev[0] + ev[1], 0.0)) < cfg.straight_rms_m:
            out[a:b] = True
    return out


def cut_out(path: np.ndarray, drop: np.ndarray) -> list[np.ndarray]:
    """The runs of `path` left once the nodes flagged in `drop` ((N,) bool) are cut out."""
    if not drop.any():
        return [path]
    pieces: list[np.ndarray] = []
    cur: list[int] = []
    for k, d in zip(path, drop, strict=True):
        if d:
            if cur:
                pieces.append(np.array(cur))
            cur = []
        else:
            cur.append(int(k))
    if cur:
        pieces.append(np.array(cur))
    return pieces


def split_straight(path: np.ndarray, points: np.ndarray, cfg: CrackMapConfig) -> list[np.ndarray]:
    """The pieces of `path` (indices into `points`) left once its straight stretches
    (joints, shadow lines, edges of the model, even where they meet a crack) are cut out."""
    return cut_out(path, straight_nodes(points[path], cfg))


def tangents(p: np.ndarray, half_m: float = 0.03) -> np.ndarray:
    """(N, 3) unit directions along polyline `p`, each over a chord of ±`half_m`."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    lo = np.column_stack([np.interp(s - half_m, s, p[:, k]) for k in range(3)])
    hi = np.column_stack([np.interp(s + half_m, s, p[:, k]) for k in range(3)])
    t = hi - lo
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def along_crease(
    points: np.ndarray, normals: np.ndarray, mesh: MeshRays, cfg: CrackMapConfig
) -> np.ndarray:
    """(N,) bool: the nodes of polyline `points` (normals of the model at them) where it
    runs parallel to a crease of the model within `shadow_m` on either side.

    Probes every `crease_m` out to `shadow_m` across the line, in the surface's plane:
    where the model's normal there turns by more than `crease_deg` from the line's, the
    crease runs along the cross product of the two normals; the node is flagged when
    that is within `parallel_deg` of the line's direction, taken over a chord of
    ±2·`crease_m` (a crack's zigzags are shorter, a shadow line runs on). A majority over
    ±`crease_m` keeps a single noisy probe from cutting a crack."""
    n_pts = len(points)
    out = np.zeros(n_pts, bool)
    if cfg.shadow_m <= 0 or n_pts < 2:
        return out
    t = tangents(points, 2.0 * cfg.crease_m)
    side = np.cross(normals, t)
    side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-12)
    n0 = mesh.face_normals(points)
    cos_turn = np.cos(np.radians(cfg.crease_deg))
    cos_par = np.cos(np.radians(cfg.parallel_deg))
    for dist in np.arange(cfg.crease_m, cfg.shadow_m + 1e-9, cfg.crease_m):
        for sign in (1.0, -1.0):
            n = mesh.face_normals(points + sign * dist * side)
            turn = np.abs(np.einsum("ij,ij->i", n, n0)) < cos_turn
            axis = np.cross(n0, n)
            axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
            out |= turn & (np.abs(np.einsum("ij,ij->i", axis, t)) >= cos_par)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    lo = np.searchsorted(s, s - cfg.crease_m, side="left")
    hi = np.searchsorted(s, s + cfg.crease_m, side="right")
    c = np.concatenate([[0], np.cumsum(out)])
    return (c[hi] - c[lo]) * 2 > (hi - lo)


def smooth(p: np.ndarray, k: int = 2) -> np.ndarray:
    """Moving average over 2k+1 points (ends kept), the voxel grid's stairs removed."""
    if len(p) < 2 * k + 2:
        return p
    c = np.cumsum(np.vstack([np.zeros((1, 3)), p]), axis=0)
    out = p.copy()
    out[k:-k] = (c[2 * k + 1 :] - c[: -2 * k - 1]) / (2 * k + 1)
    return out


def chain(points: np.ndarray, cfg: CrackMapConfig) -> tuple[list[np.ndarray], int]:
    """(polylines as index arrays into `points`, number of straight stretches cut out)."""
    if len(points) < 2:
        return [], 0
    pairs = cKDTree(points).query_pairs(cfg.link_m, output_type="ndarray")
    if len(pairs) == 0:
        return [], 0
    w = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1) + 1e-9
    n = len(points)
    g = coo_matrix((w, (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    mst = minimum_spanning_tree(g).tocoo()
    tree = coo_matrix((mst.data, (mst.row, mst.col)), shape=(n, n))
    sym = (tree + tree.T).tocsr()
    out: list[np.ndarray] = []
    straight = 0
    todo = [np.arange(n)]
    while todo:
        nodes = todo.pop()
        sub = sym[nodes][:, nodes]
        k, lab = connected_components(sub, directed=False)
        for c in range(k):
            comp = nodes[lab == c]
            if len(comp) < 2:
                continue
            path = _tree_path(sym, comp)
            pieces = split_straight(path, points, cfg)
            straight += int(len(pieces) != 1 or len(pieces[0]) != len(path))
            out += [q for q in pieces if polyline_length(points[q]) >= cfg.min_length_m]
            rest = np.setdiff1d(comp, path)
            # Branches: what is left of the tree once its longest path is taken.
            if len(rest) >= 2 and _extent(points[rest]) >= cfg.min_length_m:
                todo.append(rest)
    return out, straight


def require_views(views: Sequence[ViewCracks], cfg: CrackMapConfig) -> None:
    if len(views) < cfg.min_views:
        raise UserError(
            f"{len(views)} usable survey photo(s): a crack map needs at least {cfg.min_views} "
            "posed photos that see the same wall"
        )


def covered_wall_m2(posed: Sequence[PosedView], mesh: MeshRays, cfg: CrackMapConfig) -> float:
    """Area of the model's wall (faces within `max_tilt_deg` of vertical) that at least
    `min_views` photos see unoccluded and facing them, m²: what the map covers."""
    V, F = mesh.vertices, mesh.faces
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    cr = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cr, axis=1)
    nrm = cr / np.maximum(2.0 * area, 1e-12)[:, None]
    wall = np.abs(nrm[:, 2]) <= np.sin(np.radians(cfg.max_tilt_deg))
    cen = (a + b + c) / 3.0
    idx = np.nonzero(wall & (area > 0))[0]
    seen = np.zeros(len(idx), int)
    for p in posed:
        px, z = p.project(cen[idx])
        w, h = p.size
        inside = (z > 0) & (px[:, 0] >= 0) & (px[:, 1] >= 0) & (px[:, 0] < w) & (px[:, 1] < h)
        to = cen[idx] - p.centre
        dist = np.linalg.norm(to, axis=1)
        d = to / np.maximum(dist, 1e-12)[:, None]
        facing = np.abs(np.einsum("ij,ij->i", d, nrm[idx])) >= cfg.min_cos
        cand = np.nonzero(inside & facing)[0]
        t, _ = mesh.cast(p.centre, d[cand])
        seen[cand[t >= dist[cand] - cfg.occlusion_m]] += 1
    return float(area[idx][seen >= cfg.min_views].sum())
