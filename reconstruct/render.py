"""Render a (textured) mesh from a photo's camera by ray casting, headless.

Used to check the model against the photo it was built from (tests, docs
screenshots): no OpenGL context needed. Frames: mesh in the site frame;
`T_cam_site` maps site to camera; K in OpenCV pixels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import open3d as o3d


def mesh_scene(vertices: np.ndarray, faces: np.ndarray) -> o3d.t.geometry.RaycastingScene:
    """Open3D ray-casting scene of one triangle mesh: vertices (V, 3), faces (F, 3)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(faces, np.uint32)),
    )
    return scene


def render(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    T_cam_site: np.ndarray,
    size: tuple[int, int],
    *,
    uv: np.ndarray | None = None,
    texture: np.ndarray | None = None,
    vertex_colors: np.ndarray | None = None,
    background: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) RGB uint8 image and (H, W) depth (0 = no surface) of the mesh.

    uv: (V, 2) OBJ convention (v up) with texture (h, w, 3) RGB, or
    vertex_colors (V, 3) uint8; plain shading by normal when neither is given.
    """
    import open3d as o3d

    W, H = size
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    scene = mesh_scene(V, F)
    R, t = T_cam_site[:3, :3], T_cam_site[:3, 3]
    C = -R.T @ t
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ R
    rays = np.concatenate([np.broadcast_to(C, d.shape), d], -1).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
    tid = ans["primitive_ids"].numpy().astype(np.int64)
    hit = tid != scene.INVALID_ID
    b = ans["primitive_uvs"].numpy()[hit].astype(np.float64)
    w = np.column_stack([1 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]])
    fh = F[tid[hit]]
    img = np.full((H, W, 3), background, np.uint8)
    if uv is not None and texture is not None:
        th, tw = texture.shape[:2]
        st = (uv[fh] * w[..., None]).sum(1)
        x = np.clip(np.round(st[:, 0] * tw - 0.5), 0, tw - 1).astype(np.int64)
        y = np.clip(np.round((1 - st[:, 1]) * th - 0.5), 0, th - 1).astype(np.int64)
        img[hit] = texture[y, x]
    elif vertex_colors is not None:
        img[hit] = (vertex_colors[fh].astype(np.float64) * w[..., None]).sum(1).astype(np.uint8)
    else:
        n = ans["primitive_normals"].numpy()[hit]
        img[hit] = (np.abs(n @ R[2]) * 200 + 40).astype(np.uint8)[:, None]
    depth = np.zeros((H, W), np.float32)
    depth[hit] = ans["t_hit"].numpy()[hit]  # rays have unit camera z: t is the depth
    return img, depth
