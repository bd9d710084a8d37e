"""`fortezza mission`."""

from __future__ import annotations

from pathlib import Path

import typer


def mission(
    site: Path = typer.Argument(..., help="Site folder."),
    date: str = typer.Option(
        None, "--date", help="ISO date naming the files (default: today, UTC)."
    ),
    include_all: bool = typer.Option(
        False,
        "--all",
        help="Plan every pair, crack and crackmeter, not only those on watch or in alert.",
    ),
    camera: str = typer.Option(
        None, "--camera", help="Camera id of site.toml (default: the finest GSD)."
    ),
    min_width_mm: float = typer.Option(
        0.2, "--min-width-mm", help="Finest crack width to resolve, mm."
    ),
    px_across: float = typer.Option(
        2.0, "--px-across", help="Pixels across that width (GSD = width / px)."
    ),
    safety_m: float = typer.Option(3.0, "--safety-m", help="Closest approach to the wall, metres."),
    home: str = typer.Option(
        None,
        "--home",
        help="Take-off point 'x,y,z' in the site frame, metres (default: 15 m out from the wall).",
    ),
    firmware: str = typer.Option("px4", "--firmware", help="px4, ardupilot or generic."),
    force: bool = typer.Option(False, "--force", help="Redo even if nothing changed."),
) -> None:
    """Plan a reinspection flight over the anomalous areas (QGroundControl .plan).

    For every pair, fine crack or crackmeter on watch or in alert (from `fortezza
    monitor`), a viewpoint looks along the wall's normal from the stand-off that gives
    the needed ground sample distance (e.g. a 0.2 mm crack over 2 px → 0.1 mm/px), never
    closer than the safety distance. Writes `missions/<date>.plan` (open it in
    QGroundControl: take-off, waypoints with heading, gimbal pitch and photo bursts,
    return to launch; needs [site.origin] in site.toml), `missions/<date>.csv` and
    `missions/<date>.json`. Review the plan before flying: legs are not checked against
    the model.

    Example:

        fortezza monitor demo-site && fortezza mission demo-site
        fortezza mission mysite --all --camera sony135 --home 0,-20,0
    """
    from rich.console import Console
    from rich.table import Table

    from fortezza.errors import UserError
    from fortezza.site import SiteFolder
    from overlays.missions.pipeline import run
    from overlays.missions.plan import FIRMWARE, FlightConfig
    from overlays.missions.viewpoints import ViewpointConfig

    if firmware not in FIRMWARE:
        raise UserError(f"--firmware: {firmware!r} is not one of {sorted(FIRMWARE)}")
    home_xyz = None
    if home:
        try:
            home_xyz = tuple(float(v) for v in home.split(","))
        except ValueError:
            home_xyz = ()
        if len(home_xyz) != 3:
            raise UserError(f"--home: {home!r} is not 'x,y,z' (metres, site frame)")
    result = run(
        SiteFolder(site),
        force=force,
        date=date,
        include_all=include_all,
        viewpoints=ViewpointConfig(
            camera_id=camera,
            min_crack_width_mm=min_width_mm,
            px_across_width=px_across,
            safety_distance_m=safety_m,
        ),
        flight=FlightConfig(home_site_m=home_xyz, firmware=firmware),  # type: ignore[arg-type]
    )
    console = Console()
    if result.skipped:
        console.print("Nothing changed since the last plan (use --force to redo).")
        return
    if result.viewpoints:
        table = Table(title=f"{len(result.viewpoints)} reinspection viewpoint(s)")
        for col in ("viewpoint", "status", "stand-off m", "GSD mm/px", "needed", "why"):
            table.add_column(col)
        for v in result.viewpoints:
            table.add_row(
                v.id,
                v.status,
                f"{v.standoff_m:.2f}",
                f"{v.gsd_mm_per_px:.3f}",
                f"{v.needed_gsd_mm_per_px:.3f}",
                v.reason,
            )
        console.print(table)
    for n in result.notes:
        console.print(n)
    for p in (result.plan, result.csv):
        if p is not None:
            console.print(f"wrote {p}")


def register(app: typer.Typer) -> None:
    app.command("mission")(mission)
