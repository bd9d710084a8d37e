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

from __future__ import annotations

# isort: off
import open3d  # noqa: F401  (first: loaded after pycolmap + cv2 it corrupts the heap)

# isort: on
import dataclasses
import logging
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap

from fortezza.errors import UserError
from fortezza.io import Timer, atomic_path, atomic_write_json, fingerprint
from fortezza.progress import bar
from fortezza.site import SiteFolder, writes_site
from reconstruct import dense as dense_mod
from reconstruct import export, import_model
from reconstruct.dense import DenseConfig
from reconstruct.images import (
    ImagesConfig,
    Intrinsics,
    PhotoInfo,
    initial_intrinsics,
    read_photos,
)
from reconstruct.io import (
    DenseInfo,
    PhotoSet,
    ReconstructReport,
    ScaleInfo,
    SfmInfo,
    TextureInfo,
    load_sidecar,
)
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
    report: Path
    """reports/reconstruct.json."""
    summary: ReconstructReport
    """What the report holds."""
    skipped: bool
    """True when nothing had to be redone."""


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


# --- one run: the inputs, the paths, and what finished sub-steps wrote ----------------


class _Job:
    """What every sub-step reads. The read-backs are cached properties, read first
    by the sub-step after the one that writes them (the table runs in order)."""

    def __init__(self, site: SiteFolder, cfg: ReconstructConfig, show_progress: bool) -> None:
        self.site = site
        self.cfg = cfg
        self.show_progress = show_progress
        self.site_cfg = site.load_config()
        self.epoch = site.reference_epoch(self.site_cfg)
        self.photo_dir = site.photos_dir / self.epoch
        self.files = site.epoch_photos(self.epoch)
        if not self.files:
            raise UserError(
                f"{self.photo_dir}: no photos (expected .jpg/.png/.tif files); copy the "
                "survey's photos there or set site.reference_epoch"
            )
        self.model = site.model_dir
        self.work = self.model / "work"
        self.images_dir = self.work / "images"
        self.images_json = self.work / "images.json"
        self.sfm_dir = self.work / "sparse_sfm"
        self.sfm_json = self.work / "sfm.json"
        self.sparse_dir = self.model / "sparse"
        self.transform_json = self.model / "transform.json"
        self.fused_ply = self.model / "dense" / "fused.ply"
        self.dense_json = self.model / "dense" / "dense.json"
        self.full_ply = self.model / "mesh_full.ply"
        self.web_ply = self.work / "web.ply"
        self.textured = [
            self.model / "mesh.glb",
            self.model / "mesh.obj",
            self.model / "texture.png",
        ]
        self.texture_json = self.work / "texture.json"

    @cached_property
    def photos(self) -> PhotoSet:
        photos = PhotoSet.load(self.images_json)
        if not photos.photos:
            raise UserError(
                f"{self.photo_dir}: none of the {len(self.files)} image files could be read: "
                + "; ".join(f"{n}: {r}" for n, r in photos.skipped[:5])
            )
        return photos

    @cached_property
    def intrinsics(self) -> dict[str, Intrinsics]:
        return {p.name: initial_intrinsics(self.site_cfg, p) for p in self.photos.photos}

    @cached_property
    def sfm(self) -> SfmInfo:
        return load_sidecar(SfmInfo, self.sfm_json)

    @cached_property
    def scale(self) -> ScaleInfo:
        return load_sidecar(ScaleInfo, self.transform_json)

    @cached_property
    def dense(self) -> DenseInfo:
        return load_sidecar(DenseInfo, self.dense_json)

    @cached_property
    def texture(self) -> TextureInfo:
        return load_sidecar(TextureInfo, self.texture_json)


# --- the sub-steps: each writes its outputs (atomically) and its JSON sidecar ---------


def _build_images(job: _Job) -> None:
    res = read_photos(
        job.files, job.photo_dir, job.images_dir, job.cfg.images, show_progress=job.show_progress
    )
    atomic_write_json(job.images_json, PhotoSet(photos=res.photos, skipped=res.skipped).to_json())


def _build_sfm(job: _Job) -> None:
    photos = job.photos.photos
    r = run_sfm(
        job.work,
        job.images_dir,
        photos,
        job.intrinsics,
        job.cfg.sfm,
        show_progress=job.show_progress,
    )
    with atomic_path(job.sfm_dir) as tmp:
        tmp.mkdir()
        r.reconstruction.write(tmp)
    info = SfmInfo(
        matching=r.matching,
        n_models=r.n_models,
        unregistered=list(r.unregistered),
        seconds=r.seconds,
        mean_reprojection_px_work=_mean_reproj_px(r.reconstruction),
        matching_reason=r.matching_reason,
        pairs_verified=r.pairs_verified,
        groups_bridged=r.groups_bridged,
    )
    atomic_write_json(job.sfm_json, info)
    shutil.rmtree(job.work / "sparse_sfm_models", ignore_errors=True)


def _build_scale(job: _Job) -> None:
    rec = pycolmap.Reconstruction(job.sfm_dir)
    _to_full_resolution(rec, {p.name: p for p in job.photos.photos})
    T = estimate_transform(
        rec, job.photo_dir, job.photos.photos, job.site_cfg, job.cfg.scale,
        show_progress=job.show_progress,
    )  # fmt: skip
    rec.transform(T.sim3d())
    with atomic_path(job.sparse_dir) as tmp:
        tmp.mkdir()
        rec.write(tmp)
    atomic_write_json(
        job.transform_json,
        {"T": "site_from_sfm", **T.to_json(), "mean_reprojection_px": _mean_reproj_px(rec)},
    )


def _build_dense(job: _Job) -> None:
    rec = pycolmap.Reconstruction(job.sparse_dir)
    d = dense_mod.run_dense(
        rec, job.images_dir, job.cfg.dense, show_progress=job.show_progress, work_dir=job.work
    )
    export.write_ply(job.fused_ply, d.vertices, d.faces, d.colors, comment=f"voxel_m {d.voxel_m}")
    info = DenseInfo(
        voxel_m=d.voxel_m,
        n_pairs=d.n_pairs,
        n_depth_px=d.n_depth_px,
        method=d.method,
        raw_faces=len(d.faces),
        fused_points=d.n_points,
        holes=list(d.holes),
    )
    atomic_write_json(job.dense_json, info)


def _build_mesh(job: _Job) -> None:
    V, F, C = export.read_ply(job.fused_ply)
    with bar("cleaning + decimating the mesh", total=None, show=job.show_progress):
        m = run_mesh(V, F, C, job.dense.voxel_m, job.cfg.mesh)
    export.write_ply(job.full_ply, m.full_vertices, m.full_faces, m.full_colors)
    export.write_ply(job.web_ply, m.web_vertices, m.web_faces, m.web_colors)


def _build_texture(job: _Job) -> None:
    V, F, _ = export.read_ply(job.web_ply)
    views = load_views(pycolmap.Reconstruction(job.sparse_dir), job.images_dir)
    tm = bake_texture(V, F, views, job.cfg.texture, show_progress=job.show_progress)
    export.write_textured(job.model, tm)
    info = TextureInfo(
        n_charts=tm.n_charts,
        texture_px=[tm.atlas.shape[1], tm.atlas.shape[0]],
        textured_fraction=tm.textured_fraction,
        faces=len(tm.faces),
    )
    atomic_write_json(job.texture_json, info)


@dataclass(frozen=True, kw_only=True)
class SubStep:
    """One row of the pipeline."""

    name: str
    options: Callable[[_Job], dict[str, Any]]
    """What, with the previous row's fingerprint (and `files`), decides whether the
    row is redone."""
    outputs: Callable[[_Job], list[Path]]
    """Files that must exist for the row to be skipped."""
    build: Callable[[_Job], None]
    files: Callable[[_Job], list[Path]] = lambda job: []
    """Input files fingerprinted by size and mtime."""


SUBSTEPS: tuple[SubStep, ...] = (
    SubStep(
        name="images",
        files=lambda j: list(j.files),
        options=lambda j: {"images": j.cfg.images, "epoch": j.epoch},
        outputs=lambda j: [j.images_json],
        build=_build_images,
    ),
    SubStep(
        name="sfm",
        options=lambda j: {
            "version": SFM_VERSION,
            "sfm": j.cfg.sfm,
            "K": {k: dataclasses.asdict(v) for k, v in j.intrinsics.items()},
        },
        outputs=lambda j: [j.sfm_dir / "images.bin", j.sfm_json],
        build=_build_sfm,
    ),
    SubStep(
        name="scale",
        options=lambda j: {
            "version": SCALE_VERSION,
            "scale": j.cfg.scale,
            "markers": j.site_cfg.markers,
            "origin": j.site_cfg.site.origin,
        },
        outputs=lambda j: [j.sparse_dir / "images.bin", j.transform_json],
        build=_build_scale,
    ),
    SubStep(
        name="dense",
        options=lambda j: {"dense": j.cfg.dense},
        outputs=lambda j: [j.fused_ply],
        build=_build_dense,
    ),
    SubStep(
        name="mesh",
        options=lambda j: {"mesh": j.cfg.mesh},
        outputs=lambda j: [j.full_ply, j.web_ply],
        build=_build_mesh,
    ),
    SubStep(
        name="texture",
        options=lambda j: {"texture": j.cfg.texture},
        outputs=lambda j: [*j.textured, j.texture_json],
        build=_build_texture,
    ),
)
"""The sub-steps in order; each row's fingerprint chains the previous row's."""


def _summary(job: _Job, ran: list[str], seconds: dict[str, float]) -> ReconstructReport:
    rec = pycolmap.Reconstruction(job.sparse_dir)
    photos, sfm, scale, dense, tex = job.photos, job.sfm, job.scale, job.dense, job.texture
    return ReconstructReport(
        epoch=job.epoch,
        images_total=len(job.files),
        images_readable=len(photos.photos),
        images_registered=rec.num_reg_images(),
        images_skipped=[{"name": n, "reason": r} for n, r in photos.skipped],
        images_unregistered=sfm.unregistered,
        working_size_px=max(max(p.work_size) for p in photos.photos),
        matching=sfm.matching,
        matching_reason=sfm.matching_reason,
        pairs_verified=sfm.pairs_verified,
        groups_bridged=sfm.groups_bridged,
        mapper=job.cfg.sfm.mapper,
        n_models=sfm.n_models,
        intrinsics_source=sorted({k.source for k in job.intrinsics.values()}),
        mean_reprojection_px=scale.mean_reprojection_px,
        points=rec.num_points3D(),
        dense_method=dense.method,
        voxel_m=dense.voxel_m,
        mesh_faces_full=export.ply_counts(job.full_ply)[1],
        mesh_faces=export.ply_counts(job.web_ply)[1],
        texture_px=tex.texture_px,
        texture_charts=tex.n_charts,
        textured_fraction=tex.textured_fraction,
        scale_source=scale.source,
        scale_error_pct=scale.scale_error_pct,
        scale_markers=[m["id"] for m in scale.markers],
        notes=scale.notes,
        ran=ran,
        seconds=seconds,
    )


def _keep_imported(site: SiteFolder, force: bool) -> ReconstructResult | None:
    """The result for a model/ that `fortezza import-model` made and nobody changed
    since (kept unless `force`); else None, and the stale import record removed."""
    path = site.model_dir / import_model.IMPORT_JSON
    if not path.is_file():
        return None
    info = None if force else import_model.imported(site)
    summary = ReconstructReport.from_json(site.read_report("reconstruct") or {})
    if info is not None and summary is not None:
        logger.info(
            "reconstruct: model/ was imported (%s, placed by %s) and is unchanged: kept "
            "(`fortezza reconstruct %s --force` rebuilds it from the photos)",
            " + ".join(x for x in (info.sparse, info.mesh) if x), info.frame, site.root,
        )  # fmt: skip
        return ReconstructResult(
            model_dir=site.model_dir, report=site.report_path("reconstruct"),
            summary=summary, skipped=True,
        )  # fmt: skip
    logger.info("reconstruct: %s: %s, rebuilding model/ from the photos", path,
                "--force" if force else "the imported model was changed")  # fmt: skip
    path.unlink()
    return None


@writes_site("reconstruct")
def run(
    site: SiteFolder,
    *,
    config: ReconstructConfig | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> ReconstructResult:
    """Build model/ from the reference epoch's photos; see the module docstring."""
    kept = _keep_imported(site, force)
    if kept is not None:
        return kept
    job = _Job(site, config or ReconstructConfig(), show_progress)
    job.work.mkdir(parents=True, exist_ok=True)
    cache = site.cache
    timer = Timer()
    ran: list[str] = []
    fp: str | None = None
    for step in SUBSTEPS:
        options = step.options(job)
        fp = fingerprint(
            files=step.files(job), options=options if fp is None else {"prev": fp, **options}
        )
        key = f"reconstruct/{step.name}"
        if force or not cache.is_fresh(key, fp, step.outputs(job)):
            with timer(step.name):
                step.build(job)
            cache.store(key, fp)
            ran.append(step.name)

    prev = site.read_report("reconstruct") or {}
    prev_summary = ReconstructReport.from_json(prev) if prev else None
    report = site.report_path("reconstruct")
    if not ran and prev_summary is not None:
        logger.info("reconstruct: nothing changed, model/ is up to date")
        return ReconstructResult(
            model_dir=job.model, report=report, summary=prev_summary, skipped=True
        )
    seconds = dict(prev.get("seconds", {}))
    seconds.update({k: round(v, 2) for k, v in timer.seconds.items()})
    seconds.update({f"sfm.{k}": round(v, 2) for k, v in job.sfm.seconds.items()})
    summary = _summary(job, ran, seconds)
    site.write_report("reconstruct", dataclasses.asdict(summary))
    logger.info(
        "reconstruct: %d/%d photos registered, %.2f px, %d points, %d faces, scale from %s",
        summary.images_registered,
        summary.images_total,
        summary.mean_reprojection_px or float("nan"),
        summary.points,
        summary.mesh_faces,
        summary.scale_source,
    )
    return ReconstructResult(model_dir=job.model, report=report, summary=summary, skipped=False)
