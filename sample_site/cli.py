"""`fortezza sample-site`, `fortezza evaluate`."""

from __future__ import annotations

from pathlib import Path

import typer

from fortezza.errors import NotImplementedYet


def sample_site(
    out: Path = typer.Argument(..., help="Folder to write the site into."),
    preset: str = typer.Option(
        "quick", help="quick (tests, demo) or full (the studies' resolution)."
    ),
    seed: int = typer.Option(0, help="Random seed: same seed, same site."),
) -> None:
    """Generate a cracked bastion with markers, sensors, a year of photos and ground truth."""
    raise NotImplementedYet("`fortezza sample-site` is not built yet (issue #3).")


def evaluate(
    site: Path = typer.Argument(..., help="A sample site folder (with ground_truth/)."),
) -> None:
    """Compare every output with the sample site's ground truth (reports/accuracy.json)."""
    raise NotImplementedYet("`fortezza evaluate` is not built yet (issue #3/#4/#5/#6).")


def register(app: typer.Typer) -> None:
    app.command("sample-site")(sample_site)
    app.command("evaluate")(evaluate)
