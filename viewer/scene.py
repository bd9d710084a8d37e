"""The model: `model/mesh.glb` loaded and checked, the camera framing it, and surface
queries (ray casting for the measure tool, closest point + normal for overlays).

Frames: the GLB's coordinates are the site frame (metres, z up), as reconstruct
writes them; viser's world frame is set to the same, z up.
"""

from __future__ import annotations

import io
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from fortezza.errors import UserError
from fortezza.site import SiteFolder
from overlays.scene.geometry import look_at_axes

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SiteModel:
    """The web-budget textured mesh of a site."""

    path: Path
    glb: bytes
    """The GLB as served to browsers."""
    mesh: trimesh.Trimesh
    """All geometry in one mesh, site frame (for ray casting and sections)."""
    textured: bool
    """False when the GLB carries no texture image (drawn in a flat colour)."""

    @property
    def bounds_site_m(self) -> np.ndarray:
        """(2, 3) min and max corner, metres."""
        return np.asarray(self.mesh.bounds, dtype=float)

    @property
    def centre_site_m(self) -> np.ndarray:
        return self.bounds_site_m.mean(axis=0)

    @property
    def size_m(self) -> float:
        """Diagonal of the bounding box, metres."""
        return float(np.linalg.norm(np.ptp(self.bounds_site_m, axis=0)))


def _has_texture(mesh: trimesh.Trimesh) -> bool:
    visual = mesh.visual
    if not isinstance(visual, trimesh.visual.TextureVisuals) or visual.uv is None:
        return False
    mat = visual.material
    image = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
    return image is not None


def load_model(site: SiteFolder) -> SiteModel:
    """Read and check `model/mesh.glb`; raises `UserError` saying what to do."""
    path = site.model_dir / "mesh.glb"
    if not path.is_file():
        raise UserError(
            f"{path}: no model yet. Build it with `fortezza process {site.root}` "
            f"(or `fortezza reconstruct {site.root}`), then run the viewer again."
        )
    glb = path.read_bytes()
    if len(glb) < 20 or glb[:4] != b"glTF":
        raise UserError(
            f"{path}: not a GLB file (corrupt or truncated). Rebuild it with "
            f"`fortezza reconstruct {site.root} --force`."
        )
    try:
        scene = trimesh.load_scene(io.BytesIO(glb), file_type="glb")
    except Exception as e:  # trimesh raises many types on malformed glTF
        raise UserError(
            f"{path}: cannot be read as glTF ({type(e).__name__}: {e}). Rebuild it with "
            f"`fortezza reconstruct {site.root} --force`."
        ) from None
    meshes = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not meshes:
        raise UserError(f"{path}: the GLB holds no triangles. Rebuild the model.")
    textured = all(_has_texture(m) for m in meshes)
    mesh = meshes[0]
    if len(meshes) > 1:
        joined = trimesh.util.concatenate(meshes)
        assert isinstance(joined, trimesh.Trimesh)  # typed Geometry; Trimeshes give one Trimesh
        mesh = joined
    if not textured:
        logger.warning(
            "%s: the model has no texture; it is drawn in a flat colour "
            "(rebuild with `fortezza reconstruct --force` to texture it)",
            path,
        )
    return SiteModel(path=path, glb=glb, mesh=mesh, textured=textured)


@dataclass(frozen=True, kw_only=True)
class CameraPose:
    """A browser camera: where it is and what it looks at, site frame."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    fov_rad: float = math.radians(50.0)


def main_view_direction(mesh: trimesh.Trimesh) -> np.ndarray:
    """Horizontal unit vector pointing from the model towards the viewer that sees
    the largest facing surface (the wall's face, for a wall)."""
    normals = np.asarray(mesh.face_normals)
    areas = np.asarray(mesh.area_faces)
    best, best_score = np.array([0.0, -1.0, 0.0]), -1.0
    for az in np.radians(np.arange(0, 360, 15)):
        d = np.array([math.cos(az), math.sin(az), 0.0])
        score = float((np.clip(normals @ d, 0, None) * areas).sum())
        if score > best_score + 1e-9:
            best, best_score = d, score
    return best


def framing(
    model: SiteModel,
    *,
    towards: np.ndarray | None = None,
    fov_rad: float = math.radians(50.0),
) -> CameraPose:
    """A camera in front of the model, slightly above, that fits it all: on the side
    `towards` points to (e.g. where the cracks face) or else of its largest face.

    The distance is the least at which every vertex projects inside the view with a
    10 % margin, the horizontal field of view taken equal to the vertical one (a
    canvas about square beside the side panel; wider canvases only add room), so a
    long wall fills the view instead of its bounding sphere."""
    centre = model.centre_site_m
    d = None
    if towards is not None:
        d = np.array([towards[0], towards[1], 0.0])
        d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-6 else None
    if d is None:
        d = main_view_direction(model.mesh)
    elev = math.radians(15.0)
    back = math.cos(elev) * d + math.sin(elev) * np.array([0.0, 0.0, 1.0])  # towards the camera
    R_site_cam = look_at_axes(centre + back, centre)
    V = np.asarray(model.mesh.vertices, dtype=float)
    V = V[:: max(1, len(V) // 20000)] - centre
    x, y, z = V @ R_site_cam[:, 0], V @ R_site_cam[:, 1], V @ back  # z: towards the camera
    tan_half = math.tan(fov_rad / 2) / 1.1

    def fits(dist: float) -> bool:
        depth = dist - z
        return bool(np.all(depth > 1e-3) and np.all(np.maximum(abs(x), abs(y)) < tan_half * depth))

    hi = model.size_m / 2 / math.tan(fov_rad / 2) * 1.1  # the bounding sphere: always fits
    while not fits(hi):
        hi *= 1.5
    lo = 0.0
    for _ in range(30):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    pos = centre + hi * back
    return CameraPose(position=tuple(pos), look_at=tuple(centre), fov_rad=fov_rad)


class SurfaceQuery:
    """Ray casting and closest points on the model (open3d's BVH, built once)."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        import open3d as o3d  # heavy: only when the viewer starts

        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.vertices, dtype=np.float32)),
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.faces, dtype=np.uint32)),
        )

    def cast(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
        """First intersection of a ray with the model, (3,) metres, or None."""
        d = np.asarray(direction, dtype=float)
        d = d / max(np.linalg.norm(d), 1e-12)
        ray = np.concatenate([np.asarray(origin, dtype=float), d]).astype(np.float32)
        hit = self._scene.cast_rays(self._o3d.core.Tensor.from_numpy(ray[None]))
        t = float(hit["t_hit"].numpy()[0])
        if not math.isfinite(t):
            return None
        # float64 along the ray: float32 t is ~0.1 mm at 20 m, enough for a measure.
        return np.asarray(origin, dtype=float) + t * d

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest surface points (N, 3) and their face normals (N, 3)."""
        q = self._scene.compute_closest_points(
            self._o3d.core.Tensor.from_numpy(
                np.ascontiguousarray(np.atleast_2d(points), np.float32)
            )
        )
        return q["points"].numpy().astype(float), q["primitive_normals"].numpy().astype(float)
