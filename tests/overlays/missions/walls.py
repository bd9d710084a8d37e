"""Test worlds for the mission's checks against the model: a wall, and a wall with a
buttress in the way (site frame, metres; the synthetic site's wall is the plane y = 0
with its markers on the south face, normal −y)."""

from __future__ import annotations

import numpy as np
import trimesh

from fortezza.site import SiteFolder


def box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> trimesh.Trimesh:
    lo_, hi_ = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(
        extents=hi_ - lo_, transform=trimesh.transformations.translation_matrix((lo_ + hi_) / 2)
    )


WALL = ((-6.0, 0.0, 0.0), (6.0, 1.0, 6.0))
"""The synthetic site's wall: 12 m long, 1 m thick, 6 m high, south face at y = 0."""


def write_model(site: SiteFolder, *parts: trimesh.Trimesh) -> trimesh.Trimesh:
    """model/mesh_full.ply of the wall (and any other parts), as reconstruct writes it."""
    mesh = trimesh.util.concatenate([box(*WALL), *parts])
    site.model_dir.mkdir(parents=True, exist_ok=True)
    mesh.export(site.model_dir / "mesh_full.ply")
    return mesh
