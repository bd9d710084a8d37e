"""Step 4: dense geometry on CPU: rectified-pair SGBM depth maps, multi-view
consistency, TSDF fusion (open3d VoxelBlockGrid) → raw mesh.

Frames: everything in the site frame (metres); depth maps are z in each camera's
frame, on the pixel grid of that photo undistorted to a pinhole camera at the
dense resolution.

1. Each photo is undistorted to a pinhole camera of `max_size_px` long side.
2. Each photo gets `neighbours` partners: most shared sparse points with a
   triangulation angle in [`min_angle_deg`, `max_angle_deg`].
3. Each (photo, partner) is rectified (cv2.stereoRectify, widened canvas) and
   matched with semi-global matching; the disparity search range comes from the
   sparse points both photos see (not a fixed cap, so oblique wide pairs and the
   ground keep their depth). SGBM's own left-right check (`disp12MaxDiff`) and
   uniqueness test reject unreliable pixels; vertical baselines are matched on
   images turned by 90°.
4. The disparity is resampled onto the photo's own grid → depth; depths of
   several partners are merged by median where they agree.
5. A depth survives only when ≥ `min_consistent` other photos' depth maps see
   the same point within `consistency_rel` (geometric consistency).
6. The surviving depth maps (with colour) are fused in a TSDF and meshed.

With `method="patchmatch"`, steps 3-6 are the CPU PatchMatch MVS of `mvs.py`
instead (same views, partner scores and depth ranges). When pycolmap is built with
CUDA, COLMAP's PatchMatch stereo + fusion is used (`use_cuda="auto"`,
`patchmatch.py`), Poisson-meshed from its fused points.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from fortezza.errors import UserError
from fortezza.progress import track
from reconstruct import mvs, patchmatch
from reconstruct.dense_types import DenseConfig, DenseResult, DenseView

__all__ = ["DenseConfig", "DenseResult", "DenseView", "run_dense"]

logger = logging.getLogger(__name__)


# --- views ------------------------------------------------------------------------


def undistorted_views(
    rec: pycolmap.Reconstruction, image_dir: Path, cfg: DenseConfig, *, show_progress: bool
) -> list[DenseView]:
    """Pinhole, undistorted views at the dense resolution (site frame poses)."""
    views = []
    for i in track(sorted(rec.reg_image_ids()), "undistorting", show=show_progress):
        img = rec.image(i)
        cam = rec.cameras[img.camera_id]
        s = min(1.0, cfg.max_size_px / max(cam.width, cam.height))
        W, H = round(cam.width * s), round(cam.height * s)
        src = cv2.imread(str(image_dir / img.name), cv2.IMREAD_COLOR)
        if src is None:
            raise UserError(f"{image_dir / img.name}: working image missing; run with --force")
        f = cam.mean_focal_length() * s
        K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        rays = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u)], -1)
        px = cam.img_from_cam(rays.reshape(-1, 3)).reshape(H, W, 2) - 0.5  # → OpenCV px
        sx, sy = src.shape[1] / cam.width, src.shape[0] / cam.height
        mx = ((px[..., 0] + 0.5) * sx - 0.5).astype(np.float32)
        my = ((px[..., 1] + 0.5) * sy - 0.5).astype(np.float32)
        und = cv2.remap(src, mx, my, cv2.INTER_AREA if sx > 1.5 else cv2.INTER_LINEAR)
        T = np.eye(4)
        T[:3] = img.cam_from_world().matrix()
        views.append(DenseView(name=img.name, K=K, T_cam_site=T, image=und[..., ::-1].copy()))
    return views


def view_scores(rec: pycolmap.Reconstruction, names: list[str], cfg: DenseConfig) -> np.ndarray:
    """(N, N) partner score of view pairs: shared sparse points, weighted towards a
    ~15° median triangulation angle; 0 outside [min_angle_deg, max_angle_deg] or
    below 30 shared points."""
    idx = {n: k for k, n in enumerate(names)}
    by_name = {rec.image(i).name: rec.image(i) for i in rec.reg_image_ids()}
    centres = {n: by_name[n].projection_center() for n in names}
    shared: dict[tuple[int, int], list[np.ndarray]] = {}
    for p in rec.points3D.values():
        ims = sorted({idx[rec.image(e.image_id).name] for e in p.track.elements})
        for a_i, a in enumerate(ims):
            for b in ims[a_i + 1 :]:
                shared.setdefault((a, b), []).append(p.xyz)
    score = np.zeros((len(names), len(names)))
    for (a, b), pts_ab in shared.items():
        pts = np.array(pts_ab)
        ca, cb = centres[names[a]], centres[names[b]]
        da = pts - ca
        db = pts - cb
        cos = (da * db).sum(1) / np.linalg.norm(da, axis=1) / np.linalg.norm(db, axis=1)
        ang = np.degrees(np.median(np.arccos(np.clip(cos, -1, 1))))
        if cfg.min_angle_deg <= ang <= cfg.max_angle_deg and len(pts) >= 30:
            # many shared points, angle near ~15° preferred
            score[a, b] = score[b, a] = len(pts) * np.exp(-(((ang - 15) / 15) ** 2))
    return score


def choose_pairs(
    rec: pycolmap.Reconstruction, names: list[str], cfg: DenseConfig
) -> list[tuple[int, int]]:
    """(reference, partner) view indices by shared points and triangulation angle."""
    score = view_scores(rec, names, cfg)
    pairs = []
    for a in range(len(names)):
        order = np.argsort(-score[a])
        pairs += [(a, int(b)) for b in order[: cfg.neighbours] if score[a, b] > 0]
    return pairs


# --- stereo -----------------------------------------------------------------------

_ROT90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # X' = -Y, Y' = X (image turned cw)


def _turn(img: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    H = img.shape[0]
    K2 = np.array([[K[1, 1], 0, H - 1 - K[1, 2]], [0, K[0, 0], K[0, 2]], [0, 0, 1]])
    return cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE), K2


def _rect_bounds(K: np.ndarray, R: np.ndarray, f: float, w: int, h: int) -> np.ndarray:
    """(umin, umax, vmin, vmax) of an image's border in a rectified pinhole (f, c=0)."""
    t = np.linspace(0, 1, 9)
    border = np.concatenate(
        [
            np.stack([t * (w - 1), np.zeros_like(t)], 1),
            np.stack([t * (w - 1), np.full_like(t, h - 1)], 1),
            np.stack([np.zeros_like(t), t * (h - 1)], 1),
            np.stack([np.full_like(t, w - 1), t * (h - 1)], 1),
        ]
    )
    rays = (
        np.column_stack(
            [
                (border[:, 0] - K[0, 2]) / K[0, 0],
                (border[:, 1] - K[1, 2]) / K[1, 1],
                np.ones(len(border)),
            ]
        )
        @ R.T
    )
    rays = rays[rays[:, 2] > 0.1]
    u, v = f * rays[:, 0] / rays[:, 2], f * rays[:, 1] / rays[:, 2]
    return np.array([u.min(), u.max(), v.min(), v.max()])


def pair_depth(
    a: DenseView, b: DenseView, pts_site: np.ndarray, cfg: DenseConfig
) -> np.ndarray | None:
    """Depth map (H, W) float32 of view `a` (z in a's camera, 0 = none) from pair (a, b).

    Rectifying rotations come from cv2.stereoRectify; the rectified canvases are
    our own: each image keeps its own principal point so that both fit whole
    even when the views converge strongly (a shared one pushes the partner off
    its canvas), and the disparity offset cx_a − cx_b is taken out afterwards.
    """
    T_ba = b.T_cam_site @ np.linalg.inv(a.T_cam_site)
    R, T = T_ba[:3, :3], T_ba[:3, 3]
    imA, KA, imB, KB, Rt = a.image, a.K, b.image, b.K, np.eye(3)
    turned = abs(T[1]) > abs(T[0])
    if turned:  # vertical baseline: turn both images by 90° so epipolar lines are rows
        imA, KA = _turn(imA, KA)
        imB, KB = _turn(imB, KB)
        Rt = _ROT90  # camera' from camera
        R, T = Rt @ R @ Rt.T, Rt @ T
    h, w = imA.shape[:2]
    zero = np.zeros(5)
    R1, R2, *_ = cv2.stereoRectify(KA, zero, KB, zero, (w, h), R, T.reshape(3, 1))
    f = float(min(KA[0, 0], KB[0, 0]))
    tx = float((R2 @ T)[0])
    bA = _rect_bounds(KA, R1, f, w, h)
    bB = _rect_bounds(KB, R2, f, imB.shape[1], imB.shape[0])
    W = int(min(1.6 * w, max(bA[1] - bA[0], bB[1] - bB[0]))) + 1
    vmin, vmax = min(bA[2], bB[2]), max(bA[3], bB[3])
    Hc = int(min(1.6 * h, vmax - vmin)) + 1
    cy = -vmin if vmax - vmin <= 1.6 * h else Hc / 2
    cxA = -bA[0] if bA[1] - bA[0] <= W else W / 2 - (bA[0] + bA[1]) / 2
    cxB = -bB[0] if bB[1] - bB[0] <= W else W / 2 - (bB[0] + bB[1]) / 2
    P1 = np.array([[f, 0, cxA, 0], [0, f, cy, 0], [0, 0, 1, 0]])
    P2 = np.array([[f, 0, cxB, f * tx], [0, f, cy, 0], [0, 0, 1, 0]])
    # disparity range from the sparse points seen in front of both cameras
    Xr = ((pts_site @ a.T_cam_site[:3, :3].T + a.T_cam_site[:3, 3]) @ Rt.T) @ R1.T
    Xr = Xr[Xr[:, 2] > 0]
    if len(Xr) < 20:
        return None
    disp = (cxA - cxB) - f * tx / Xr[:, 2]
    lo, hi = np.percentile(disp, [1, 99])
    margin = 0.15 * (hi - lo) + 8
    lo, hi = lo - margin, hi + margin
    flip = tx > 0  # partner on the left: mirror both images so disparities are positive
    if flip:
        lo, hi = -hi, -lo
    min_d = int(np.floor(lo))
    num = int(np.ceil((hi - min_d) / 16) * 16)
    if num > cfg.max_disparities:
        logger.debug("%s-%s: disparity range %d px capped", a.name, b.name, num)
        num = cfg.max_disparities
    num = max(num, 16)
    if min_d + num >= W or min_d <= -W:
        return None
    size = (W, Hc)
    mA = cv2.initUndistortRectifyMap(KA, zero, R1, P1[:, :3], size, cv2.CV_32FC1)
    mB = cv2.initUndistortRectifyMap(KB, zero, R2, P2[:, :3], size, cv2.CV_32FC1)
    gA = cv2.cvtColor(cv2.remap(imA, *mA, cv2.INTER_LINEAR), cv2.COLOR_RGB2GRAY)
    gB = cv2.cvtColor(cv2.remap(imB, *mB, cv2.INTER_LINEAR), cv2.COLOR_RGB2GRAY)
    if flip:
        gA, gB = gA[:, ::-1].copy(), gB[:, ::-1].copy()
    bs = cfg.block_size
    sgbm = cv2.StereoSGBM.create(
        minDisparity=min_d,
        numDisparities=num,
        blockSize=bs,
        P1=8 * bs * bs,
        P2=32 * bs * bs,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    d = sgbm.compute(gA, gB).astype(np.float32) / 16.0
    invalid = d < min_d + 0.5
    if flip:
        d, invalid = -d[:, ::-1], invalid[:, ::-1]
    d[invalid] = np.nan
    d_eff = d - (cxA - cxB)  # = -f·tx / Z_rect
    # resample onto view a's own (turned) grid, then to depth along a's rays
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([(u - KA[0, 2]) / KA[0, 0], (v - KA[1, 2]) / KA[1, 1], np.ones_like(u)], -1)
    rr = rays @ R1.T  # ray in the rectified frame
    pu = (f * rr[..., 0] / rr[..., 2] + cxA).astype(np.float32)
    pv = (f * rr[..., 1] / rr[..., 2] + cy).astype(np.float32)
    dd = cv2.remap(d_eff, pu, pv, cv2.INTER_NEAREST, borderValue=np.nan)
    with np.errstate(all="ignore"):
        z_rect = -f * tx / dd
        depth = (z_rect / rr[..., 2]).astype(np.float32)  # z of the point in camera a
    depth[~np.isfinite(depth) | (depth <= 0)] = 0
    if turned:
        return np.asarray(cv2.rotate(depth, cv2.ROTATE_90_COUNTERCLOCKWISE), np.float32)
    return depth


def _merge(depths: list[np.ndarray], rel: float) -> np.ndarray:
    if len(depths) == 1:
        return depths[0]
    D = np.stack(depths).astype(np.float32)
    D[D <= 0] = np.nan
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(D, 0)
        agree = np.abs(D - med) <= rel * med
        n = agree.sum(0)
        out = np.where(agree, D, 0).sum(0) / np.maximum(n, 1)
    out[(n < 1) | ~np.isfinite(out)] = 0
    return out.astype(np.float32)


def consistency_filter(
    views: list[DenseView], depths: list[np.ndarray], neighbours: list[list[int]], cfg: DenseConfig
) -> list[np.ndarray]:
    """Keep depths that ≥ `min_consistent` neighbouring depth maps confirm."""
    out = []
    for i, (v, D) in enumerate(zip(views, depths, strict=True)):
        H, W = D.shape
        ys, xs = np.nonzero(D > 0)
        if len(xs) == 0:
            out.append(D)
            continue
        z = D[ys, xs]
        Xc = np.stack([(xs - v.K[0, 2]) / v.K[0, 0] * z, (ys - v.K[1, 2]) / v.K[1, 1] * z, z], 1)
        T_site_cam = np.linalg.inv(v.T_cam_site)
        Xs = Xc @ T_site_cam[:3, :3].T + T_site_cam[:3, 3]
        count = np.zeros(len(z), np.int32)
        for k in neighbours[i]:
            w, Dk = views[k], depths[k]
            Xk = Xs @ w.T_cam_site[:3, :3].T + w.T_cam_site[:3, 3]
            zk = Xk[:, 2]
            with np.errstate(all="ignore"):
                uk = np.round(w.K[0, 0] * Xk[:, 0] / zk + w.K[0, 2]).astype(np.int64)
                vk = np.round(w.K[1, 1] * Xk[:, 1] / zk + w.K[1, 2]).astype(np.int64)
            inside = (zk > 0) & (uk >= 0) & (uk < Dk.shape[1]) & (vk >= 0) & (vk < Dk.shape[0])
            dk = np.zeros(len(z), np.float32)
            dk[inside] = Dk[vk[inside], uk[inside]]
            count += (dk > 0) & (np.abs(dk - zk) <= cfg.consistency_rel * zk)
        keep = np.zeros_like(D)
        good = count >= cfg.min_consistent
        keep[ys[good], xs[good]] = z[good]
        out.append(keep)
    return out


def _fuse_tsdf(
    views: list[DenseView], depths: list[np.ndarray], voxel: float, cfg: DenseConfig, show: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import open3d as o3d
    import open3d.core as o3c

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=[o3c.SizeVector([1]), o3c.SizeVector([1]), o3c.SizeVector([3])],
        voxel_size=voxel,
        block_resolution=8,
        block_count=100000,
    )
    for v, D in track(list(zip(views, depths, strict=True)), "TSDF fusion", show=show):
        if not (D > 0).any():
            continue
        dmax = float(D[D > 0].max()) * 1.05
        # from_numpy shares the arrays' memory: each is alive until integrate returns
        depth = o3d.t.geometry.Image(o3c.Tensor.from_numpy(np.ascontiguousarray(D, np.float32)))
        rgb = np.ascontiguousarray(v.image, np.float32) / 255
        color = o3d.t.geometry.Image(o3c.Tensor.from_numpy(rgb))
        K = o3c.Tensor.from_numpy(np.ascontiguousarray(v.K, np.float64))
        T = o3c.Tensor.from_numpy(np.ascontiguousarray(v.T_cam_site, np.float64))
        blocks = vbg.compute_unique_block_coordinates(depth, K, T, 1.0, dmax, cfg.trunc_voxels)
        vbg.integrate(blocks, depth, color, K, K, T, 1.0, dmax, cfg.trunc_voxels)
    mesh = vbg.extract_triangle_mesh(weight_threshold=1.0).to_legacy()
    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.triangles)
    C = (np.clip(np.asarray(mesh.vertex_colors), 0, 1) * 255).astype(np.uint8)
    return V, F, C


def depth_range(view: DenseView, pts_site: np.ndarray, margin: float) -> tuple[float, float]:
    """(near, far) z in the view's camera from its own sparse points: [p2 / margin,
    p98 × margin]; (0, 0) with fewer than 20 points (no range known)."""
    if len(pts_site) < 20:
        return 0.0, 0.0
    z = pts_site @ view.T_cam_site[2, :3] + view.T_cam_site[2, 3]  # points the view sees
    lo, hi = np.percentile(z, [2, 98])
    return float(lo / margin), float(hi * margin)


def median_gsd_m(views: list[DenseView], depths: list[np.ndarray]) -> float:
    vals = [
        np.median(D[D > 0]) / v.K[0, 0] for v, D in zip(views, depths, strict=True) if (D > 0).any()
    ]
    if not vals:
        raise UserError("dense stereo found no depth in any photo (too little texture or overlap)")
    return float(np.median(vals))


def run_dense(
    rec: pycolmap.Reconstruction,
    image_dir: Path,
    cfg: DenseConfig,
    *,
    show_progress: bool = True,
    work_dir: Path | None = None,
) -> DenseResult:
    """Dense geometry of `rec` (site frame) → raw mesh in the site frame: COLMAP
    PatchMatch when pycolmap has CUDA and `cfg.use_cuda == "auto"`, else the CPU
    PatchMatch MVS (`cfg.method == "patchmatch"`) or rectified-pair SGBM + TSDF."""
    if cfg.use_cuda == "auto" and patchmatch.cuda_available() and work_dir is not None:
        logger.info("dense: pycolmap has CUDA, using COLMAP PatchMatch stereo")
        return patchmatch.run_patch_match(rec, image_dir, work_dir, cfg)
    views = undistorted_views(rec, image_dir, cfg, show_progress=show_progress)
    names = [v.name for v in views]
    pts = np.array([p.xyz for p in rec.points3D.values()])
    by_name = {rec.image(i).name: rec.image(i) for i in rec.reg_image_ids()}
    seen = {n: {p.point3D_id for p in by_name[n].points2D if p.has_point3D()} for n in names}
    pid = {p: k for k, p in enumerate(rec.points3D.keys())}
    ranges = [depth_range(v, pts[[pid[p] for p in seen[v.name]]], cfg.depth_margin) for v in views]
    if cfg.method == "patchmatch":
        score = view_scores(rec, names, cfg)
        return mvs.run_mvs(views, score, ranges, cfg, show_progress=show_progress)
    pairs = choose_pairs(rec, names, cfg)
    if not pairs:
        raise UserError(
            "no photo pair with enough parallax for dense stereo: photos must be taken from "
            f"positions that see the wall under {cfg.min_angle_deg:.0f}-{cfg.max_angle_deg:.0f}° apart"
        )
    cv2.setNumThreads(cfg.num_threads)
    per_view: list[list[np.ndarray]] = [[] for _ in views]
    for a, b in track(pairs, "dense stereo (SGBM pairs)", show=show_progress):
        common = [pid[p] for p in seen[names[a]] & seen[names[b]]]
        D = pair_depth(views[a], views[b], pts[common], cfg)
        if D is not None:
            per_view[a].append(D)
    depths = [
        _merge(ds, cfg.consistency_rel) if ds else np.zeros(v.image.shape[:2], np.float32)
        for v, ds in zip(views, per_view, strict=True)
    ]
    for v, D in zip(views, depths, strict=True):
        # texture-less pixels (sky, over-exposed render): SGBM guesses there
        g = cv2.cvtColor(v.image, cv2.COLOR_RGB2GRAY).astype(np.float32)
        mu = cv2.blur(g, (7, 7))
        sd = np.sqrt(np.maximum(cv2.blur(g * g, (7, 7)) - mu * mu, 0))
        D[sd < cfg.min_texture] = 0
    for (lo, hi), D in zip(ranges, depths, strict=True):
        # sky and far background: outside the depth range of the view's own sparse points
        if hi > 0:
            D[(lo > D) | (hi < D)] = 0
    nb = [
        [b for a2, b in pairs if a2 == a] + [a2 for a2, b in pairs if b == a]
        for a in range(len(views))
    ]
    nb = [sorted(set(x)) for x in nb]
    depths = consistency_filter(views, depths, nb, cfg)
    n_px = int(sum((D > 0).sum() for D in depths))
    voxel = cfg.voxel_m or 1.5 * median_gsd_m(views, depths)
    logger.info("dense: %d pairs, %d depth px kept, voxel %.1f mm", len(pairs), n_px, voxel * 1e3)
    V, F, C = _fuse_tsdf(views, depths, voxel, cfg, show_progress)
    if len(F) == 0:
        raise UserError("dense fusion produced an empty mesh (depth maps disagree everywhere)")
    return DenseResult(
        vertices=V,
        faces=F,
        colors=C,
        voxel_m=voxel,
        n_pairs=len(pairs),
        n_depth_px=n_px,
        method="sgbm+tsdf",
    )
