"""`fortezza view`, `fortezza export-static`."""

from __future__ import annotations

from pathlib import Path

import typer

from viewer.choices import Mode


def view(
    site: Path = typer.Argument(..., help="Site folder (with model/mesh.glb)."),
    host: str = typer.Option(
        "127.0.0.1", help="Address to bind; 0.0.0.0 exposes the viewer on your network."
    ),
    port: int = typer.Option(8080, help="Port to serve on."),
    mode: Mode = typer.Option(
        "engineer",
        help="public: plain-language text and the guided tour; engineer: marker pairs, "
        "epoch slider, measure, section plane, light; pilot: areas beyond their limits "
        "and the drone viewpoints.",
    ),
) -> None:
    """Serve the site in the browser (viser): the textured model, cracks, marker
    pairs, sensors, their histories as charts, and the mode's tools.

    Reads `model/mesh.glb`, `site.toml`, `markers/*.json`, `cracks/*/*.json`, `sensors/*.csv`
    and `monitoring.sqlite` (whatever exists). Writes nothing. Prints the URL to open;
    Ctrl-C stops it.

    Example: `fortezza view demo-site --mode public --port 8081`
    """
    from fortezza.site import SiteFolder
    from viewer.app import serve

    serve(SiteFolder(site), host=host, port=port, mode=mode)


def export_static(
    site: Path = typer.Argument(..., help="Site folder (with model/mesh.glb)."),
    out: Path = typer.Argument(..., help="Output folder for a static web site."),
    tiles: bool = typer.Option(
        False,
        "--tiles",
        help="Also the model on the globe: 3D Tiles from the levels of detail (built "
        "when missing) and a CesiumJS page, globe.html. Needs [site.origin].",
    ),
    cesium_url: str | None = typer.Option(
        None,
        help="With --tiles: URL of CesiumJS's Build/Cesium folder for globe.html "
        "(default: copy the local install, `scripts/setup.sh --test`).",
    ),
) -> None:
    """Write a folder any static web server can host, no Python needed: the 3D scene
    (viser's serialised scene and its built client), an index page with the site's
    text, the guided tour and the cracks' and sensors' charts (plotly, offline).

    Publish it by copying OUT/ to any web host (GitHub Pages, an nginx folder, S3);
    try it locally with `python -m http.server -d OUT 8000`. Opening index.html
    from disk (file://) does not work: browsers block the scene's fetch there.

    Example: `fortezza export-static demo-site public-site/`
    """
    from fortezza.site import SiteFolder
    from viewer.export import export_static as run

    if tiles:
        from publish import lod

        lod.run(SiteFolder(site))
    res = run(SiteFolder(site), out, show_progress=True, tiles=tiles, cesium_url=cesium_url)
    typer.echo(
        f"static site written to {res.out} (scene {res.scene_bytes / 1e6:.1f} MB, "
        f"{res.n_charts} charts); try: python -m http.server -d {res.out} 8000"
    )


def register(app: typer.Typer) -> None:
    app.command("view")(view)
    app.command("export-static")(export_static)
