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
    refresh: float | None = typer.Option(
        None,
        "--refresh",
        help="Look for new data (epochs, readings, alerts) every SECONDS and show it "
        "without a reload (default 10); 0: never.",
        metavar="SECONDS",
    ),
    presenter: bool = typer.Option(
        False,
        "--presenter",
        help="Engineer mode: one epoch and one set of tools shared by every browser "
        "(presenting to others); by default each browser has its own.",
    ),
) -> None:
    """Serve the site in the browser (viser): the textured model, cracks, marker
    pairs, sensors, their histories as charts, and the mode's tools.

    Reads `model/mesh.glb`, `site.toml`, `markers/*.json`, `cracks/*/*.json`, `sensors/*.csv`
    and the monitoring store (whatever exists), and keeps looking for new data while it
    runs. Writes nothing. Prints the URL to open; Ctrl-C stops it.

    Engineer and pilot modes ask for a login when FORTEZZA_VIEW_PASSWORD is set, and
    refuse to start on a --host other than localhost without it.

    Example: `fortezza view demo-site --mode public --port 8081`
    """
    from fortezza.site import SiteFolder
    from viewer.app import serve
    from viewer.live import DEFAULT_REFRESH_S

    serve(
        SiteFolder(site),
        host=host,
        port=port,
        mode=mode,
        presenter=presenter,
        refresh_s=DEFAULT_REFRESH_S if refresh is None else refresh,
    )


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
