"""Step 5: clean the fused mesh and decimate it to a web budget.

Frames: site frame, metres.

Cleaning removes what fusion leaves that is not the structure: small connected
pieces (floating blobs from mismatched pixels), over-long "spike" triangles,
degenerate and duplicated elements. No hole filling and no smoothing: a crack's
gap is geometry the engineer wants to see, and both would close it. Quadric
decimation keeps sharp edges (the crack's lips) better than vertex clustering.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class MeshConfig:
    """Cleaning and decimation."""

    web_faces: int = 100_000
    """Face budget of the web mesh (mesh.glb, mesh.obj). 100k faces with a 2k JPEG
    texture draw their first frame in ~3.5 s in a browser without a GPU, 300k with
    the 4k PNG in ~7 s (docs/bench/viewer.md); mesh_full.ply keeps every face."""
    min_component_faces: int = 500
    """Connected pieces smaller than this are removed..."""
    min_component_fraction: float = 0.01
    """...and so are pieces below this fraction of the largest one."""
    max_edge_voxels: float = 4.0
    """Triangles with an edge longer than this many voxels are spikes."""


@dataclass(frozen=True, kw_only=True)
class MeshResult:
    full_vertices: np.ndarray
    full_faces: np.ndarray
    full_colors: np.ndarray
    web_vertices: np.ndarray
    web_faces: np.ndarray
    web_colors: np.ndarray
    removed_components: int


def _o3d_mesh(V: np.ndarray, F: np.ndarray, C: np.ndarray | None):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(V, np.float64)),
        o3d.utility.Vector3iVector(np.asarray(F, np.int32)),
    )
    if C is not None:
        m.vertex_colors = o3d.utility.Vector3dVector(np.asarray(C, np.float64) / 255)
    return m


def _arrays(m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    V = np.asarray(m.vertices).astype(np.float64)
    F = np.asarray(m.triangles).astype(np.int64)
    C = (
        (np.clip(np.asarray(m.vertex_colors), 0, 1) * 255).round().astype(np.uint8)
        if m.has_vertex_colors()
        else np.full((len(V), 3), 180, np.uint8)
    )
    return V, F, C


def clean(V: np.ndarray, F: np.ndarray, C: np.ndarray, voxel_m: float, cfg: MeshConfig):
    """Remove spikes, tiny pieces, degenerate/duplicate elements; returns (V, F, C, n_removed)."""
    m = _o3d_mesh(V, F, C)
    m.remove_duplicated_vertices()
    m.remove_degenerate_triangles()
    m.remove_duplicated_triangles()
    V2, F2 = np.asarray(m.vertices), np.asarray(m.triangles)
    e = np.linalg.norm(V2[F2] - V2[np.roll(F2, 1, axis=1)], axis=2).max(1)
    spikes = e > cfg.max_edge_voxels * voxel_m
    if spikes.any():
        m.remove_triangles_by_mask(spikes)
    labels, counts, _ = m.cluster_connected_triangles()
    labels, counts = np.asarray(labels), np.asarray(counts)
    if len(counts):
        small = (counts < cfg.min_component_faces) | (
            counts < cfg.min_component_fraction * counts.max()
        )
        if small.all():  # keep at least the largest piece
            small[np.argmax(counts)] = False
        m.remove_triangles_by_mask(small[labels])
        removed = int(small.sum())
    else:
        removed = 0
    m.remove_unreferenced_vertices()
    return (*_arrays(m), removed)


def decimate(V: np.ndarray, F: np.ndarray, C: np.ndarray, faces: int):
    """Quadric decimation to at most `faces` faces (unchanged when already under)."""
    if len(F) <= faces:
        return V, F, C
    m = _o3d_mesh(V, F, C).simplify_quadric_decimation(target_number_of_triangles=faces)
    m.remove_degenerate_triangles()
    m.remove_unreferenced_vertices()
    return _arrays(m)


def run_mesh(
    V: np.ndarray, F: np.ndarray, C: np.ndarray, voxel_m: float, cfg: MeshConfig
) -> MeshResult:
    Vf, Ff, Cf, removed = clean(V, F, C, voxel_m, cfg)
    Vw, Fw, Cw = decimate(Vf, Ff, Cf, cfg.web_faces)
    logger.info(
        "mesh: %d → %d faces after cleaning (%d pieces removed), web %d",
        len(F),
        len(Ff),
        removed,
        len(Fw),
    )
    return MeshResult(
        full_vertices=Vf,
        full_faces=Ff,
        full_colors=Cf,
        web_vertices=Vw,
        web_faces=Fw,
        web_colors=Cw,
        removed_components=removed,
    )
