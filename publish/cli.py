"""`fortezza export-georef`, `fortezza export-tiles`."""

from __future__ import annotations

from pathlib import Path

import typer


def export_georef(
    site: Path = typer.Argument(..., help="Site folder (with a model)."),
    out: Path = typer.Argument(..., help="Output folder (new, empty, or an earlier export)."),
    crs: str | None = typer.Option(
        None,
        help="EPSG code or WKT of a 2D projected CRS, e.g. EPSG:32632 (UTM 32N); "
        "default: the UTM zone of the site's origin.",
    ),
    formats: str | None = typer.Option(
        None, help="Comma-separated among las,laz,e57,ply,obj (default: all)."
    ),
    points: str | None = typer.Option(
        None, help="Point cloud: dense (the full mesh's vertices, default) or sparse (SfM)."
    ),
    force: bool = typer.Option(False, "--force", help="Write again even if up to date."),
) -> None:
    """Write the model in a projected CRS: the point cloud as LAS, LAZ and E57, the full
    mesh as PLY and the textured mesh as OBJ (minus a round offset), each with the CRS's
    WKT, and `georef.json`, the site frame ↔ CRS transform. Heights are WGS84
    ellipsoidal. Needs `[site.origin]` and a model tied to it (surveyed markers or GPS).

    Example: `fortezza export-georef demo-site survey/ --crs EPSG:32632`
    """
    from dataclasses import replace

    from fortezza.site import SiteFolder
    from publish.georef_export import GeorefExportConfig, run

    cfg = GeorefExportConfig()
    if crs is not None:
        cfg = replace(cfg, crs=crs)
    if formats is not None:
        cfg = replace(
            cfg, formats=tuple(f.strip().lower() for f in formats.split(",") if f.strip())
        )  # type: ignore[arg-type]
    if points is not None:
        cfg = replace(cfg, points=points)  # type: ignore[arg-type]
    res = run(SiteFolder(site), out, config=cfg, force=force)
    typer.echo(
        f"{len(res.files)} files in {res.transform.crs} "
        f"written to {res.out} (affine map within {res.transform.max_affine_error_m * 1000:.3f} mm)"
    )


def register(app: typer.Typer) -> None:
    app.command("export-georef")(export_georef)
