"""`fortezza reconstruct`: the reference epoch's photos → metric textured mesh.

Sub-steps (each skipped when its inputs and options are unchanged, each
writing atomically, so an interrupted or failed run keeps what was finished):

| sub-step | reads | writes |
|---|---|---|
| images  | photos/<ref epoch>/ | model/work/images/, model/work/images.json |
| sfm     | working images | model/work/sparse_sfm/ (SfM frame, working size) |
| scale   | sfm model, photos, markers | model/sparse/ (site frame, full size), model/transform.json |
| dense   | model/sparse, working images | model/dense/fused.ply (raw TSDF mesh) |
| mesh    | fused mesh | model/mesh_full.ply, model/work/web.ply |
| texture | web mesh, working images | model/mesh.glb, model/mesh.obj + mesh.mtl + texture.png |

and `reports/reconstruct.json`.
"""

# isort: off
import open3d  # noqa: F401  (first: loaded after pycolmap + cv2 it corrupts the heap)

# isort: on
import dataclasses
import json
import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pycolmap

from fortezza.errors import UserError
from fortezza.io import Timer, atomic_path, atomic_write_json, fingerprint
from fortezza.progress import bar
from fortezza.site import SiteFolder, writes_site
from reconstruct import dense as dense_mod
from reconstruct import export
from reconstruct.dense import DenseConfig
from reconstruct.images import GpsFix, ImagesConfig, PhotoInfo, initial_intrinsics, read_photos
from reconstruct.mesh import MeshConfig, run_mesh
from reconstruct.scale import SCALE_VERSION, ScaleConfig, estimate_transform
from reconstruct.sfm import SFM_VERSION, SfmConfig, run_sfm
from reconstruct.texture import TextureConfig, bake_texture, load_views

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ReconstructConfig:
    """Every option of the step; variants with `dataclasses.replace`."""

    images: ImagesConfig = field(default_factory=ImagesConfig)
    sfm: SfmConfig = field(default_factory=SfmConfig)
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    dense: DenseConfig = field(default_factory=DenseConfig)
    mesh: MeshConfig = field(default_factory=MeshConfig)
    texture: TextureConfig = field(default_factory=TextureConfig)


@dataclass(frozen=True, kw_only=True)
class ReconstructResult:
    model_dir: Path
    report: dict
    skipped: bool
    """True when nothing had to be redone."""


SUBSTEPS = ("images", "sfm", "scale", "dense", "mesh", "texture")


def _photos_json(photos: tuple[PhotoInfo, ...], skipped) -> dict:
    return {
        "photos": [dataclasses.asdict(p) for p in photos],
        "skipped": [{"name": n, "reason": r} for n, r in skipped],
    }


def _load_photos(path: Path) -> tuple[tuple[PhotoInfo, ...], tuple[tuple[str, str], ...]]:
    data = json.loads(path.read_text())
    photos = []
    for p in data["photos"]:
        gps = GpsFix(**p.pop("gps")) if p.get("gps") else None
        p.pop("gps", None)
        photos.append(PhotoInfo(**p, gps=gps))
    return tuple(photos), tuple((s["name"], s["reason"]) for s in data["skipped"])


def _to_full_resolution(rec: pycolmap.Reconstruction, photos: dict[str, PhotoInfo]) -> None:
    """Rescale cameras and 2D points from working to full size, in place."""
    done = set()
    for img in rec.images.values():
        p = photos[img.name]
        if img.camera_id not in done:
            cam = rec.cameras[img.camera_id]
            cam.rescale(p.width, p.height)
            rec.cameras[img.camera_id] = cam
            done.add(img.camera_id)
        if p.scale != 1.0:
            sxy = np.array(p.work_scale_xy)  # as the camera's rescale: per axis
            for pt in img.points2D:
                pt.xy = pt.xy / sxy


def _mean_reproj_px(rec: pycolmap.Reconstruction) -> float:
    return float(rec.compute_mean_reprojection_error())


@writes_site("reconstruct")
def run(
    site: SiteFolder,
    *,
    force: bool = False,
    show_progress: bool = True,
    config: ReconstructConfig | None = None,
) -> ReconstructResult:
    """Build model/ from the reference epoch's photos; see the module docstring."""
    cfg = config or ReconstructConfig()
    site_cfg = site.load_config()
    epoch = site.reference_epoch(site_cfg)
    photo_dir = site.photos_dir / epoch
    files = site.epoch_photos(epoch)
    if not files:
        raise UserError(
            f"{photo_dir}: no photos (expected .jpg/.png/.tif files); copy the survey's "
            "photos there or set site.reference_epoch"
        )
    model = site.model_dir
    work = model / "work"
    work.mkdir(parents=True, exist_ok=True)
    cache = site.cache
    timer = Timer()
    ran: list[str] = []
    prev = site.read_report("reconstruct") or {}

    def fresh(key: str, fp: str, outputs: list[Path]) -> bool:
        return not force and cache.is_fresh(f"reconstruct/{key}", fp, outputs)

    # --- images ---------------------------------------------------------------
    images_json = work / "images.json"
    fp_images = fingerprint(files=files, options={"images": cfg.images, "epoch": epoch})
    if not fresh("images", fp_images, [images_json]):
        with timer("images"):
            res = read_photos(
                files, photo_dir, work / "images", cfg.images, show_progress=show_progress
            )
            atomic_write_json(images_json, _photos_json(res.photos, res.skipped))
        cache.store("reconstruct/images", fp_images)
        ran.append("images")
    photos, skipped = _load_photos(images_json)
    if not photos:
        raise UserError(
            f"{photo_dir}: none of the {len(files)} image files could be read: "
            + "; ".join(f"{n}: {r}" for n, r in skipped[:5])
        )
    by_name = {p.name: p for p in photos}
    intrinsics = {p.name: initial_intrinsics(site_cfg, p) for p in photos}

    # --- sfm ------------------------------------------------------------------
    sfm_dir = work / "sparse_sfm"
    fp_sfm = fingerprint(
        options={
            "prev": fp_images,
            "version": SFM_VERSION,
            "sfm": cfg.sfm,
            "K": {k: dataclasses.asdict(v) for k, v in intrinsics.items()},
        }
    )
    sfm_meta = work / "sfm.json"
    if not fresh("sfm", fp_sfm, [sfm_dir / "images.bin", sfm_meta]):
        with timer("sfm"):
            r = run_sfm(
                work, work / "images", photos, intrinsics, cfg.sfm, show_progress=show_progress
            )
            with atomic_path(sfm_dir) as tmp:
                tmp.mkdir()
                r.reconstruction.write(tmp)
            atomic_write_json(
                sfm_meta,
                {
                    "matching": r.matching,
                    "n_models": r.n_models,
                    "unregistered": list(r.unregistered),
                    "seconds": r.seconds,
                    "mean_reprojection_px_work": _mean_reproj_px(r.reconstruction),
                },
            )
            shutil.rmtree(work / "sparse_sfm_models", ignore_errors=True)
        cache.store("reconstruct/sfm", fp_sfm)
        ran.append("sfm")
    sfm_info = json.loads(sfm_meta.read_text())

    # --- scale + site frame ---------------------------------------------------
    sparse_dir = model / "sparse"
    transform_json = model / "transform.json"
    fp_scale = fingerprint(
        options={
            "prev": fp_sfm,
            "version": SCALE_VERSION,
            "scale": cfg.scale,
            "markers": site_cfg.markers,
            "origin": site_cfg.site.origin,
        }
    )
    if not fresh("scale", fp_scale, [sparse_dir / "images.bin", transform_json]):
        with timer("scale"):
            rec = pycolmap.Reconstruction(sfm_dir)
            _to_full_resolution(rec, by_name)
            T = estimate_transform(
                rec, photo_dir, photos, site_cfg, cfg.scale, show_progress=show_progress
            )
            rec.transform(T.sim3d())
            with atomic_path(sparse_dir) as tmp:
                tmp.mkdir()
                rec.write(tmp)
            atomic_write_json(
                transform_json,
                {"T": "site_from_sfm", **T.to_json(), "mean_reprojection_px": _mean_reproj_px(rec)},
            )
        cache.store("reconstruct/scale", fp_scale)
        ran.append("scale")
    transform = json.loads(transform_json.read_text())

    # --- dense ----------------------------------------------------------------
    fused = model / "dense" / "fused.ply"
    fp_dense = fingerprint(options={"prev": fp_scale, "dense": cfg.dense})
    if not fresh("dense", fp_dense, [fused]):
        with timer("dense"):
            rec = pycolmap.Reconstruction(sparse_dir)
            d = dense_mod.run_dense(
                rec, work / "images", cfg.dense, show_progress=show_progress, work_dir=work
            )
            export.write_ply(fused, d.vertices, d.faces, d.colors, comment=f"voxel_m {d.voxel_m}")
            atomic_write_json(
                model / "dense" / "dense.json",
                {
                    "voxel_m": d.voxel_m,
                    "n_pairs": d.n_pairs,
                    "n_depth_px": d.n_depth_px,
                    "method": d.method,
                    "raw_faces": len(d.faces),
                    "fused_points": d.n_points,
                    "holes": list(d.holes),
                },
            )
        cache.store("reconstruct/dense", fp_dense)
        ran.append("dense")
    dense_info = json.loads((model / "dense" / "dense.json").read_text())

    # --- mesh -----------------------------------------------------------------
    full_ply, web_ply = model / "mesh_full.ply", work / "web.ply"
    fp_mesh = fingerprint(options={"prev": fp_dense, "mesh": cfg.mesh})
    if not fresh("mesh", fp_mesh, [full_ply, web_ply]):
        with timer("mesh"):
            V, F, C = export.read_ply(fused)
            with bar("cleaning + decimating the mesh", total=None, show=show_progress):
                m = run_mesh(V, F, C, dense_info["voxel_m"], cfg.mesh)
            export.write_ply(full_ply, m.full_vertices, m.full_faces, m.full_colors)
            export.write_ply(web_ply, m.web_vertices, m.web_faces, m.web_colors)
        cache.store("reconstruct/mesh", fp_mesh)
        ran.append("mesh")

    # --- texture --------------------------------------------------------------
    outs = [model / "mesh.glb", model / "mesh.obj", model / "texture.png"]
    fp_tex = fingerprint(options={"prev": fp_mesh, "texture": cfg.texture})
    tex_meta = work / "texture.json"
    if not fresh("texture", fp_tex, [*outs, tex_meta]):
        with timer("texture"):
            V, F, _ = export.read_ply(web_ply)
            rec = pycolmap.Reconstruction(sparse_dir)
            views = load_views(rec, work / "images")
            tm = bake_texture(V, F, views, cfg.texture, show_progress=show_progress)
            export.write_textured(model, tm)
            atomic_write_json(
                tex_meta,
                {
                    "n_charts": tm.n_charts,
                    "texture_px": [tm.atlas.shape[1], tm.atlas.shape[0]],
                    "textured_fraction": tm.textured_fraction,
                    "faces": len(tm.faces),
                },
            )
        cache.store("reconstruct/texture", fp_tex)
        ran.append("texture")
    tex_info = json.loads(tex_meta.read_text())

    if not ran and prev:
        logger.info("reconstruct: nothing changed, model/ is up to date")
        return ReconstructResult(model_dir=model, report=prev, skipped=True)

    seconds = dict(prev.get("seconds", {}))
    seconds.update({k: round(v, 2) for k, v in timer.seconds.items()})
    seconds.update({f"sfm.{k}": round(v, 2) for k, v in sfm_info["seconds"].items()})
    mesh_stats = export.ply_counts(full_ply)
    web_stats = export.ply_counts(web_ply)
    rec = pycolmap.Reconstruction(sparse_dir)
    report = {
        "epoch": epoch,
        "images_total": len(files),
        "images_readable": len(photos),
        "images_registered": rec.num_reg_images(),
        "images_skipped": [{"name": n, "reason": r} for n, r in skipped],
        "images_unregistered": sfm_info["unregistered"],
        "working_size_px": max(max(p.work_size) for p in photos),
        "matching": sfm_info["matching"],
        "mapper": cfg.sfm.mapper,
        "n_models": sfm_info["n_models"],
        "intrinsics_source": sorted({k.source for k in intrinsics.values()}),
        "mean_reprojection_px": transform.get("mean_reprojection_px"),
        "points": rec.num_points3D(),
        "dense_method": dense_info["method"],
        "dense_holes": dense_info.get("holes", []),
        "voxel_m": dense_info["voxel_m"],
        "mesh_faces_full": mesh_stats[1],
        "mesh_faces": web_stats[1],
        "texture_px": tex_info["texture_px"],
        "texture_charts": tex_info["n_charts"],
        "textured_fraction": tex_info["textured_fraction"],
        "scale_source": transform["source"],
        "scale_error_pct": transform["scale_error_pct"],
        "scale_markers": [m["id"] for m in transform["markers"]],
        "notes": transform["notes"],
        "ran": ran,
        "seconds": seconds,
    }
    site.write_report("reconstruct", report)
    logger.info(
        "reconstruct: %d/%d photos registered, %.2f px, %d points, %d faces, scale from %s",
        report["images_registered"],
        len(files),
        report["mean_reprojection_px"] or float("nan"),
        report["points"],
        report["mesh_faces"],
        report["scale_source"],
    )
    return ReconstructResult(model_dir=model, report=report, skipped=False)
