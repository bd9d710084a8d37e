"""`fortezza cracks`."""

from __future__ import annotations

from pathlib import Path

import typer

from fortezza.errors import NotImplementedYet


def cracks(
    site: Path = typer.Argument(..., help="Site folder."),
) -> None:
    """Fine crack widths from close-up photos beside a reference marker."""
    raise NotImplementedYet("`fortezza cracks` is not built yet (issue #6).")


def register(app: typer.Typer) -> None:
    app.command("cracks")(cracks)
