"""Mesh cleaning keeps the structure and the crack's gap, drops blobs; decimation fits the budget."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from reconstruct.mesh import MeshConfig, clean, decimate


def _grid(x0: float, x1: float, n: int, z: float = 0.0):
    xs, ys = np.meshgrid(np.linspace(x0, x1, n), np.linspace(0, 1, n))
    V = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)])
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    F = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    return V, F


def test_clean_keeps_both_lips_of_a_gap_and_drops_blobs():
    # two wall parts 1 cm apart (the crack), and a floating blob of 8 faces
    V1, F1 = _grid(0.0, 1.0, 60)
    V2, F2 = _grid(1.01, 2.0, 60)
    blob = o3d.geometry.TriangleMesh.create_octahedron(radius=0.01)
    Vb = np.asarray(blob.vertices) + [0.5, 0.5, 0.3]
    Fb = np.asarray(blob.triangles)
    V = np.concatenate([V1, V2, Vb])
    F = np.concatenate([F1, F2 + len(V1), Fb + len(V1) + len(V2)])
    C = np.full((len(V), 3), 128, np.uint8)
    V2c, F2c, _, removed = clean(V, F, C, voxel_m=0.02, cfg=MeshConfig())
    assert removed == 1
    assert len(F2c) == len(F1) + len(F2)
    xs = V2c[:, 0]
    assert not ((xs > 1.0 + 1e-9) & (xs < 1.01 - 1e-9)).any()  # the gap stays open


def test_spikes_removed_and_decimation_fits_budget():
    V, F = _grid(0.0, 1.0, 120)
    V = V.copy()
    V[5000, 2] = 0.5  # one vertex pulled out: its triangles become spikes
    C = np.full((len(V), 3), 100, np.uint8)
    Vc, Fc, Cc, _ = clean(V, F, C, voxel_m=0.01, cfg=MeshConfig(min_component_faces=10))
    assert np.abs(Vc[np.unique(Fc), 2]).max() < 1e-9
    Vd, Fd, Cd = decimate(Vc, Fc, Cc, 5000)
    assert len(Fd) <= 5000 and len(Fd) > 4000
    assert np.abs(Vd[:, 2]).max() < 1e-6  # a plane stays a plane
