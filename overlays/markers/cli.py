"""`fortezza calibrate`, `fortezza markers`."""

from __future__ import annotations

from pathlib import Path

import typer

from fortezza.errors import NotImplementedYet


def calibrate(
    photos: Path = typer.Argument(..., help="Folder of ChArUco board photos."),
) -> None:
    """Estimate camera intrinsics and distortion from ChArUco board photos."""
    raise NotImplementedYet("`fortezza calibrate` is not built yet (issue #5).")


def markers(
    site: Path = typer.Argument(..., help="Site folder."),
    force: bool = typer.Option(False, "--force", help="Redo every epoch."),
) -> None:
    """Marker map of every epoch, pair distances, crack opening and rotation."""
    raise NotImplementedYet("`fortezza markers` is not built yet (issue #5).")


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate)
    app.command("markers")(markers)
