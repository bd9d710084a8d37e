"""Step 4 (`DenseConfig.method = "patchmatch"`): PatchMatch multi-view stereo on CPU
(the Gipuma / ACMM / OpenMVS family), fusion with visibility checks, screened
Poisson mesh trimmed to the fused points.

Frames: site frame, metres; depth is z in each camera's frame on the grid of the
photo undistorted to a pinhole camera at the dense resolution (`dense.undistorted_views`).

1. Per reference view, `MvsConfig.neighbours` source views, best first by the
   sparse model (`dense.view_scores`: shared points, triangulation angle). A view
   without one gets no depth map: a hole, reported by name.
2. Per pixel a plane hypothesis (depth, normal), random at the coarsest pyramid
   level (depth uniform in inverse depth over the view's sparse depth range),
   upsampled to the next level; red-black checkerboard sweeps propagate the
   neighbours' planes and refine them with random and perturbed ones
   (`mvs_kernels.sweep`). Cost: 1 − bilateral-weighted NCC through the plane's
   homography, mean of the best `best_k` source views (occlusion-robust).
3. Geometric consistency: sweeps whose cost adds the forward-backward
   reprojection error through the source views' depth maps (ACMM).
4. Depth with a high cost (where the window has texture) is dropped; every
   other depth becomes a point only where ≥ `fusion_min_views` other views agree
   in depth, normal and reprojection and no more views see through it than agree
   (free-space check); agreeing pixels are averaged and used once.
5. Screened Poisson (open3d) with an octree cell of `mesh_cell_px` depth-map
   pixels (the mesh follows the depth maps' sampling); vertices farther than
   `trim_cell` cells from every fused point are removed, so what no view saw
   stays a hole instead of Poisson's invented hull.

Texture-poor areas (smooth coping, render): the coarse level's window covers
four times the area, and propagation carries the neighbours' planes into the
flat interior; those depths have no photometric support of their own and are
kept only where the fusion's views agree geometrically.
"""

from __future__ import annotations

import logging
import time

import cv2
import numpy as np

from fortezza.errors import UserError
from fortezza.progress import track
from reconstruct import mvs_kernels as kern
from reconstruct.dense_types import DenseConfig, DenseResult, DenseView, MvsConfig

logger = logging.getLogger(__name__)


def choose_neighbours(score: np.ndarray, k: int) -> list[list[int]]:
    """Per view, up to `k` source views with a positive score, best first."""
    out = []
    for a in range(len(score)):
        order = np.argsort(-score[a], kind="stable")
        out.append([int(b) for b in order[:k] if score[a, b] > 0 and b != a])
    return out


def _level_K(K: np.ndarray, s: float) -> np.ndarray:
    Kl = K.copy()
    Kl[0, 0] *= s
    Kl[1, 1] *= s
    Kl[0, 2] = (K[0, 2] + 0.5) * s - 0.5
    Kl[1, 2] = (K[1, 2] + 0.5) * s - 0.5
    return Kl


def _offsets(m: MvsConfig) -> np.ndarray:
    r = np.arange(-m.window_radius, m.window_radius + 1, m.window_step)
    dx, dy = np.meshgrid(r, r)
    return np.column_stack([dx.ravel(), dy.ravel()]).astype(np.int64)


def _stack(maps: list[np.ndarray], dtype: type = np.float32) -> np.ndarray:
    Hm = max(a.shape[0] for a in maps)
    Wm = max(a.shape[1] for a in maps)
    out = np.zeros((len(maps), Hm, Wm, *maps[0].shape[2:]), dtype)
    for i, a in enumerate(maps):
        out[i, : a.shape[0], : a.shape[1]] = a
    return out


class _Level:
    """Grey images and pinhole intrinsics of every view at one pyramid level."""

    def __init__(self, views: list[DenseView], level: int):
        s = 0.5**level
        self.grey: list[np.ndarray] = []
        self.K: list[np.ndarray] = []
        for v in views:
            g = cv2.cvtColor(v.image, cv2.COLOR_RGB2GRAY)
            if level:
                H, W = g.shape
                g = cv2.resize(g, (round(W * s), round(H * s)), interpolation=cv2.INTER_AREA)
            self.grey.append(g.astype(np.float32))
            self.K.append(_level_K(v.K, s) if level else v.K.copy())


def _source_arrays(
    views: list[DenseView], lev: _Level, i: int, nb: list[int], depths: list[np.ndarray] | None
) -> tuple:
    Kinv = np.linalg.inv(lev.K[i])
    A, kt, R, T, KS, KinvS = [], [], [], [], [], []
    for j in nb:
        T_ji = views[j].T_cam_site @ np.linalg.inv(views[i].T_cam_site)
        R.append(T_ji[:3, :3])
        T.append(T_ji[:3, 3])
        KS.append(lev.K[j])
        KinvS.append(np.linalg.inv(lev.K[j]))
        A.append(lev.K[j] @ T_ji[:3, :3] @ Kinv)
        kt.append(lev.K[j] @ T_ji[:3, 3])
    srcs = _stack([lev.grey[j] for j in nb])
    sizes = np.array([[lev.grey[j].shape[1], lev.grey[j].shape[0]] for j in nb], np.int64)
    dsrc = (
        _stack([depths[j] for j in nb])
        if depths is not None
        else np.zeros((len(nb), 1, 1), np.float32)
    )
    f64 = np.float64
    return (
        Kinv,
        np.array(A, f64),
        np.array(kt, f64),
        srcs,
        sizes,
        np.array(R, f64),
        np.array(T, f64),
        np.array(KS, f64),
        np.array(KinvS, f64),
        dsrc,
    )


def planar_prior(
    K: np.ndarray, depth: np.ndarray, cost: np.ndarray, m: MvsConfig
) -> tuple[np.ndarray, np.ndarray]:
    """ACMP's planar prior of one view: depth (H, W) float32 (0 = none) and unit
    normal (H, W, 3), camera frame, of the plane of the Delaunay triangle (in the
    image) of confident depths that holds each pixel.

    Vertices: per cell of `prior_step_px`, the depth of lowest cost below
    `prior_max_cost`. Triangles with an edge over `prior_max_edge_px`, seen at a
    grazing angle (> 80°) or spanning a depth step (> 10 %) give no prior."""
    from scipy.spatial import Delaunay

    H, W = depth.shape
    pz = np.zeros((H, W), np.float32)
    pn = np.zeros((H, W, 3), np.float32)
    ys, xs = np.nonzero((depth > 0) & (cost < m.prior_max_cost))
    if len(xs) < 3:
        return pz, pn
    st = m.prior_step_px
    cell = (ys // st) * (W // st + 1) + xs // st
    order = np.lexsort((cost[ys, xs], cell))
    _, first = np.unique(cell[order], return_index=True)
    sel = order[first]
    uv = np.column_stack([xs[sel], ys[sel]]).astype(np.float64)
    if len(uv) < 3:
        return pz, pn
    z = depth[ys[sel], xs[sel]].astype(np.float64)
    Kinv = np.linalg.inv(K)
    X = (np.column_stack([uv, np.ones(len(uv))]) @ Kinv.T) * z[:, None]
    try:
        tri = Delaunay(uv)
    except Exception:  # scipy's QhullError: all vertices on a line
        return pz, pn
    S = tri.simplices
    e = uv[S] - uv[np.roll(S, 1, axis=1)]
    long_edge = np.sqrt((e**2).sum(-1)).max(1) > m.prior_max_edge_px
    zs = z[S]
    step = zs.max(1) > 1.1 * zs.min(1)
    n = np.cross(X[S[:, 1]] - X[S[:, 0]], X[S[:, 2]] - X[S[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    c = X[S].mean(1)
    cos = (n * c).sum(1) / np.linalg.norm(c, axis=1)
    n[cos > 0] *= -1  # facing the camera
    grazing = np.abs(cos) < np.cos(np.radians(80))
    good = ~(long_edge | step | grazing)
    dp = (n * X[S[:, 0]]).sum(1)
    gx, gy = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    s = tri.find_simplex(np.column_stack([gx.ravel(), gy.ravel()])).reshape(H, W)
    inside = s >= 0
    inside[inside] = good[s[inside]]
    si = s[inside]
    r = np.column_stack([gx[inside], gy[inside], np.ones(len(si))]) @ Kinv.T
    den = (n[si] * r).sum(1)
    zi = np.where(den < -1e-9, dp[si] / np.minimum(den, -1e-9), 0.0)
    pz[inside] = zi
    pn[inside] = n[si]
    return pz, pn


def _patchmatch_view(
    views: list[DenseView],
    lev: _Level,
    i: int,
    nb: list[int],
    rng_z: tuple[float, float],
    init: tuple[np.ndarray, np.ndarray] | None,
    iterations: int,
    pert0: float,
    m: MvsConfig,
    geom_depths: list[np.ndarray] | None,
    seed: int,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(depth, normal, cost, window sd) of view i at this level; `prior`: the
    planar prior's (depth, normal) maps (`planar_prior`), if any."""
    ref = lev.grey[i]
    H, W = ref.shape
    offs = _offsets(m)
    wts, mu, sd = kern.window_stats(ref, offs, float(m.window_radius), m.sigma_color)
    Kinv, A, kt, srcs, sizes, R, T, KS, KinvS, dsrc = _source_arrays(views, lev, i, nb, geom_depths)
    dmin, dmax = rng_z
    depth: np.ndarray
    normal: np.ndarray
    if init is None:
        depth = np.empty((H, W), np.float32)
        normal = np.empty((H, W, 3), np.float32)
        kern.random_init(depth, normal, Kinv, dmin, dmax, seed)
    else:
        depth = cv2.resize(init[0], (W, H), interpolation=cv2.INTER_NEAREST)
        normal = cv2.resize(init[1], (W, H), interpolation=cv2.INTER_NEAREST)
        bad = ~(depth > 0)
        if bad.any():  # pixels dropped at the coarser level restart at random
            rd = np.empty_like(depth)
            rn = np.empty_like(normal)
            kern.random_init(rd, rn, Kinv, dmin, dmax, seed)
            depth[bad], normal[bad] = rd[bad], rn[bad]
    use_geom = geom_depths is not None
    pz, pn = (
        prior
        if prior is not None
        else (np.zeros((1, 1), np.float32), np.zeros((1, 1, 3), np.float32))
    )
    args = (ref, wts, mu, sd, offs, Kinv, A, kt, srcs, sizes, R, T, KS, KinvS, dsrc) + (
        use_geom,
        m.geom_weight,
        m.geom_max_px,
        m.best_k,
        m.min_texture,
        pz,
        pn,
        m.prior_weight if prior is not None else 0.0,
        m.prior_depth_rel,
        float(np.radians(m.prior_normal_deg)),
    )
    cost = np.empty((H, W), np.float32)
    kern.evaluate_all(depth, normal, cost, *args)
    far = 2 * m.window_radius + 3
    for it in range(iterations):
        pert = pert0 * 0.5**it
        for color in (0, 1):
            kern.sweep(
                color,
                depth,
                normal,
                cost,
                *args,
                dmin,
                dmax,
                pert,
                far,
                seed + 2 * it + color,
                m.flat_decay,
            )
    if prior is not None and m.prior_weight > 0:
        # the depth filter reads the evidence (photometric + geometric), not the prior;
        # texture-less pixels keep the cost they were given by propagation
        own = np.empty_like(cost)
        kern.evaluate_all(depth, normal, own, *args[:-5], pz, pn, 0.0, 1.0, 1.0)
        cost = np.where(sd >= m.min_texture, own, cost)
    return depth, normal, cost, sd


def _memory_gb(views: list[DenseView], m: MvsConfig) -> float:
    px = np.array([v.image.shape[0] * v.image.shape[1] for v in views], np.float64)
    per_view = 4 + 12 + 4 + 4  # depth, normal, cost, grey (float32)
    window = 4 * len(_offsets(m)) + 24 * m.neighbours  # weights + the sources' stacks
    fusion = 28 + 24  # output points/normals + used masks
    return float(px.sum() * per_view + px.max() * (window + fusion * 2)) / 1e9


def depth_maps(
    views: list[DenseView],
    neighbours: list[list[int]],
    ranges: list[tuple[float, float]],
    m: MvsConfig,
    *,
    show_progress: bool = True,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Depth (H, W) float32 (0 = none) and normal (H, W, 3) maps, camera frames."""
    n = len(views)
    active = [i for i in range(n) if neighbours[i] and ranges[i][1] > 0]
    state: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    fine_cost: dict[int, np.ndarray] = {}
    for level in range(m.levels - 1, -1, -1):
        lev = _Level(views, level)
        iters = m.iterations if level == 0 else m.iterations_coarse
        pert0 = 1.0 if level == m.levels - 1 else 0.25
        t0 = time.process_time()
        for i in track(active, f"PatchMatch (level {level})", show=show_progress):
            d, nrm, c, sd = _patchmatch_view(
                views,
                lev,
                i,
                neighbours[i],
                ranges[i],
                state.get(i),
                iters,
                pert0,
                m,
                None,
                m.seed + 1000 * i,
            )
            if level or not m.geom_iterations:  # keep photometrically supported planes
                d[c > m.max_cost] = 0
            else:
                fine_cost[i] = c
            state[i] = (d, nrm)
        logger.info(
            "mvs: level %d, %d views: %.0f s CPU", level, len(active), time.process_time() - t0
        )
    priors: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    if m.prior_weight > 0 and m.geom_iterations:
        t0 = time.process_time()
        for i in active:
            priors[i] = planar_prior(views[i].K, state[i][0], fine_cost[i], m)
        cover = np.mean([(p[0] > 0).mean() for p in priors.values()]) if priors else 0.0
        logger.info(
            "mvs: planar priors cover %.0f %% of the pixels (%.1f s CPU)",
            100 * cover,
            time.process_time() - t0,
        )
    costs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for g in range(m.geom_iterations):
        lev = _Level(views, 0)
        prev = [
            state[i][0] if i in state else np.zeros(v.image.shape[:2], np.float32)
            for i, v in enumerate(views)
        ]
        for i in track(active, f"PatchMatch (geometric {g + 1})", show=show_progress):
            d, nrm, c, sd = _patchmatch_view(
                views,
                lev,
                i,
                neighbours[i],
                ranges[i],
                state[i],
                m.geom_sweeps,
                0.125,
                m,
                prev,
                m.seed + 1000 * i + 17 + 31 * g,
                priors.get(i),
            )
            state[i] = (d, nrm)
            costs[i] = (c, sd)
    depths, normals = [], []
    for i, v in enumerate(views):
        if i not in state:
            depths.append(np.zeros(v.image.shape[:2], np.float32))
            normals.append(np.zeros((*v.image.shape[:2], 3), np.float32))
            continue
        d, nrm = state[i]
        if i in costs:
            c, sd = costs[i]
            limit = m.max_cost + m.geom_weight  # photometric + ~1 px reprojection
            d[c > limit] = 0
        lo, hi = ranges[i]
        d[(d < lo) | (d > hi)] = 0
        depths.append(d)
        normals.append(nrm)
    return depths, normals


def fuse(
    views: list[DenseView],
    depths: list[np.ndarray],
    normals: list[np.ndarray],
    neighbours: list[list[int]],
    m: MvsConfig,
    *,
    show_progress: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fused points (P, 3), unit normals (P, 3), site frame, and colours (P, 3) uint8."""
    n = len(views)
    sym = [
        sorted(set(neighbours[i]) | {j for j in range(n) if i in neighbours[j]}) for i in range(n)
    ]
    used: list[np.ndarray] = [np.zeros(d.shape[:2], np.bool_) for d in depths]
    P, N, C = [], [], []
    for i in track(range(n), "fusing depth maps", show=show_progress):
        nb = [j for j in sym[i] if (depths[j] > 0).any()]
        if not nb or not (depths[i] > 0).any():
            continue
        nb_used: np.ndarray = _stack([used[j] for j in nb], np.bool_)
        pts, nrm, keep = kern.fuse_view(
            depths[i],
            normals[i],
            views[i].K,
            np.linalg.inv(views[i].K),
            np.linalg.inv(views[i].T_cam_site),
            views[i].T_cam_site,
            _stack([depths[j] for j in nb]),
            _stack([normals[j] for j in nb]),
            nb_used,
            np.array([views[j].K for j in nb]),
            np.array([np.linalg.inv(views[j].K) for j in nb]),
            np.array([views[j].T_cam_site for j in nb]),
            np.array([np.linalg.inv(views[j].T_cam_site) for j in nb]),
            used[i],
            m.fusion_depth_rel,
            float(np.cos(np.radians(m.fusion_normal_deg))),
            m.fusion_reproj_px,
            min(m.fusion_min_views, len(nb)),
        )
        for k, j in enumerate(nb):
            used[j] |= nb_used[k, : used[j].shape[0], : used[j].shape[1]]
        P.append(pts[keep])
        N.append(nrm[keep])
        C.append(views[i].image[keep])
    if not P:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    return (
        np.concatenate(P).astype(np.float64),
        np.concatenate(N).astype(np.float64),
        np.concatenate(C),
    )


def poisson_mesh(
    P: np.ndarray, N: np.ndarray, C: np.ndarray, cell_m: float, m: MvsConfig, threads: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Screened Poisson surface of the fused points at an octree cell of ~`cell_m`,
    trimmed to within `trim_cell` cells of a point; (V, F, colours uint8)."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pcd.normals = o3d.utility.Vector3dVector(N)
    pcd.colors = o3d.utility.Vector3dVector(C.astype(np.float64) / 255)
    extent = float((P.max(0) - P.min(0)).max()) * 1.1
    depth = int(np.ceil(np.log2(max(extent / cell_m, 2.0))))
    if depth > 12:
        logger.warning(
            "mvs: Poisson octree depth %d capped at 12 (cell %.1f mm instead of %.1f mm): the "
            "point cloud spans %.0f m; lower --dense-size or reconstruct parts separately",
            depth,
            extent / 4096 * 1e3,
            cell_m * 1e3,
            extent,
        )
        depth = 12
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pcd, depth=depth, scale=1.1, linear_fit=False, n_threads=threads
    )
    V = np.asarray(mesh.vertices)
    dist, _ = cKDTree(P).query(V, k=1, workers=threads)
    mesh.remove_vertices_by_mask(dist > m.trim_cell * cell_m)
    mesh.remove_unreferenced_vertices()
    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.triangles)
    Cv = (np.clip(np.asarray(mesh.vertex_colors), 0, 1) * 255).round().astype(np.uint8)
    logger.info(
        "mvs: Poisson depth %d (cell %.1f mm): %d faces after trimming", depth, cell_m * 1e3, len(F)
    )
    return V, F, Cv


def run_mvs(
    views: list[DenseView],
    score: np.ndarray,
    ranges: list[tuple[float, float]],
    cfg: DenseConfig,
    *,
    show_progress: bool = True,
) -> DenseResult:
    """PatchMatch MVS of `views` (partner `score` from `dense.view_scores`, sparse
    depth `ranges` per view) → trimmed Poisson mesh, site frame."""
    import numba

    m = cfg.mvs
    need = _memory_gb(views, m)
    if need > m.max_memory_gb:
        raise UserError(
            f"PatchMatch MVS would need ~{need:.1f} GB for {len(views)} photos at "
            f"{cfg.max_size_px} px (limit {m.max_memory_gb:.1f} GB): lower --dense-size "
            "or use the SGBM preview (dense.method = 'sgbm')"
        )
    numba.set_num_threads(
        max(1, min(cfg.num_threads, getattr(numba.config, "NUMBA_NUM_THREADS", 1)))
    )
    neighbours = choose_neighbours(score, m.neighbours)
    holes = []
    for i, v in enumerate(views):
        if not neighbours[i]:
            holes.append(f"{v.name}: no partner photo with enough parallax and overlap")
        elif ranges[i][1] <= 0:
            holes.append(f"{v.name}: too few sparse points to bound its depth")
    for h in holes:
        logger.warning("mvs: no depth map for %s (left as a hole)", h)
    if len(holes) == len(views):
        raise UserError(
            "no photo has a stereo partner for dense stereo: photos must be taken from "
            f"positions that see the wall under {cfg.min_angle_deg:.0f}-{cfg.max_angle_deg:.0f}° apart"
        )
    t0, c0 = time.perf_counter(), time.process_time()
    depths, normals = depth_maps(views, neighbours, ranges, m, show_progress=show_progress)
    t1, c1 = time.perf_counter(), time.process_time()
    fuse_nb = (
        choose_neighbours(score, m.fusion_neighbours)
        if m.fusion_neighbours != m.neighbours
        else neighbours
    )
    P, N, C = fuse(views, depths, normals, fuse_nb, m, show_progress=show_progress)
    t2, c2 = time.perf_counter(), time.process_time()
    n_px = int(sum((d > 0).sum() for d in depths))
    if len(P) < 100:
        raise UserError(
            f"PatchMatch fusion kept {len(P)} points: the photos' depth maps do not agree "
            "(too little texture or overlap); try the SGBM preview (dense.method = 'sgbm')"
        )
    gsd = [
        np.median(d[d > 0]) / v.K[0, 0] for v, d in zip(views, depths, strict=True) if (d > 0).any()
    ]
    cell = m.mesh_cell_px * float(np.median(gsd))
    V, F, Cv = poisson_mesh(P, N, C, cell, m, cfg.num_threads)
    logger.info(
        "mvs: depth maps %.0f s (%.0f s CPU), fusion %.0f s (%.0f s CPU; %d px → %d points), "
        "Poisson %.0f s (%.0f s CPU)",
        t1 - t0,
        c1 - c0,
        t2 - t1,
        c2 - c1,
        n_px,
        len(P),
        time.perf_counter() - t2,
        time.process_time() - c2,
    )
    if len(F) == 0:
        raise UserError("PatchMatch MVS produced an empty mesh")
    return DenseResult(
        vertices=V,
        faces=F,
        colors=Cv,
        voxel_m=cell,
        n_pairs=sum(len(nb) for nb in neighbours),
        n_depth_px=n_px,
        method="patchmatch+poisson",
        n_points=len(P),
        holes=tuple(holes),
    )
