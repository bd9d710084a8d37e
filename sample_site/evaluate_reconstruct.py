"""Accuracy of `fortezza reconstruct` against the sample site's ground truth.

The only reconstruct code that reads `ground_truth/`. Everything is compared in
the site frame, as the model claims to be: no alignment is fitted before the
headline figures (a Sim3-aligned camera error is given beside them to separate
shape from georeferencing).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fortezza.errors import UserError
from fortezza.site import SiteFolder
from reconstruct.export import read_ply
from reconstruct.render import mesh_scene
from reconstruct.scale import umeyama

if TYPE_CHECKING:
    import open3d as o3d


def _sample_surface(V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    idx = rng.choice(len(F), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.column_stack([1 - s, s * (1 - r2), s * r2])
    return (tri[idx] * w[..., None]).sum(1)


def _load_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    V, F, _ = read_ply(path)
    return V, F


def _points(p: np.ndarray) -> o3d.core.Tensor:
    """(N, 3) float32 tensor of query points."""
    import open3d as o3d

    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(p, np.float32))


def evaluate(site: SiteFolder) -> dict[str, Any]:
    """Camera position error (m), mesh surface error (m), scale error (%)."""
    import open3d as o3d
    import pycolmap

    gt = site.ground_truth_dir
    sparse = site.model_dir / "sparse"
    if not (sparse / "images.bin").is_file():
        raise UserError("no model/sparse: run `fortezza reconstruct` first")
    cams = json.loads((gt / "cameras.json").read_text())["images"]
    epoch = site.reference_epoch()
    prefix = f"photos/{epoch}/"
    truth = {c["path"].removeprefix(prefix): c for c in cams if c["path"].startswith(prefix)}
    rec = pycolmap.Reconstruction(sparse)
    names: list[str] = []
    centres: list[np.ndarray] = []
    true_centres: list[np.ndarray] = []
    for i in rec.reg_image_ids():
        img = rec.image(i)
        if img.name in truth:
            names.append(img.name)
            centres.append(img.projection_center())
            true_centres.append(np.array(truth[img.name]["T_site_camera"])[:3, 3])
    est, tru = np.array(centres), np.array(true_centres)
    if len(est) < 3:
        raise UserError("fewer than 3 registered photos match the ground truth")
    err = np.linalg.norm(est - tru, axis=1)
    s, R, t = umeyama(est, tru)
    err_aligned = np.linalg.norm(s * est @ R.T + t - tru, axis=1)
    # the scale's source and claimed error, as the reconstruct step reported them
    report = site.read_report("reconstruct") or {}
    # surface error: our mesh sampled, distance to the true surface
    rng = np.random.default_rng(0)
    scene = o3d.t.geometry.RaycastingScene()
    true_parts = []
    for block in ("stable", "moving", "static"):
        p = gt / "meshes" / f"{block}.ply"
        if p.is_file():
            Vt, Ft = _load_mesh(p)
            true_parts.append((Vt, Ft))
            scene.add_triangles(
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(Vt, np.float32)),
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(Ft, np.uint32)),
            )
    out: dict[str, Any] = {
        "images_in_truth": len(truth),
        "images_registered": int(rec.num_reg_images()),
        "camera_position_error_median_m": float(np.median(err)),
        "camera_position_error_p95_m": float(np.percentile(err, 95)),
        "camera_position_error_aligned_median_m": float(np.median(err_aligned)),
        "scale_error_pct": float(100 * abs(1 / s - 1)),
        "scale_source": report.get("scale_source"),
        "scale_error_claimed_pct": report.get("scale_error_pct"),
    }
    for key, fname in (("mesh_full", "mesh_full.ply"), ("mesh", "mesh.glb")):
        path = site.model_dir / fname
        if not path.is_file():
            continue
        V, F = _load_mesh(path)
        pts = _sample_surface(V, F, 200_000, rng)
        d = scene.compute_distance(_points(pts)).numpy()
        out[f"{key}_surface_error_median_m"] = float(np.median(d))
        out[f"{key}_surface_error_p95_m"] = float(np.percentile(d, 95))
        if key == "mesh_full":
            # completeness: true wall surface (stable + moving) within 2 cm of ours
            ours = mesh_scene(V, F)
            walls = [p for p in true_parts[:2]]
            if walls:
                Vt = np.concatenate([w[0] for w in walls])
                off = np.cumsum([0] + [len(w[0]) for w in walls[:-1]])
                Ft = np.concatenate([w[1] + o for w, o in zip(walls, off, strict=True)])
                tp = _sample_surface(Vt, Ft, 100_000, rng)
                dt = ours.compute_distance(_points(tp)).numpy()
                out["wall_completeness_2cm"] = float((dt < 0.02).mean())
    return out
