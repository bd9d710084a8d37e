"""`fortezza view`, `fortezza export-static`."""

from __future__ import annotations

from pathlib import Path

import typer

from fortezza.errors import NotImplementedYet


def view(
    site: Path = typer.Argument(..., help="Site folder."),
    host: str = typer.Option(
        "127.0.0.1", help="Address to bind; 0.0.0.0 exposes the viewer on your network."
    ),
    port: int = typer.Option(8080, help="Port to serve on."),
) -> None:
    """Serve the site in the browser (viser): model, cracks, sensors, charts."""
    raise NotImplementedYet("`fortezza view` is not built yet (issue #7).")


def export_static(
    site: Path = typer.Argument(..., help="Site folder."),
    out: Path = typer.Argument(..., help="Output folder for a static web site."),
) -> None:
    """Write a folder any static web server can host: 3D scene, charts, text."""
    raise NotImplementedYet("`fortezza export-static` is not built yet (issue #7).")


def register(app: typer.Typer) -> None:
    app.command("view")(view)
    app.command("export-static")(export_static)
