"""Ground truth of the sample site, `ground_truth/` (format in docs/site-folder.md).

Only `fortezza evaluate` (sample_site/evaluate*.py) reads it; the pipeline never does.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from fortezza.io import atomic_write_json
from sample_site import geometry as geo
from sample_site.camera import Shot
from sample_site.geometry import MarkerPose, Part
from sample_site.layout import PAIRS, Layout
from sample_site.motion import motion_crack

if TYPE_CHECKING:
    from fortezza.site import SiteFolder
    from sample_site.generate import SceneModel

GENERATOR_VERSION = "1.6"
"""Bumped whenever the generated site changes; part of the idempotence manifest.
1.5: site.toml carries the public texts in Italian too (`[i18n.it]`).
1.6: the close-ups' hairline crack named in Italian too."""


def marker_truth(poses: list[MarkerPose], T_moving: np.ndarray) -> dict[str, Any]:
    """Every marker's true corners at one epoch, site frame."""
    out = {}
    for mp in poses:
        T_block = T_moving if mp.block == "moving" else np.eye(4)
        T = T_block @ mp.T_block_marker
        c = (T_block[:3, :3] @ mp.corners_block().T).T + T_block[:3, 3]
        out[str(mp.id)] = {
            "size_m": mp.size_m,
            "block": mp.block,
            "corners_site_m": c,
            "center_site_m": T[:3, 3],
            "T_site_marker": T,
        }
    return out


def pair_truth(
    layout: Layout, markers_ref: dict[str, Any], markers_ep: dict[str, Any], T_moving: np.ndarray
) -> list[dict[str, Any]]:
    """True pair quantities at one epoch; changes are against the reference epoch and
    decomposed in the crack frame (opening = x, sliding = y, out-of-plane = z)."""
    R_sc = layout.crack_frame()[:3, :3]
    rot_deg = R_sc.T @ Rotation.from_matrix(T_moving[:3, :3]).as_rotvec(degrees=True)
    out = []
    for a, b, _ in PAIRS:
        ca, cb = (np.asarray(markers_ep[str(i)]["center_site_m"]) for i in (a, b))
        ra, rb = (np.asarray(markers_ref[str(i)]["center_site_m"]) for i in (a, b))
        disp = R_sc.T @ ((cb - ca) - (rb - ra)) * 1000.0
        dist = float(np.linalg.norm(cb - ca)) * 1000.0
        out.append(
            {
                "id": f"{a}-{b}",
                "crack": "C1",
                "markers": [a, b],
                "distance_mm": dist,
                "delta_distance_mm": dist - float(np.linalg.norm(rb - ra)) * 1000.0,
                "opening_mm": float(disp[0]),
                "sliding_mm": float(disp[1]),
                "out_of_plane_mm": float(disp[2]),
                "rotation_deg": rot_deg,
            }
        )
    return out


def camera_truth(
    shot: Shot,
    epoch_date: str,
    rel_path: str,
    gps_true: tuple[float, float, float],
    gps_exif: tuple[float, float, float],
) -> dict[str, Any]:
    intr = shot.intrinsics
    return {
        "path": rel_path,
        "epoch": epoch_date,
        "group": shot.group,
        "distance_m": shot.distance_m,
        "camera_id": shot.camera_id,
        "width": intr.width,
        "height": intr.height,
        "K": intr.K,
        "dist_opencv": list(intr.dist),
        "colmap_opencv_params": list(intr.colmap_params()),
        "T_site_camera": shot.T_site_camera,
        "time": shot.time.isoformat(),
        "gps_true": {"lat_deg": gps_true[0], "lon_deg": gps_true[1], "alt_m": gps_true[2]},
        "gps_exif": {"lat_deg": gps_exif[0], "lon_deg": gps_exif[1], "alt_m": gps_exif[2]},
        "blur_sigma_px": shot.blur_sigma_px,
        "iso": shot.iso,
    }


def write_meshes(gt: Path, parts: list[Part]) -> dict[str, str]:
    """One PLY per block (block frame = site frame at the reference epoch)."""
    files = {}
    (gt / "meshes").mkdir(parents=True, exist_ok=True)
    for block in ("stable", "moving", "static"):
        sel = [p for p in parts if p.block == block]
        verts, tris, off = [], [], 0
        for p in sel:
            verts.append(p.vertices.astype(np.float64))
            tris.append(p.triangles.astype(np.int64) + off)
            off += len(p.vertices)
        m = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(np.concatenate(verts)),
            o3d.utility.Vector3iVector(np.concatenate(tris).astype(np.int32)),
        )
        path = gt / "meshes" / f"{block}.ply"
        o3d.io.write_triangle_mesh(path, m, write_ascii=False, compressed=False)
        files[block] = f"meshes/{block}.ply"
    return files


def write_json(gt: Path, name: str, obj: Any) -> None:
    atomic_write_json(gt / name, obj)


def iso(t: dt.datetime) -> str:
    return t.isoformat()


def write_all(
    model: SceneModel, site: SiteFolder, cam_truth: list[dict], sensor_truth: dict, pos: dict
) -> None:
    L = model.layout
    gt = site.ground_truth_dir
    meshes = write_meshes(gt, model.parts)
    ref_markers = marker_truth(model.poses, np.eye(4))
    markers, pairs, epochs = {}, {}, []
    for i, ep in enumerate(L.epochs):
        T = model.T_moving(i)
        mk = marker_truth(model.poses, T)
        markers[ep.date] = mk
        pairs[ep.date] = pair_truth(L, ref_markers, mk, T)
        tr, rot = motion_crack(L, model.weather, ep.start)
        light = model.lighting(i)
        epochs.append(
            {
                "date": ep.date,
                "start": ep.start.isoformat(),
                "survey": ep.survey,
                "anomaly": ep.anomaly,
                "T_site_moving": T,
                "translation_crack_mm": tr,
                "rotation_crack_deg": rot,
                "wall_temperature_c": model.weather.at(ep.start, model.weather.wall_c),
                "air_temperature_c": model.weather.at(ep.start, model.weather.air_c),
                "sun_direction_site": light.sun_dir,
                "sun_strength": ep.sun_strength,
                "exposure_bias_ev": ep.exposure_bias_ev,
            }
        )
    z = L.crack_path[:, 0]
    sc, w = L.crack_at(z)
    scene = {
        "frames": "site frame: ENU metres at site.origin; block frames = site frame at the reference epoch",
        "meshes": meshes,
        "blocks": {
            "stable": "west of crack C1",
            "moving": "east of crack C1, with the salient corner and flank",
        },
        "T_site_crack": L.crack_frame(),
        "crack_frame_axes": {
            "x": "opening (normal to the crack plane, stable to moving)",
            "y": "sliding (along the crack, up)",
            "z": "out of plane (outward normal of the wall)",
        },
        "crack_C1": {
            "z_m": z[::5],
            "centre_site_m": geo.surface_point(L, sc, z)[::5],
            "gap_width_mm": (w * 1000)[::5],
        },
        "markers": {
            str(m.id): {"block": m.block, "size_m": m.size_m, "T_block_marker": m.T_block_marker}
            for m in model.poses
        },
        "sensors": {k: v for k, v in pos.items()},
        "motion": dataclasses.asdict(L.motion),
        "wall": {
            "height_m": L.height_m,
            "scarp_top_m": L.scarp_top_m,
            "cordon_radius_m": L.cordon_radius_m,
        },
    }
    write_json(gt, "scene.json", scene)
    write_json(gt, "cameras.json", {"images": cam_truth})
    write_json(gt, "markers.json", markers)
    write_json(gt, "pairs.json", pairs)
    write_json(
        gt,
        "epochs.json",
        {
            "reference_epoch": L.reference_epoch,
            "anomaly_epochs": [e.date for e in L.epochs if e.anomaly],
            "anomaly_time": L.motion.anomaly_time.isoformat(),
            "epochs": epochs,
        },
    )
    write_json(gt, "sensors.json", sensor_truth)
