"""`fortezza reconstruct`."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Literal

import typer

from reconstruct.choices import Mapper, Matching
from reconstruct.dense_types import DenseMethod


def _unset(flag: str, help: str) -> Any:
    """An option that defaults to None: the config's field then keeps its default,
    which `help` names (typer's own default would repeat the config's value)."""
    return typer.Option(None, flag, help=help, show_default=False)


_FACES_HELP = "Face budget of the web mesh, mesh.glb"


def reconstruct(
    site: Path = typer.Argument(..., help="Site folder (see docs/site-folder.md)."),
    force: bool = typer.Option(
        False, "--force", help="Redo every sub-step even if its inputs are unchanged."
    ),
    working_size: int | None = _unset(
        "--working-size",
        "Long side (px) of the images SfM works on; 0 = full resolution "
        "[default: ImagesConfig.max_size_px, 1600].",
    ),
    dense_size: int | None = _unset(
        "--dense-size",
        "Long side (px) of the images depth maps are computed on "
        "[default: DenseConfig.max_size_px, 1000].",
    ),
    dense_method: DenseMethod | None = _unset(
        "--dense-method",
        "sgbm: the fast preview; patchmatch: CPU PatchMatch MVS, more complete, slower "
        "(docs/reconstruct.md) [default: DenseConfig.method, sgbm].",
    ),
    faces: int | None = _unset(
        "--faces", f"{_FACES_HELP} [default: MeshConfig.web_faces, 100000]."
    ),
    matching: Matching | None = _unset(
        "--matching",
        "Pairs to match: every pair, neighbours in file order, neighbours by GPS, or a "
        "vocabulary tree [default: auto, chosen by the number of photos and their GPS].",
    ),
    mapper: Mapper | None = _unset("--mapper", "pycolmap's mapper [default: incremental]."),
) -> None:
    """Build the metric, textured 3D model from the reference epoch's photos.

    **Reads** `SITE/site.toml` and `SITE/photos/<reference epoch>/` (any sub-folders;
    unreadable files are reported by name and skipped).

    **Steps**: read and check the photos (EXIF focal, GPS) → SIFT, matching and
    incremental mapping with pycolmap (intrinsics fixed when site.toml gives a
    calibration) → scale and site frame from the markers (their corners
    triangulated against `size_m`; `surveyed_corners` or GPS fix the frame) →
    CPU multi-view stereo (rectified-pair SGBM, multi-view consistency, TSDF
    fusion) → mesh cleaning and decimation → texture atlas baked from the photos.

    **Writes** `SITE/model/`: `mesh.glb` (textured, web budget), `mesh_full.ply`
    (full resolution, vertex colours), `mesh.obj` + `mesh.mtl` + `texture.png`,
    `sparse/` (COLMAP model in the site frame, open it in COLMAP's GUI),
    `transform.json` (SfM → site Sim3 and its source); and
    `SITE/reports/reconstruct.json` (registered photos, reprojection error, scale
    error, timings). A second run with nothing changed takes seconds; after an
    interruption, run it again to resume.

    Examples:

        fortezza reconstruct demo-site && fortezza view demo-site
        fortezza reconstruct mysite --working-size 2400 --faces 300000
        fortezza reconstruct mysite --matching sequential   # a video-like walk along a wall
    """
    from fortezza.options import override
    from fortezza.site import SiteFolder
    from reconstruct.pipeline import ReconstructConfig, run

    cfg = ReconstructConfig()
    cfg = dataclasses.replace(
        cfg,
        images=override(cfg.images, max_size_px=working_size),
        sfm=override(cfg.sfm, matching=matching, mapper=mapper),
        dense=override(
            cfg.dense,
            max_size_px=dense_size,
            method=dense_method.value if dense_method else None,
        ),
        mesh=override(cfg.mesh, web_faces=faces),
    )
    result = run(SiteFolder(site), config=cfg, force=force)
    r = result.summary
    mean_px = "n.a." if r.mean_reprojection_px is None else f"{r.mean_reprojection_px:.2f}"
    typer.echo(
        f"{r.images_registered}/{r.images_total} photos registered, "
        f"reprojection {mean_px} px, {r.mesh_faces} faces, scale from {r.scale_source}"
        + (f" (±{r.scale_error_pct:.3f} %)" if r.scale_error_pct is not None else "")
        + f" → {result.model_dir}"
    )


def import_model(
    site: Path = typer.Argument(..., help="Site folder (see docs/site-folder.md)."),
    sparse: Path | None = _unset(
        "--sparse", "COLMAP model folder (cameras, images, points3D; .bin or .txt)."
    ),
    mesh: Path | None = _unset(
        "--mesh", "Mesh file: .obj (+ .mtl + image), .ply, .glb (textured or not)."
    ),
    gcps: Path | None = _unset(
        "--gcps",
        "JSON of control points ({'points': [{'input', 'site'}]}, or 'wgs84': [lat, lon, "
        "alt] instead of 'site', through [site.origin]) and/or camera centres in the input "
        "frame ({'camera_centres': {photo: [x, y, z]}}, matched to model/sparse).",
    ),
    transform: Path | None = _unset(
        "--transform", "JSON similarity {scale, R, t}: x_site = scale·R·x + t."
    ),
    glb_up: Literal["y", "z"] | None = _unset(
        "--glb-up",
        "Up axis of a GLB's coordinates: y (glTF, other software) or z (a Fortezza "
        "mesh.glb) [default: y].",
    ),
    faces: int | None = _unset("--faces", f"{_FACES_HELP} [default: 100000]."),
    refine: bool = typer.Option(
        False,
        "--refine",
        help="Refine the placement by ICP of the mesh onto the site's own model/mesh_full.ply.",
    ),
    texture: bool = typer.Option(
        False,
        "--texture",
        help="Texture an untextured mesh from the site's photos, through the --sparse "
        "cameras or the site's own model/sparse (reconstruct's texturing).",
    ),
) -> None:
    """Use a model made elsewhere (Metashape, RealityCapture, OpenMVS, COLMAP, an
    earlier Fortezza) as the site's model.

    **Reads** a COLMAP sparse model (`--sparse`; its image names those of
    `SITE/photos/<reference epoch>/`) and/or a mesh (`--mesh`, in the same frame, or
    one `--gcps` ties to the site). **Places** it in the site frame by, in this order:
    `--transform`, `--gcps`, or the markers detected in the photos the COLMAP model
    registers (as `fortezza reconstruct` does). A model none of these places is refused.

    **Writes** `SITE/model/` at once (the old one replaced only when all is written):
    `sparse/`, `transform.json`, `mesh_full.ply`, `mesh.glb`, `mesh.obj` + `texture.png`
    (when the mesh is textured), `import.json`; `reports/import-model.json` and
    `reports/reconstruct.json`. Every later step uses it as if `reconstruct` had made
    it; `fortezza reconstruct SITE` keeps it (`--force` rebuilds from the photos).

    Examples:

        fortezza import-model mysite --sparse metashape/colmap --mesh metashape/model.obj
        fortezza import-model sceaux --mesh scene_mesh_refine.ply --gcps camera_centres.json
        fortezza import-model sceaux --mesh scene_mesh_refine.ply --gcps camera_centres.json --texture
    """
    from fortezza.options import override
    from fortezza.site import SiteFolder
    from reconstruct.import_model import ImportConfig, run

    cfg = override(
        ImportConfig(sparse=sparse, mesh=mesh, gcps=gcps, transform=transform),
        glb_up=glb_up,
        web_faces=faces,
        refine=refine or None,
        texture=texture or None,
    )
    r = run(SiteFolder(site), config=cfg)
    i = r.info
    resid = (
        f", GCP residual median {sorted(i.gcp_residuals_m)[len(i.gcp_residuals_m) // 2]:.4g}"
        if i.gcp_residuals_m
        else ""
    )
    typer.echo(
        f"imported into {r.model_dir}: placed by {i.frame} ({i.source}{resid}), "
        f"{i.faces_full} faces, {'textured' if i.textured else 'untextured'}"
        + (
            f" (from the photos: {100 * i.textured_from_photos:.0f} % of the surface seen)"
            if i.textured_from_photos is not None
            else ""
        )
        + (
            f"; ICP: median distance to the site's mesh {i.refine_median_m[0]:.4g} → "
            f"{i.refine_median_m[1]:.4g}"
            if i.refine_median_m
            else ""
        )
    )


def register(app: typer.Typer) -> None:
    app.command("reconstruct")(reconstruct)
    app.command("import-model")(import_model)
