"""`fortezza reconstruct`."""

from __future__ import annotations

from pathlib import Path

import typer

from fortezza.errors import NotImplementedYet


def reconstruct(
    site: Path = typer.Argument(..., help="Site folder (see docs/site-folder.md)."),
    force: bool = typer.Option(
        False, "--force", help="Redo every step even if its inputs are unchanged."
    ),
) -> None:
    """Build the metric, textured 3D model from the reference epoch's photos.

    Steps: read and check images → SIFT + matching + incremental mapping (pycolmap)
    → scale and site frame from the markers (and GPS) → CPU multi-view stereo →
    mesh (full resolution + web budget) → texture atlas → GLB/OBJ/PLY in SITE/model/.
    """
    raise NotImplementedYet("`fortezza reconstruct` is not built yet (issue #4).")


def register(app: typer.Typer) -> None:
    app.command("reconstruct")(reconstruct)
