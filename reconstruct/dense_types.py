"""Options, views and results of the dense step, shared by its three back-ends
(`dense.py`: SGBM preview; `mvs.py`: CPU PatchMatch; `patchmatch.py`: COLMAP's
CUDA PatchMatch), so that none of them imports another for its types.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

import numpy as np


class DenseMethod(StrEnum):
    """The CLI's names of `DenseConfig.method`."""

    sgbm = "sgbm"
    patchmatch = "patchmatch"


@dataclass(frozen=True, kw_only=True)
class MvsConfig:
    """Options of the CPU PatchMatch multi-view stereo (`reconstruct/mvs.py`)."""

    neighbours: int = 3
    """Source views per reference view (best by shared sparse points and angle)."""
    best_k: int = 2
    """Per-pixel cost: mean of the best `best_k` source views' costs (occlusion-robust)."""
    window_radius: int = 4
    """Half-size of the matching window, pixels at the working level."""
    window_step: int = 2
    """Sampling step inside the window (a 9×9 window read at 5×5 samples)."""
    sigma_color: float = 12.0
    """Bilateral weight: grey-level difference (0-255) to the centre pixel."""
    levels: int = 2
    """Image pyramid levels, coarse to fine (2: half resolution first, then full);
    the coarse level's larger footprint carries depth into texture-poor areas."""
    iterations_coarse: int = 3
    """Red-black sweeps at each coarser level."""
    iterations: int = 1
    """Red-black sweeps at full resolution (photometric)."""
    geom_iterations: int = 1
    """Sweeps at full resolution with the geometric-consistency term (needs every
    view's depth map first, so each doubles the fine cost)."""
    geom_sweeps: int = 1
    """Red-black sweeps in each geometric-consistency iteration."""
    geom_weight: float = 0.2
    """Weight of the reprojection error (px, capped at `geom_max_px`) in the cost."""
    geom_max_px: float = 3.0
    prior_weight: float = 0.0
    """Planar prior (ACMP): weight of its penalty in the cost of the geometric
    iterations (0: none). The prior is a plane per pixel from a Delaunay
    triangulation, in the image, of the confident depths of the photometric pass;
    where photo-consistency is flat (smooth coping, render) it decides."""
    prior_max_cost: float = 0.3
    """Depths with a photometric cost below this are the prior's vertices."""
    prior_step_px: int = 5
    """One vertex (the most confident depth) per cell of this many pixels."""
    prior_max_edge_px: float = 40.0
    """Triangles with a longer edge give no prior (no plane guessed across a large
    area without confident depth: a hole stays a hole)."""
    prior_depth_rel: float = 0.02
    """σ of the depth's relative distance to the prior plane."""
    prior_normal_deg: float = 10.0
    """σ of the normal's angle to the prior plane's."""
    max_cost: float = 0.6
    """Pixels whose final cost (1 − NCC, + geometric term) is above this get no depth."""
    min_texture: float = 1.0
    """Weighted grey-level standard deviation of the window (0-255) below which a
    pixel's own photo-consistency is meaningless: it takes the plane of its
    best-supported neighbour instead (see `flat_decay`)."""
    flat_decay: float = 0.01
    """Cost added per hop when a texture-less pixel takes a neighbour's plane: the
    depth reaches ~(max_cost - cost at the textured edge) / flat_decay hops of up to
    11 px into a flat area, then stops (a documented hole)."""
    fusion_min_views: int = 2
    """Other views that must agree with a depth for it to become a point."""
    fusion_neighbours: int = 3
    """Views each depth is checked against in the fusion (best by the sparse model,
    and the views that chose it as a source): more than the matching's `neighbours`
    lets a surface seen by several photos gather its support from all of them."""
    fusion_depth_rel: float = 0.01
    """Relative depth difference for two views to agree."""
    fusion_normal_deg: float = 20.0
    """Normal angle for two views to agree."""
    fusion_reproj_px: float = 2.0
    """Reprojection error for two views to agree."""
    mesh_cell_px: float = 2.0
    """Poisson octree cell, in depth-map pixels (median ground sample distance):
    the mesh's resolution follows the depth maps' sampling."""
    trim_cell: float = 2.5
    """Mesh vertices farther than this many cells from any fused point are removed
    (Poisson's filled-in hull: a hole stays a hole)."""
    max_memory_gb: float = 6.0
    """Refuse (with a message) when the depth maps would need more than this."""
    seed: int = 0


@dataclass(frozen=True, kw_only=True)
class DenseConfig:
    """Options of the dense step."""

    method: Literal["sgbm", "patchmatch"] = "sgbm"
    """sgbm: rectified-pair SGBM + TSDF (the fast preview); patchmatch: CPU
    PatchMatch MVS + fusion + screened Poisson (`reconstruct/mvs.py`)."""
    max_size_px: int = 1000
    """Long side of the images depth is computed on (cost grows with its square)."""
    neighbours: int = 2
    """Stereo partners per photo."""
    min_angle_deg: float = 4.0
    """Smallest triangulation angle of a partner (depth precision)."""
    max_angle_deg: float = 40.0
    """Largest (matching robustness)."""
    block_size: int = 5
    """SGBM window, pixels (odd)."""
    max_disparities: int = 384
    """Cap on the disparity search width, pixels (multiple of 16)."""
    min_consistent: int = 1
    """Other photos that must agree with a depth for it to be kept."""
    consistency_rel: float = 0.01
    """Relative depth difference for two photos to agree."""
    min_texture: float = 1.5
    """Local grey-level standard deviation (7×7, 0-255) below which a pixel has too
    little texture for its depth to be trusted (sky, blank render)."""
    depth_margin: float = 1.5
    """Depths beyond [p2 / margin, p98 × margin] of a photo's own sparse points are
    dropped (sky, far background)."""
    voxel_m: float | None = None
    """TSDF voxel, metres; None: 1.5 × the median ground sample distance."""
    trunc_voxels: float = 4.0
    """TSDF truncation, voxels."""
    use_cuda: Literal["auto", "never"] = "auto"
    """Use COLMAP PatchMatch when pycolmap has CUDA."""
    num_threads: int = 2
    mvs: MvsConfig = field(default_factory=MvsConfig)
    """Options of `method="patchmatch"`."""


@dataclass(frozen=True, kw_only=True)
class DenseView:
    """One photo at the dense resolution, undistorted."""

    name: str
    K: np.ndarray
    """(3, 3) pinhole intrinsics, OpenCV pixel convention."""
    T_cam_site: np.ndarray
    """(4, 4) site → camera."""
    image: np.ndarray
    """(H, W, 3) RGB uint8."""


@dataclass(frozen=True, kw_only=True)
class DenseResult:
    vertices: np.ndarray
    """(V, 3) float, metres, site frame."""
    faces: np.ndarray
    colors: np.ndarray
    """(V, 3) uint8."""
    voxel_m: float
    n_pairs: int
    n_depth_px: int
    """Depth pixels kept after the consistency filter (all views)."""
    method: str
    n_points: int = 0
    """Fused points (patchmatch), 0 for the TSDF path."""
    holes: tuple[str, ...] = ()
    """Photos left without depth, each with the reason (a documented hole)."""
