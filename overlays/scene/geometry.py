"""Geometry the scene overlays and the viewer share: tubes along polylines and the
orientation of a camera looking at a point."""

from __future__ import annotations

import numpy as np


def tube_mesh(
    points_m: np.ndarray, *, radius_m: float, sides: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """A closed-ring tube around a polyline.

    points_m: (N, 3) float, N >= 2, site frame. Returns (vertices (N*sides, 3) float32,
    faces (M, 3) uint32); rings are perpendicular to the local tangent.
    """
    pts = np.asarray(points_m, dtype=float)
    if len(pts) < 2:
        raise ValueError("tube_mesh: need at least two points")
    tangents = np.gradient(pts, axis=0)
    tangents /= np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-12)
    # A reference direction not parallel to the tangent, carried along the curve.
    ref = np.array([0.0, 0.0, 1.0])
    if abs(tangents[0] @ ref) > 0.9:
        ref = np.array([1.0, 0.0, 0.0])
    angles = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    rings = []
    for p, t in zip(pts, tangents, strict=True):
        u = np.cross(t, ref)
        if np.linalg.norm(u) < 1e-9:
            u = np.cross(t, [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(t, u)
        ref = u  # parallel transport keeps the rings from twisting
        rings.append(p + radius_m * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v))
    verts = np.concatenate(rings).astype(np.float32)
    faces = []
    for i in range(len(pts) - 1):
        for k in range(sides):
            a, b = i * sides + k, i * sides + (k + 1) % sides
            c, d = a + sides, b + sides
            faces += [(a, b, d), (a, d, c)]
    return verts, np.asarray(faces, dtype=np.uint32)


def look_at_axes(position: np.ndarray, look_at: np.ndarray) -> np.ndarray:
    """R_site_cam (3, 3) of an OpenCV camera (+z forward, +y down) at `position`
    looking at `look_at` with the site's z axis up in the image: its columns are the
    camera's right, down and forward directions in the site frame."""
    fwd = np.asarray(look_at, dtype=float) - np.asarray(position, dtype=float)
    fwd /= max(np.linalg.norm(fwd), 1e-12)
    up = np.array([0.0, 0.0, 1.0])
    if abs(fwd @ up) > 0.99:
        up = np.array([0.0, 1.0, 0.0])
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    return np.stack([right, down, fwd], axis=1)
