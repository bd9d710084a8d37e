"""Section plane: the model cut by a plane, texture kept, and the section outline.

Clipping runs in Python on the web-budget mesh (viser has no clipping planes): the
triangles on the far side are dropped, the ones crossing the plane are split with
their UVs interpolated, so the cut edge is exact rather than ragged.
"""

from __future__ import annotations

import numpy as np
import trimesh


def clip_mesh(
    mesh: trimesh.Trimesh, origin: np.ndarray, normal: np.ndarray
) -> trimesh.Trimesh | None:
    """The part of `mesh` on the side `normal` points to; None when nothing is left.

    origin, normal: (3,) site frame, metres. UVs and the material are carried over
    when the mesh is textured.
    """
    n = np.asarray(normal, dtype=float)
    n = n / max(np.linalg.norm(n), 1e-12)
    V = np.asarray(mesh.vertices, dtype=float)
    F = np.asarray(mesh.faces)
    visual = mesh.visual
    texture = (
        visual
        if isinstance(visual, trimesh.visual.TextureVisuals) and visual.uv is not None
        else None
    )
    UV = np.asarray(texture.uv, dtype=float) if texture is not None else np.zeros((len(V), 2))

    d = (V - np.asarray(origin, dtype=float)) @ n
    inside = d[F] >= 0
    count = inside.sum(axis=1)
    keep = F[count == 3]
    cross = np.flatnonzero((count == 1) | (count == 2))

    new_v: list[np.ndarray] = [V]
    new_uv: list[np.ndarray] = [UV]
    new_f: list[np.ndarray] = [keep]
    base = len(V)
    if len(cross):
        f = F[cross]
        ins = inside[cross]
        # Rotate each face so the vertex alone on its side comes first.
        lone_inside = ins.sum(axis=1) == 1
        lone_mask = np.where(lone_inside[:, None], ins, ~ins)
        shift = np.argmax(lone_mask, axis=1)
        idx = (shift[:, None] + np.arange(3)[None]) % 3
        f = np.take_along_axis(f, idx, axis=1)
        a, b, c = f[:, 0], f[:, 1], f[:, 2]

        def cut(i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            t = (d[i] / (d[i] - d[j]))[:, None]
            return V[i] + t * (V[j] - V[i]), UV[i] + t * (UV[j] - UV[i])

        pab, uab = cut(a, b)
        pac, uac = cut(a, c)
        m = len(f)
        i_ab = base + np.arange(m)
        i_ac = base + m + np.arange(m)
        new_v += [pab, pac]
        new_uv += [uab, uac]
        li = lone_inside
        # Lone vertex inside: one triangle (a, ab, ac).
        new_f.append(np.stack([a[li], i_ab[li], i_ac[li]], axis=1))
        # Lone vertex outside: quad (ab, b, c, ac) as two triangles.
        lo = ~li
        new_f.append(np.stack([i_ab[lo], b[lo], c[lo]], axis=1))
        new_f.append(np.stack([i_ab[lo], c[lo], i_ac[lo]], axis=1))
    faces = np.concatenate([x.reshape(-1, 3) for x in new_f]).astype(np.int64)
    if not len(faces):
        return None
    verts = np.concatenate(new_v)
    out = trimesh.Trimesh(verts, faces, process=False)
    if texture is not None:
        out.visual = trimesh.visual.TextureVisuals(
            uv=np.concatenate(new_uv), material=texture.material
        )
    elif isinstance(visual, trimesh.visual.ColorVisuals):
        out.visual = trimesh.visual.ColorVisuals(out, face_colors=[200, 190, 175, 255])
    out.remove_unreferenced_vertices()
    return out


def section_outline(mesh: trimesh.Trimesh, origin: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Segments where the plane cuts the surface, (S, 2, 3) metres, site frame."""
    lines = trimesh.intersections.mesh_plane(
        mesh, plane_normal=np.asarray(normal, dtype=float), plane_origin=np.asarray(origin)
    )
    return np.asarray(lines, dtype=float).reshape(-1, 2, 3)
