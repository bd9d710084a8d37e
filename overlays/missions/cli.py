"""`fortezza mission`."""

from __future__ import annotations

from pathlib import Path

import typer

from fortezza.errors import NotImplementedYet


def mission(
    site: Path = typer.Argument(..., help="Site folder."),
) -> None:
    """Plan a reinspection flight over the anomalous areas (QGroundControl .plan)."""
    raise NotImplementedYet("`fortezza mission` is not built yet.")


def register(app: typer.Typer) -> None:
    app.command("mission")(mission)
