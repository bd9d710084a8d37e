"""Dense geometry with COLMAP's PatchMatch stereo, for CUDA builds of pycolmap.

Detected, never required (the PyPI wheels have no CUDA): `dense.run_dense` calls
it when `pycolmap.has_cuda`; the CPU path is `dense.py`. Frames: site frame.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pycolmap

from fortezza.errors import UserError
from reconstruct.dense_types import DenseConfig, DenseResult

logger = logging.getLogger(__name__)


def cuda_available() -> bool:
    return bool(getattr(pycolmap, "has_cuda", False))


def run_patch_match(
    rec: pycolmap.Reconstruction, image_dir: Path, work_dir: Path, cfg: DenseConfig
) -> DenseResult:
    """COLMAP PatchMatch stereo + fusion (CUDA builds of pycolmap only), Poisson mesh."""
    import shutil

    import open3d as o3d

    ws = work_dir / "mvs"
    shutil.rmtree(ws, ignore_errors=True)
    sparse = work_dir / "mvs_input"
    shutil.rmtree(sparse, ignore_errors=True)
    sparse.mkdir(parents=True)
    rec = pycolmap.Reconstruction(rec)  # a copy, cameras at the working images' size
    from PIL import Image

    scales: dict[int, float] = {}
    for img in rec.images.values():
        if img.camera_id not in scales:
            cam = rec.cameras[img.camera_id]
            with Image.open(image_dir / img.name) as im:
                w, h = im.size
            scales[img.camera_id] = w / cam.width
            cam.rescale(w, h)
            rec.cameras[img.camera_id] = cam
        if scales[img.camera_id] != 1.0:
            for pt in img.points2D:
                pt.xy = pt.xy * scales[img.camera_id]
    rec.write(sparse)
    uopts = pycolmap.UndistortCameraOptions()
    uopts.max_image_size = cfg.max_size_px
    pycolmap.undistort_images(ws, sparse, image_dir, undistort_options=uopts)
    pm = pycolmap.PatchMatchOptions()
    pm.max_image_size = cfg.max_size_px
    pm.geom_consistency = True
    pycolmap.patch_match_stereo(ws, options=pm)
    fused = ws / "fused.ply"
    pycolmap.stereo_fusion(fused, ws, options=pycolmap.StereoFusionOptions(), output_type="PLY")
    pcd = o3d.io.read_point_cloud(fused)
    if len(pcd.points) == 0:
        raise UserError("PatchMatch fusion produced no points")
    spacing = float(np.median(np.asarray(pcd.compute_nearest_neighbor_distance())))
    mesh, dens_v = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=11)
    dens = np.asarray(dens_v)
    mesh.remove_vertices_by_mask(dens < np.quantile(dens, 0.05))
    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.triangles)
    C = (np.clip(np.asarray(mesh.vertex_colors), 0, 1) * 255).astype(np.uint8)
    return DenseResult(
        vertices=V,
        faces=F,
        colors=C,
        voxel_m=2 * spacing,
        n_pairs=0,
        n_depth_px=len(pcd.points),
        method="colmap-patchmatch+poisson",
    )
