"""Registers the overlays' commands: each sub-package owns its own."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    from overlays.cracks import cli as cracks_cli
    from overlays.markers import cli as markers_cli
    from overlays.missions import cli as missions_cli
    from overlays.monitoring import cli as monitoring_cli

    markers_cli.register(app)
    cracks_cli.register(app)
    monitoring_cli.register(app)
    missions_cli.register(app)
