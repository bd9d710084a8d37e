"""`fortezza export-georef`, `fortezza build-lod`, `fortezza export-tiles`, `fortezza report`."""

from __future__ import annotations

from pathlib import Path
from typing import cast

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
    from publish.georef_export import Format, GeorefExportConfig, run

    cfg = GeorefExportConfig()
    if crs is not None:
        cfg = replace(cfg, crs=crs)
    if formats is not None:
        wanted = tuple(f.strip().lower() for f in formats.split(",") if f.strip())
        cfg = replace(cfg, formats=cast("tuple[Format, ...]", wanted))
    if points is not None:
        cfg = replace(cfg, points=points)  # type: ignore[arg-type]
    res = run(SiteFolder(site), out, config=cfg, force=force)
    typer.echo(
        f"{len(res.files)} files in {res.transform.crs} "
        f"written to {res.out} (affine map within {res.transform.max_affine_error_m * 1000:.3f} mm)"
    )


def build_lod(
    site: Path = typer.Argument(..., help="Site folder (with a textured model)."),
    max_tile_faces: int | None = typer.Option(
        None, help="Faces per tile at every level (default 60000)."
    ),
    force: bool = typer.Option(False, "--force", help="Build again even if up to date."),
) -> None:
    """Build the levels of detail of the model into `SITE/lod/`: a quadtree of tiles
    over the structure, the full mesh with the full-resolution texture at the leaves,
    each parent its children decimated with the texture re-sampled, a geometric error
    per tile (docs/site-folder.md). `export-tiles` and `export-static --tiles` use it.

    Example: `fortezza build-lod demo-site`
    """
    from dataclasses import replace

    from fortezza.site import SiteFolder
    from publish.lod import LodConfig, run

    cfg = LodConfig()
    if max_tile_faces is not None:
        cfg = replace(cfg, max_tile_faces=max_tile_faces)
    res = run(SiteFolder(site), config=cfg, force=force)
    levels = max(t.level for t in res.index.tiles) + 1
    typer.echo(f"{len(res.index.tiles)} tiles in {levels} levels in {res.folder}")


def export_tiles(
    site: Path = typer.Argument(..., help="Site folder (with a model tied to site.origin)."),
    out: Path = typer.Argument(..., help="Output folder (new, empty, or an earlier export)."),
) -> None:
    """Write the model as OGC 3D Tiles 1.1 (`tileset.json` + GLB tiles) placed on the
    globe at the site's origin, with the cracks, marker pairs and sensors as a separate
    GeoJSON layer (`overlays.geojson`). Builds the levels of detail first when they
    are missing or out of date (`fortezza build-lod`).

    Load it in CesiumJS with `Cesium3DTileset.fromUrl("OUT/tileset.json")` from any
    static web server. Example: `fortezza export-tiles demo-site tiles/`
    """
    from fortezza.site import SiteFolder
    from publish import lod
    from publish.georef import georeferenced_origin
    from publish.tiles import write_tiles
    from viewer.data import load_site_data
    from viewer.geolayer import overlays_geojson

    s = SiteFolder(site)
    origin = georeferenced_origin(s)
    index = lod.run(s).index
    data = load_site_data(s)
    res = write_tiles(
        out,
        s.root / lod.LOD_DIR,
        index,
        origin,
        overlays=overlays_geojson(data, origin),
        site_name=data.cfg.site.name,
    )
    typer.echo(f"3D Tiles: {res.tiles} tiles ({res.bytes / 1e6:.1f} MB) written to {res.out}")


def report(
    site: Path = typer.Argument(..., help="Site folder (after `fortezza process`)."),
    out: Path = typer.Option(..., "--out", help="report.html or report.pdf."),
    epoch: str | None = typer.Option(
        None, "--epoch", help="Report as of this epoch (YYYY-MM-DD; default: the latest)."
    ),
    store: str | None = typer.Option(
        None, "--store", help="SQLAlchemy URL of the store (default as for `fortezza monitor`)."
    ),
) -> None:
    """Write the inspection report: the site, a picture of the model with the cracks,
    each crack's and pair's series with its seasonal band and alerts, the latest
    values with σ and units, the open alerts and how each figure was measured.

    The HTML is self-contained (charts and picture inlined, nothing fetched when it is
    opened); the PDF is that page printed by headless Chromium ($FORTEZZA_CHROMIUM, else
    `chromium` on PATH).

    Example: `fortezza report demo-site --out demo-report.pdf`
    """
    from fortezza.site import SiteFolder
    from publish.report import write_report

    res = write_report(SiteFolder(site), out, epoch=epoch, store_url=store)
    typer.echo(
        f"{res.out}: {len(res.latest)} latest values, {len(res.open_alerts)} open alert(s), "
        f"{res.n_charts} charts" + (f", {res.pdf_pages} pages" if res.pdf_pages else "")
    )


def register(app: typer.Typer) -> None:
    app.command("export-georef")(export_georef)
    app.command("build-lod")(build_lod)
    app.command("export-tiles")(export_tiles)
    app.command("report")(report)
