"""`fortezza calibrate`, `markers`, `cracks`, `monitor`, `mission`."""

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


def cracks(
    site: Path = typer.Argument(..., help="Site folder."),
) -> None:
    """Fine crack widths from close-up photos beside a reference marker."""
    raise NotImplementedYet("`fortezza cracks` is not built yet (issue #6).")


def monitor(
    site: Path = typer.Argument(..., help="Site folder."),
) -> None:
    """Load every measure into the monitoring store; seasonal baselines and alerts."""
    raise NotImplementedYet("`fortezza monitor` is not built yet.")


def mission(
    site: Path = typer.Argument(..., help="Site folder."),
) -> None:
    """Plan a reinspection flight over the anomalous areas (QGroundControl .plan)."""
    raise NotImplementedYet("`fortezza mission` is not built yet.")


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate)
    app.command("markers")(markers)
    app.command("cracks")(cracks)
    app.command("monitor")(monitor)
    app.command("mission")(mission)
