"""The large preset's survey plan without rendering: which wall points each survey
photo sees (in frame, in front, facing it, not hidden by the wall itself, and near
enough to be resolved: within `MAX_RANGE_M`)."""

from __future__ import annotations

from functools import cache

import numpy as np
import open3d as o3d

from sample_site import geometry as geo
from sample_site.camera import Intrinsics, Shot, plan_shots
from sample_site.generate import PRESETS
from sample_site.layout import Layout, make_layout

MAX_RANGE_M = 15.0
"""Farther wall is seen at > 17 mm/px by the large preset's survey photos."""


@cache
def large_plan(seed: int = 0) -> tuple[Layout, tuple[Shot, ...]]:
    spec = PRESETS["large"]
    layout = make_layout("large", seed)
    shots = plan_shots(
        layout,
        survey_cam=("canon_eos_m_survey", Intrinsics.canon(spec.survey_scale)),
        monitor_cam=("canon_eos_m", Intrinsics.canon(spec.monitor_scale)),
    )
    return layout, tuple(shots)


def wall_grid(layout: Layout, step_m: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) points on the wall faces (0.3 m to 0.3 m under the top, `step_m` apart,
    off the corners), their (N, 3) outward normals and (N,) arc lengths s."""
    s_v = layout.vertex_s_m()
    s = np.arange(layout.s_min_m + 0.2, layout.s_max_m - 0.2, step_m)
    s = s[np.min(np.abs(s[:, None] - s_v[None, 1:-1]), axis=1) > 0.2]
    z = np.arange(0.3, layout.height_m - 0.3 + 1e-9, step_m)
    S, Z = np.meshgrid(s, z)
    pts = geo.surface_point(layout, S.ravel(), Z.ravel())
    n2 = np.array([geo.plan_normal(layout, float(v)) for v in S.ravel()])
    return pts, np.c_[n2, np.zeros(len(n2))], S.ravel()


@cache
def _wall_scene(seed: int) -> o3d.t.geometry.RaycastingScene:
    """The large preset's wall (10 cm rows) for occlusion tests."""
    scene = o3d.t.geometry.RaycastingScene()
    for p in geo.wall_parts(large_plan(seed)[0], row_step_m=0.1):
        scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(p.vertices)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(p.triangles)),
        )
    return scene


def seen(layout: Layout, shots: list[Shot], pts: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(len(shots), N) bool: point j is in photo i's frame, faces it and is not hidden
    (`layout`: the large preset's)."""
    scene = _wall_scene(layout.seed)
    out = np.zeros((len(shots), len(pts)), bool)
    for i, shot in enumerate(shots):
        intr = shot.intrinsics
        c = shot.T_site_camera[:3, 3]
        v = c - pts
        dist = np.linalg.norm(v, axis=1)
        z_cam = (pts - c) @ shot.T_site_camera[:3, 2]
        px = intr.project(shot.T_site_camera, pts)
        ok = (z_cam > 0.5) & (np.einsum("ij,ij->i", v, normals) > 0.2 * dist)
        ok &= dist < MAX_RANGE_M
        ok &= (px[:, 0] >= 0) & (px[:, 0] < intr.width) & (px[:, 1] >= 0) & (px[:, 1] < intr.height)
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            continue
        # Rays from the point (lifted off the face) to the camera: hidden if they hit.
        o = pts[idx] + 0.02 * normals[idx]
        d = (c - o) / np.linalg.norm(c - o, axis=1, keepdims=True)
        rays = np.c_[o, d].astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
        out[i, idx] = ~(hit < np.linalg.norm(c - o, axis=1) - 0.05)
    return out


@cache
def survey_visibility(seed: int = 0) -> tuple[tuple[Shot, ...], np.ndarray, np.ndarray]:
    """The survey shots, the wall grid's arc lengths s and which shot sees which point."""
    layout, shots = large_plan(seed)
    survey = tuple(s for s in shots if s.group == "survey")
    pts, normals, s = wall_grid(layout)
    return survey, s, seen(layout, list(survey), pts, normals)
