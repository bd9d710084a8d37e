"""`fortezza reconstruct`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import typer


def reconstruct(
    site: Path = typer.Argument(..., help="Site folder (see docs/site-folder.md)."),
    force: bool = typer.Option(
        False, "--force", help="Redo every sub-step even if its inputs are unchanged."
    ),
    working_size: int = typer.Option(
        1600,
        "--working-size",
        help="Long side (px) of the images SfM works on; 0 = full resolution.",
    ),
    dense_size: int = typer.Option(
        1000, "--dense-size", help="Long side (px) of the images depth maps are computed on."
    ),
    faces: int = typer.Option(100_000, "--faces", help="Face budget of the web mesh (mesh.glb)."),
    dense_method: str | None = typer.Option(
        None,
        "--dense-method",
        help="sgbm (fast preview, default) | patchmatch (CPU PatchMatch MVS: more complete, "
        "slower; docs/reconstruct.md).",
    ),
    matching: str = typer.Option(
        "auto",
        "--matching",
        help="auto | exhaustive | sequential | spatial (GPS) | vocabtree.",
    ),
    mapper: str = typer.Option("incremental", "--mapper", help="incremental | global."),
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

    Example: `fortezza reconstruct demo-site` then `fortezza view demo-site`.
    """
    from fortezza.site import SiteFolder
    from reconstruct.pipeline import ReconstructConfig, run

    cfg = ReconstructConfig()
    cfg = dataclasses.replace(
        cfg,
        images=dataclasses.replace(cfg.images, max_size_px=working_size),
        sfm=dataclasses.replace(cfg.sfm, matching=matching, mapper=mapper),  # type: ignore[arg-type]
        dense=dataclasses.replace(
            cfg.dense,
            max_size_px=dense_size,
            method=dense_method or cfg.dense.method,  # type: ignore[arg-type]
        ),
        mesh=dataclasses.replace(cfg.mesh, web_faces=faces),
    )
    if matching not in ("auto", "exhaustive", "sequential", "spatial", "vocabtree"):
        raise typer.BadParameter(f"unknown matching {matching!r}", param_hint="--matching")
    if dense_method not in (None, "sgbm", "patchmatch"):
        raise typer.BadParameter(
            f"unknown dense method {dense_method!r}", param_hint="--dense-method"
        )
    if mapper not in ("incremental", "global"):
        raise typer.BadParameter(f"unknown mapper {mapper!r}", param_hint="--mapper")
    result = run(SiteFolder(site), force=force, config=cfg)
    r = result.report
    typer.echo(
        f"{r['images_registered']}/{r['images_total']} photos registered, "
        f"reprojection {r['mean_reprojection_px']:.2f} px, {r['mesh_faces']} faces, "
        f"scale from {r['scale_source']}"
        + (f" (±{r['scale_error_pct']:.3f} %)" if r.get("scale_error_pct") is not None else "")
        + f" → {result.model_dir}"
    )


def register(app: typer.Typer) -> None:
    app.command("reconstruct")(reconstruct)
