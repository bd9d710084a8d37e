"""Meshes of the sample bastion: two rigid blocks split by a through crack,
marker plates glued on them, the terrain and the earth fill behind the parapet.

Every part is built in its block's own frame (= the site frame at the reference
epoch); the renderer moves the moving block's parts by `T_site_moving` of the
epoch, so the textures, indexed by per-vertex attributes, move with the block.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sample_site.layout import Layout, MarkerBlock, MarkerPlacement

WALL_THICKNESS_M = 1.5
PLATE_MARGIN = 0.25
"""White margin of a marker plate around the black square, as a fraction of its side."""
PLATE_THICKNESS_M = 0.003
ADHESIVE_M = 0.0015
"""Adhesive under the plate's proud points (covers the mesh's sub-mm facetting)."""


class Material(enum.IntEnum):
    WALL = 0  # attrs: (s_m, z_m) on the wall atlas
    CRACK = 1  # attrs: (depth_m, z_m) inside the crack
    TERRAIN = 2  # attrs: (x_m, y_m)
    GRASS_TOP = 3  # attrs: (x_m, y_m)
    PLATE = 4  # attrs: (x_m, y_m) in the marker frame
    PLATE_EDGE = 5
    STONE_CAP = 6  # attrs: (u_m, z_m)
    DEVICE = 7  # attrs: (albedo, 0): sensor housings


Block = Literal["stable", "moving", "static"]
"""What a part moves with: a marker block, or neither (terrain, fill)."""


@dataclass(frozen=True, kw_only=True)
class Part:
    name: str
    block: Block
    material: Material
    vertices: np.ndarray
    """(N, 3) float32, metres, block frame."""
    triangles: np.ndarray
    """(M, 3) uint32."""
    attrs: np.ndarray
    """(N, 2) float32, interpolated at hits (meaning per material)."""
    marker_id: int = -1


@dataclass(frozen=True, kw_only=True)
class MarkerPose:
    id: int
    size_m: float
    block: MarkerBlock
    T_block_marker: np.ndarray
    """4x4; marker frame: origin at the square's centre on the plate's face, x along
    the top edge, y up, z outward (towards the camera)."""

    def corners_block(self) -> np.ndarray:
        """(4, 3) TL, TR, BR, BL, metres, block frame."""
        h = self.size_m / 2
        c = np.array([[-h, h, 0, 1], [h, h, 0, 1], [h, -h, 0, 1], [-h, -h, 0, 1]], float)
        return (self.T_block_marker @ c.T).T[:, :3]


# --- the surface -----------------------------------------------------------------


def _plan(
    layout: Layout, s: np.ndarray, offset: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Plan points (x, y) of the wall line offset outward by `offset`, and the
    outward normal, for arc lengths s (mitred at every corner)."""
    a = np.radians(layout.flank_angle_deg)
    c = np.array([layout.corner_x_m, 0.0])
    d_b = np.array([np.cos(a), np.sin(a)])
    n_a = np.array([0.0, -1.0])
    n_b = np.array([d_b[1], -d_b[0]])
    # Vertices and faces: face A, face B, then the curtain's faces (large preset).
    verts = [np.array([layout.s_min_m, 0.0]), c, c + layout.flank_length_m * d_b]
    normals = [n_a, n_b]
    lengths = [layout.corner_x_m - layout.s_min_m, layout.flank_length_m]
    for q, length in zip(layout.curtain, layout.curtain_lengths_m(), strict=True):
        d = (np.asarray(q, float) - verts[-1]) / length
        verts.append(np.asarray(q, float))
        normals.append(np.array([d[1], -d[0]]))
        lengths.append(float(length))
    s = np.asarray(s, float)
    off = np.broadcast_to(np.asarray(offset, float), s.shape)
    # Offset vertices: the ends along their face's normal, corners on the mitre.
    ends = [verts[0] + off[..., None] * normals[0]]
    for k in range(1, len(verts) - 1):
        n0, n1 = normals[k - 1], normals[k]
        ends.append(verts[k] + off[..., None] * ((n0 + n1) / (1.0 + n0 @ n1)))
    ends.append(verts[-1] + off[..., None] * normals[-1])
    s_v = layout.vertex_s_m()
    face = np.searchsorted(s_v[1:-1], s, side="left")
    xy = np.zeros(s.shape + (2,))
    n = np.zeros(s.shape + (2,))
    for k in range(len(normals) - 1, -1, -1):
        t = ((s - s_v[k]) / lengths[k])[..., None]
        on = (face == k)[..., None]
        xy = np.where(on, ends[k] + t * (ends[k + 1] - ends[k]), xy)
        n = np.where(on, normals[k], n)
    return xy, n


def plan_normal(layout: Layout, s: float) -> np.ndarray:
    """(2,) outward normal of the face at arc length s."""
    return _plan(layout, np.array(s), 0.0)[1]


def _undulation(layout: Layout, s: np.ndarray, z: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng([layout.seed, 77])
    out = np.zeros(np.broadcast(s, z).shape)
    for _ in range(5):
        ls, lz = rng.uniform(1.2, 4.0), rng.uniform(1.0, 3.5)
        ps, pz = rng.uniform(0, 2 * np.pi, 2)
        out += (
            rng.uniform(0.3, 1.0)
            * np.sin(2 * np.pi * s / ls + ps)
            * np.sin(2 * np.pi * z / lz + pz)
        )
    out *= layout.undulation_m / 2.5
    # Vanishes at the corner, the ends and the foot so that edges meet cleanly.
    ramp = lambda d: np.clip(d / 0.6, 0.0, 1.0) ** 2  # noqa: E731
    taper = ramp(np.abs(s - layout.corner_x_m)) * ramp(s - layout.s_min_m)
    for s_corner in layout.vertex_s_m()[2:-1]:  # the curtain's corners (large preset)
        taper = taper * ramp(np.abs(s - s_corner))
    taper = taper * ramp(layout.s_max_m - s) * ramp(z)
    return out * taper


def surface_point(layout: Layout, s: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Points (..., 3) of the wall face at (s, z), metres, site frame (reference)."""
    s, z = np.broadcast_arrays(np.asarray(s, float), np.asarray(z, float))
    xy, n = _plan(layout, s, layout.setback_m(z))
    xy = xy + n * _undulation(layout, s, z)[..., None]
    return np.concatenate([xy, z[..., None]], axis=-1)


# --- meshes ----------------------------------------------------------------------


def _grid_triangles(n_rows: int, n_cols: int) -> np.ndarray:
    idx = np.arange(n_rows * n_cols).reshape(n_rows, n_cols)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.uint32)


def _fractions(length_m: float, spacing_m: float) -> np.ndarray:
    """Column fractions in [0, 1], dense (mm) near 0 where the crack edge is."""
    near = np.array([0.0, 0.0015, 0.004, 0.008, 0.015, 0.03, 0.06, 0.1])
    far = np.arange(0.2, length_m, spacing_m)
    return np.unique(np.concatenate([near, far, [length_m]]) / length_m)


def _flip_if_needed(tris: np.ndarray, verts: np.ndarray, outward: np.ndarray) -> np.ndarray:
    v = verts[tris]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return tris if np.mean(np.sum(n * outward, axis=1)) > 0 else tris[:, ::-1].copy()


def _grid_part(
    name: str,
    block: Block,
    material: Material,
    points: np.ndarray,
    attrs: np.ndarray,
    outward: np.ndarray | Sequence[float],
) -> Part:
    """A part meshing a (rows, cols, 3) grid of points (block frame) with (rows, cols,
    2) vertex attributes, its triangles facing `outward` (3, or one per vertex)."""
    rows, cols = points.shape[:2]
    P = points.reshape(-1, 3)
    tris = _grid_triangles(rows, cols)
    out = np.asarray(outward, float)
    tris = _flip_if_needed(tris, P, out.reshape(-1, 3)[tris[:, 0]] if out.ndim > 1 else out)
    return Part(
        name=name,
        block=block,
        material=material,
        vertices=P.astype(np.float32),
        triangles=tris,
        attrs=attrs.reshape(-1, 2).astype(np.float32),
    )


def _through_wall(layout: Layout, s: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(len(s), 2, 3): the wall face at (s, z) and the back of the wall behind it."""
    front = surface_point(layout, s, z)
    back_xy, _ = _plan(layout, s, -WALL_THICKNESS_M)
    return np.stack([front, np.concatenate([back_xy, z[:, None]], 1)], 1)


def wall_parts(layout: Layout, *, row_step_m: float = 0.004) -> list[Part]:
    """Front faces, crack faces, coping and end caps of both blocks."""
    z = np.arange(0.0, layout.height_m + 1e-9, row_step_m)
    z[-1] = layout.height_m
    sc, w = layout.crack_at(z)
    edge_st, edge_mv = sc - w / 2, sc + w / 2
    parts: list[Part] = []

    # Stable block: s from the crack edge back to the west end.
    f = _fractions(float(np.mean(edge_st)) - layout.s_min_m, 0.1)
    S = edge_st[:, None] - (edge_st[:, None] - layout.s_min_m) * f[None, :]
    S = S[:, ::-1]
    # Moving block: edge → corner (dense at the edge), then face B.
    f2 = _fractions(layout.corner_x_m - float(np.mean(edge_mv)), 0.1)
    fb = np.arange(0.1, layout.flank_length_m, 0.1) / layout.flank_length_m
    # The curtain's faces (large preset), a column every 0.1 m and one on each corner.
    s_v = layout.vertex_s_m()
    curtain = [
        s_v[k] + np.r_[np.arange(0.1, s_v[k + 1] - s_v[k], 0.1), s_v[k + 1] - s_v[k]]
        for k in range(2, len(s_v) - 1)
    ]
    S2 = np.concatenate(
        [
            edge_mv[:, None] + (layout.corner_x_m - edge_mv[:, None]) * f2[None, :],
            layout.corner_x_m
            + layout.flank_length_m * np.broadcast_to(np.r_[fb, 1.0], (len(z), len(fb) + 1)),
            *(np.broadcast_to(c, (len(z), len(c))) for c in curtain),
        ],
        axis=1,
    )
    fronts: tuple[tuple[str, Block, np.ndarray], ...] = (
        ("front_stable", "stable", S),
        ("front_moving", "moving", S2),
    )
    for name, block, Sg in fronts:
        Z = np.broadcast_to(z[:, None], Sg.shape)
        P = surface_point(layout, Sg, Z)
        out = np.zeros_like(P)
        out[..., 1] = -1.0
        parts.append(_grid_part(name, block, Material.WALL, P, np.stack([Sg, Z], -1), out))

    # Crack faces: each edge extruded straight into the wall (through crack).
    depths = np.array([0.0, 0.004, 0.01, 0.025, 0.06, 0.15, 0.4, WALL_THICKNESS_M])
    faces: tuple[tuple[str, Block, np.ndarray, float], ...] = (
        ("crack_stable", "stable", edge_st, 1.0),
        ("crack_moving", "moving", edge_mv, -1.0),
    )
    for name, block, edge, sign in faces:
        front = surface_point(layout, edge, z)
        _, n = _plan(layout, edge, 0.0)
        n3 = np.concatenate([n, np.zeros((len(z), 1))], 1)
        P = front[:, None, :] - depths[None, :, None] * n3[:, None, :]
        D, Z = np.meshgrid(depths, z)
        parts.append(
            _grid_part(name, block, Material.CRACK, P, np.stack([D, Z], -1), [sign, 0.0, 0.0])
        )

    # Coping (top of the parapet), cut by the crack.
    H = layout.height_m
    tops: tuple[tuple[str, Block, float, float], ...] = (
        ("top_stable", "stable", layout.s_min_m, float(edge_st[-1])),
        ("top_moving", "moving", float(edge_mv[-1]), layout.s_max_m),
    )
    for name, block, s_a, s_b in tops:
        s = np.unique(
            np.r_[
                np.arange(s_a, s_b, 0.1),
                s_b,
                layout.corner_x_m if s_a < layout.corner_x_m < s_b else s_b,
                layout.vertex_s_m()[2:-1],  # the curtain's corners (large preset)
            ]
        )
        P = _through_wall(layout, s, np.full_like(s, H))
        parts.append(_grid_part(name, block, Material.STONE_CAP, P, P[..., :2], [0.0, 0.0, 1.0]))

    # End caps (the wall is cut off beyond the bastion).
    ends: tuple[tuple[str, Block, float, float], ...] = (
        ("end_west", "stable", layout.s_min_m, -1.0),
        ("end_east", "moving", layout.s_max_m, 1.0),
    )
    for name, block, s_end, out_sign in ends:
        zz = np.linspace(0, H, 14)
        P = _through_wall(layout, np.full_like(zz, s_end), zz)
        outward = np.cross(P[0, 1] - P[0, 0], [0, 0, 1.0]) * out_sign
        attrs = np.stack([np.broadcast_to([0.0, WALL_THICKNESS_M], (len(zz), 2)), P[..., 2]], -1)
        parts.append(_grid_part(name, block, Material.STONE_CAP, P, attrs, outward))
    return parts


def ground_parts(layout: Layout) -> list[Part]:
    """Terrain in front (z = 0) and the earth fill behind the parapet."""
    xs = np.linspace(-60, 60, 25)
    if layout.curtain:  # 60 m beyond its east end too, every 5 m
        x_end = float(np.ceil(layout.curtain[-1][0] / 5) * 5 + 60)
        xs = np.linspace(-60, x_end, int(round((x_end + 60) / 5)) + 1)
    ys = np.linspace(-60, 12, 19)
    X, Y = np.meshgrid(xs, ys)
    # A gentle fall away from the wall so that the ground is not a perfect plane.
    Zt = -0.015 * np.clip(-Y - 3.0, 0, None)
    P = np.stack([X, Y, Zt], -1)
    terrain = _grid_part("terrain", "static", Material.TERRAIN, P, P[..., :2], [0, 0, 1.0])
    H = layout.height_m - 0.03
    s = np.array([layout.s_min_m, layout.corner_x_m, layout.s_max_m])
    back_xy, _ = _plan(layout, s, -WALL_THICKNESS_M + 0.02)
    far = 40.0
    poly = np.array(
        [back_xy[0], back_xy[1], back_xy[2], [back_xy[2][0], far], [back_xy[0][0], far]]
    )
    P = np.concatenate([poly, np.full((5, 1), H)], 1)
    tris = np.array([[4, 0, 1], [4, 1, 2], [4, 2, 3]], np.uint32)
    if layout.curtain:
        # The curtain runs east: a strip of quads from its back line to y = far.
        s = layout.vertex_s_m()
        back_xy, _ = _plan(layout, s, -WALL_THICKNESS_M + 0.02)
        poly = np.concatenate([back_xy, np.c_[back_xy[:, 0], np.full(len(s), far)]])
        P = np.concatenate([poly, np.full((len(poly), 1), H)], 1)
        m = len(s)
        tris = np.array(
            [t for i in range(m - 1) for t in ((i, i + 1, m + i + 1), (i, m + i + 1, m + i))],
            np.uint32,
        )
    tris = _flip_if_needed(tris, P, np.array([0, 0, 1.0]))
    fill = Part(
        name="terreplein",
        block="static",
        material=Material.GRASS_TOP,
        vertices=P.astype(np.float32),
        triangles=tris,
        attrs=P[:, :2].astype(np.float32),
    )
    return [terrain, fill]


# --- markers ---------------------------------------------------------------------


def place_markers(layout: Layout) -> list[MarkerPose]:
    """Glue each marker plate on its block: the plate rests on the highest bumps
    of the surface under it, its top edge level up to the hand roll."""
    return [_place_one(layout, m) for m in layout.markers]


def _place_one(layout: Layout, m: MarkerPlacement) -> MarkerPose:
    c0 = surface_point(layout, np.array(m.s_m), np.array(m.z_m))
    half = m.size_m * (0.5 + PLATE_MARGIN)
    # Sample the surface densely over the plate's footprint to fit its plane
    # (the mesh interpolates the same surface to well under a millimetre).
    g = np.linspace(-half, half, 13)
    ds, dz = np.meshgrid(g, g)
    hits = surface_point(layout, m.s_m + ds.ravel(), m.z_m + dz.ravel())
    _, n_plan = _plan(layout, np.array(m.s_m), 0.0)
    n0 = np.r_[n_plan, 0.0]
    centroid = hits.mean(0)
    _, _, vt = np.linalg.svd(hits - centroid)
    n = vt[2] if vt[2] @ n0 > 0 else -vt[2]
    # Level top edge, then the hand-glued roll about the normal.
    x = np.cross([0.0, 0.0, 1.0], n)
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    r = np.radians(m.roll_deg)
    x, y = np.cos(r) * x + np.sin(r) * y, -np.sin(r) * x + np.cos(r) * y
    height = (hits - centroid) @ n
    back = centroid + n * (height.max() + ADHESIVE_M)  # adhesive on the proud points
    origin = back + n * PLATE_THICKNESS_M
    # Centre the square on its nominal point (projected on the plate plane).
    d = c0 - origin
    origin = origin + d - (d @ n) * n
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, n, origin
    return MarkerPose(id=m.id, size_m=m.size_m, block=m.block, T_block_marker=T)


def plate_parts(poses: list[MarkerPose]) -> list[Part]:
    """A printed plate per marker: front face (marker coords as attrs) + edges."""
    parts = []
    for mp in poses:
        h = mp.size_m * (0.5 + PLATE_MARGIN)
        sq = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
        front = np.c_[sq, np.zeros(4), np.ones(4)]
        back = np.c_[sq, np.full(4, -PLATE_THICKNESS_M - 0.01), np.ones(4)]
        T = mp.T_block_marker
        F = (T @ front.T).T[:, :3]
        B = (T @ back.T).T[:, :3]
        tris = np.array([[0, 3, 2], [0, 2, 1]], np.uint32)
        tris = _flip_if_needed(tris, F, T[:3, 2])
        parts.append(
            Part(
                name=f"plate_{mp.id}",
                block=mp.block,
                material=Material.PLATE,
                vertices=F.astype(np.float32),
                triangles=tris,
                attrs=sq.astype(np.float32),
                marker_id=mp.id,
            )
        )
        V = np.concatenate([F, B])
        quads: list[list[int]] = []
        for i in range(4):
            j = (i + 1) % 4
            quads += [[i, j, 4 + j], [i, 4 + j, 4 + i]]
        side = np.array(quads, np.uint32)
        parts.append(
            Part(
                name=f"plate_edge_{mp.id}",
                block=mp.block,
                material=Material.PLATE_EDGE,
                vertices=V.astype(np.float32),
                triangles=side,
                attrs=np.zeros((8, 2), np.float32),
                marker_id=mp.id,
            )
        )
    return parts


def transformed(part: Part, T: np.ndarray) -> Part:
    v = part.vertices.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    return dataclasses.replace(part, vertices=v.astype(np.float32))


def _box(
    layout: Layout,
    name: str,
    block: Block,
    s_m: float,
    z_m: float,
    size_m: tuple[float, float, float],
    albedo: float,
    *,
    standoff_m: float = 0.0,
) -> Part:
    """A housing on the wall: (along, up, out) sizes, its back 1 cm into the masonry."""
    c = surface_point(layout, np.array(s_m), np.array(z_m))
    _, n_plan = _plan(layout, np.array(s_m), 0.0)
    n = np.r_[n_plan, 0.0]
    x = np.cross([0.0, 0.0, 1.0], n)
    y = np.array([0.0, 0.0, 1.0])
    a, b, d = size_m
    V = np.array(
        [
            c + i * x + j * y + k * n
            for k in (-0.01 + standoff_m, standoff_m + d)
            for j in (-b / 2, b / 2)
            for i in (-a / 2, a / 2)
        ]
    )
    # Vertex index = 4 * out + 2 * up + along.
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = np.array([t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))], np.uint32)
    attrs = np.tile([[albedo, 0.0]], (8, 1))
    return Part(
        name=name,
        block=block,
        material=Material.DEVICE,
        vertices=V.astype(np.float32),
        triangles=tris,
        attrs=attrs.astype(np.float32),
    )


def device_parts(layout: Layout) -> list[Part]:
    """Sensor housings: thermo-hygrometer, crackmeter (body on the stable lip, rod
    and anchor on the moving one, across the gap) and tiltmeter."""
    parts = []
    for s in layout.sensors:
        if s.kind == "temperature_humidity":
            parts.append(_box(layout, "TH1", "stable", s.s_m, s.z_m, (0.08, 0.12, 0.05), 0.72))
        elif s.kind == "tiltmeter":
            parts.append(_box(layout, "TL1", "moving", s.s_m, s.z_m, (0.1, 0.1, 0.06), 0.3))
        else:
            sc, w = layout.crack_at(s.z_m)
            lip_s, lip_m = float(sc - w / 2), float(sc + w / 2)
            parts.append(
                _box(layout, "CM1_body", "stable", lip_s - 0.1, s.z_m, (0.16, 0.035, 0.035), 0.55)
            )
            parts.append(
                _box(layout, "CM1_anchor", "moving", lip_m + 0.06, s.z_m, (0.03, 0.04, 0.035), 0.55)
            )
            rod = _box(
                layout,
                "CM1_rod",
                "moving",
                (lip_s - 0.04 + lip_m + 0.06) / 2,
                s.z_m,
                (lip_m + 0.1 - lip_s, 0.008, 0.008),
                0.65,
                standoff_m=0.014,
            )
            parts.append(rod)
    return parts
