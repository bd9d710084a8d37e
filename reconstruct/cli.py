"""`fortezza reconstruct`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import typer

from reconstruct.choices import Mapper, Matching
from reconstruct.dense_types import DenseMethod


def reconstruct(
    site: Path = typer.Argument(..., help="Site folder (see docs/site-folder.md)."),
    force: bool = typer.Option(
        False, "--force", help="Redo every sub-step even if its inputs are unchanged."
    ),
    working_size: int | None = typer.Option(
        None,
        "--working-size",
        help="Long side (px) of the images SfM works on; 0 = full resolution "
        "[default: ImagesConfig.max_size_px, 1600].",
        show_default=False,
    ),
    dense_size: int | None = typer.Option(
        None,
        "--dense-size",
        help="Long side (px) of the images depth maps are computed on "
        "[default: DenseConfig.max_size_px, 1000].",
        show_default=False,
    ),
    dense_method: DenseMethod | None = typer.Option(
        None,
        "--dense-method",
        help="sgbm: the fast preview; patchmatch: CPU PatchMatch MVS, more complete, slower "
        "(docs/reconstruct.md) [default: DenseConfig.method, sgbm].",
        show_default=False,
    ),
    faces: int | None = typer.Option(
        None,
        "--faces",
        help="Face budget of the web mesh, mesh.glb [default: MeshConfig.web_faces, 100000].",
        show_default=False,
    ),
    matching: Matching | None = typer.Option(
        None,
        "--matching",
        help="Pairs to match: every pair, neighbours in file order, neighbours by GPS, or a "
        "vocabulary tree [default: auto, chosen by the number of photos and their GPS].",
        show_default=False,
    ),
    mapper: Mapper | None = typer.Option(
        None, "--mapper", help="pycolmap's mapper [default: incremental].", show_default=False
    ),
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


def register(app: typer.Typer) -> None:
    app.command("reconstruct")(reconstruct)
