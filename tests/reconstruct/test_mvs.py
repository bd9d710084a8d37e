"""CPU PatchMatch MVS on a rendered scene with known geometry: a textured plane
(with a blank square in it) seen by five cameras; and its bad-input paths."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fortezza.errors import UserError
from reconstruct import mvs
from reconstruct.dense_types import DenseConfig, DenseView, MvsConfig

W, H, F = 160, 120, 150.0
PLANE_N = np.array([0.0, -0.25, -1.0]) / np.linalg.norm([0.0, -0.25, -1.0])
PLANE_P = np.array([0.0, 0.0, 4.0])  # a wall 4 m in front of the cameras, tilted
BLANK = 0.4  # a texture-less square of side 2 × BLANK m around the plane's centre


def _texture(X: np.ndarray, rng_phases: np.ndarray, faint: float) -> np.ndarray:
    """Band-limited random texture on the plane (grey 0-255); in the square the same
    texture `faint` times as strong (0: blank)."""
    g = np.zeros(X.shape[:-1])
    for fx, fy, ph in rng_phases:
        g += np.sin(fx * X[..., 0] + fy * X[..., 1] + ph)
    blank = (np.abs(X[..., 0]) < BLANK) & (np.abs(X[..., 1]) < BLANK)
    g = np.where(blank, 150 + 25 * faint * g, 128 + 25 * g)
    return np.clip(g, 0, 255)


def _scene(
    n: int = 5, faint: float = 0.0, noise: float = 0.0
) -> tuple[list[DenseView], np.ndarray]:
    """`n` views of the plane; `noise`: σ of Gaussian noise per image (grey levels)."""
    rng = np.random.default_rng(3)
    phases = np.column_stack(
        [rng.uniform(-40, 40, 40), rng.uniform(-40, 40, 40), rng.uniform(0, 6.3, 40)]
    )
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    views = []
    for i in range(n):
        c = np.array([0.35 * (i - (n - 1) / 2), 0.05 * (i % 2), 0.0])  # camera centre, site
        T = np.eye(4)
        T[:3, 3] = -c  # cameras looking along +z, translated: site → camera
        u, v = np.meshgrid(np.arange(W), np.arange(H))
        rays = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones_like(u, float)], -1)
        t = ((PLANE_P - c) @ PLANE_N) / (rays @ PLANE_N)
        X = c + t[..., None] * rays
        g = _texture(X, phases, faint)
        if noise:
            g = np.clip(g + rng.normal(0, noise, g.shape), 0, 255)
        g = g.astype(np.uint8)
        views.append(DenseView(name=f"v{i}", K=K, T_cam_site=T, image=np.dstack([g, g, g])))
    score = np.zeros((n, n))
    for a in range(n):
        for b in range(n):
            if a != b:
                score[a, b] = 1.0 / abs(a - b)
    return views, score


def _points(view: DenseView, depth: np.ndarray) -> np.ndarray:
    """(H, W, 3) site points of a depth map (cameras are translated only)."""
    c = -view.T_cam_site[:3, 3]
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - view.K[0, 2]) / F, (v - view.K[1, 2]) / F, np.ones_like(u, float)], -1)
    return c + depth[..., None] * rays


def _true_depth(view: DenseView) -> np.ndarray:
    c = -view.T_cam_site[:3, 3]
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - view.K[0, 2]) / F, (v - view.K[1, 2]) / F, np.ones_like(u, float)], -1)
    return ((PLANE_P - c) @ PLANE_N) / (rays @ PLANE_N)


CFG = MvsConfig(neighbours=3, levels=2, iterations_coarse=2, iterations=2, geom_iterations=1)


def test_patchmatch_depth_normals_fusion_and_mesh_on_a_rendered_plane():
    views, score = _scene()
    nb = mvs.choose_neighbours(score, CFG.neighbours)
    assert nb[0] == [1, 2, 3]
    ranges = [(2.0, 8.0)] * len(views)
    depths, normals = mvs.depth_maps(views, nb, ranges, CFG, show_progress=False)
    gsd = 4.0 / F  # 2.7 cm per pixel on the wall
    d, truth = depths[2], _true_depth(views[2])
    X = _points(views[2], truth)
    blank = (np.abs(X[..., 0]) < BLANK) & (np.abs(X[..., 1]) < BLANK)
    ok = d > 0
    assert ok[~blank].mean() > 0.7  # most of the textured wall (not the view's borders)
    rel = np.abs(d - truth) / truth
    assert np.median(rel[ok & ~blank]) < 0.003 and np.percentile(rel[ok & ~blank], 90) < 0.02
    cos = np.abs(normals[2][ok & ~blank] @ PLANE_N)
    assert np.median(cos) > 0.98  # normals follow the tilted plane
    P, N, C = mvs.fuse(views, depths, normals, nb, CFG, show_progress=False)
    assert len(P) > 10_000 and len(C) == len(P)
    off = np.abs((P - PLANE_P) @ PLANE_N)
    assert np.percentile(off, 95) < gsd  # fused points on the wall
    in_blank = (np.abs(P[:, 0]) < BLANK) & (np.abs(P[:, 1]) < BLANK)
    # the blank square: few points, carried in by propagation, still on the wall
    assert in_blank.sum() < 0.1 * len(P) and np.median(off[in_blank]) < gsd
    assert np.median(np.abs(N @ PLANE_N)) > 0.98
    # fusion against every other view (`fusion_neighbours`), not just the matching's
    # sources: agreeing pixels of more views merge into one point, so fewer points,
    # covering as much of the wall, still on it

    def cells(Q: np.ndarray) -> int:
        return len(np.unique(np.floor(Q[:, :2] / gsd).astype(np.int64), axis=0))

    P4, _, _ = mvs.fuse(
        views, depths, normals, mvs.choose_neighbours(score, 4), CFG, show_progress=False
    )
    assert cells(P4) >= 0.95 * cells(P)
    assert np.percentile(np.abs((P4 - PLANE_P) @ PLANE_N), 95) < gsd
    V, Fc, _ = mvs.poisson_mesh(P, N, C, 2 * gsd, CFG, threads=2)
    assert len(Fc) > 1000
    assert np.percentile(np.abs((V - PLANE_P) @ PLANE_N), 95) < 0.02
    # trimmed to the points: no Poisson hull far beyond the seen part of the wall
    assert np.abs(V[:, 0]).max() < np.abs(P[:, 0]).max() + 3 * 2 * gsd


def test_view_without_partner_is_a_reported_hole_and_memory_is_checked():
    views, score = _scene(3)
    score[2, :] = score[:, 2] = 0  # the third photo shares nothing
    cfg = DenseConfig(method="patchmatch", mvs=dataclasses.replace(CFG, neighbours=1, levels=1))
    r = mvs.run_mvs(views, score, [(2.0, 8.0)] * 3, cfg, show_progress=False)
    assert r.holes == ("v2: no partner photo with enough parallax and overlap",)
    assert len(r.faces) > 100
    big = dataclasses.replace(cfg, mvs=dataclasses.replace(cfg.mvs, max_memory_gb=1e-4))
    with pytest.raises(UserError, match="lower --dense-size"):
        mvs.run_mvs(views, score, [(2.0, 8.0)] * 3, big, show_progress=False)
    with pytest.raises(UserError, match="no photo has a stereo partner"):
        mvs.run_mvs(views, np.zeros((3, 3)), [(2.0, 8.0)] * 3, cfg, show_progress=False)


def test_planar_prior_spans_the_blank_square_and_steadies_a_faint_one():
    views, score = _scene()
    truth = _true_depth(views[2]).astype(np.float32)
    X = _points(views[2], truth)
    blank = (np.abs(X[..., 0]) < BLANK) & (np.abs(X[..., 1]) < BLANK)
    # confident depths everywhere but the blank square: the prior spans it with the
    # wall's plane; a 10 px limit on the triangles' edges leaves the square a hole
    cost = np.where(blank, 1.0, 0.1).astype(np.float32)
    cfg = dataclasses.replace(CFG, prior_weight=0.2)
    pz, pn = mvs.planar_prior(views[2].K, truth, cost, cfg)
    assert (pz[blank] > 0).mean() > 0.95
    assert np.abs(pz[blank] - truth[blank]).max() < 1e-3 * truth.max()
    assert np.abs(pn[blank] @ PLANE_N).min() > 0.999
    pz10, _ = mvs.planar_prior(
        views[2].K, truth, cost, dataclasses.replace(cfg, prior_max_edge_px=10.0)
    )
    assert (pz10[blank] > 0).mean() < 0.2
    # in the MVS, on a faint texture under noise (photo-consistency ambiguous, the
    # coping's case): the square's depth is nearer the wall, about as much of it kept
    views, score = _scene(faint=0.015, noise=3.0)
    nb = mvs.choose_neighbours(score, CFG.neighbours)
    ranges = [(2.0, 8.0)] * len(views)
    d0, _ = mvs.depth_maps(views, nb, ranges, CFG, show_progress=False)
    d1, _ = mvs.depth_maps(views, nb, ranges, cfg, show_progress=False)
    ok0, ok1 = d0[2] > 0, d1[2] > 0
    rel0, rel1 = (np.abs(d - truth) / truth for d in (d0[2], d1[2]))
    assert np.median(rel1[ok1 & blank]) < 0.8 * np.median(rel0[ok0 & blank])
    assert (ok1 & blank).sum() > 0.9 * (ok0 & blank).sum()
    assert np.median(rel1[ok1 & ~blank]) <= 1.05 * np.median(rel0[ok0 & ~blank])
    assert (ok1 & ~blank).sum() > 0.97 * (ok0 & ~blank).sum()
