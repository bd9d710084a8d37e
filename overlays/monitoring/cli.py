"""`fortezza monitor`."""

from __future__ import annotations

from pathlib import Path

import typer

from fortezza.errors import NotImplementedYet


def monitor(
    site: Path = typer.Argument(..., help="Site folder."),
) -> None:
    """Load every measure into the monitoring store; seasonal baselines and alerts."""
    raise NotImplementedYet("`fortezza monitor` is not built yet.")


def register(app: typer.Typer) -> None:
    app.command("monitor")(monitor)
