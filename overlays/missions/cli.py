"""`fortezza mission`."""

from __future__ import annotations

from pathlib import Path

import typer

from overlays.missions.choices import Firmware


def mission(
    site: Path = typer.Argument(..., help="Site folder."),
    date: str | None = typer.Option(
        None, "--date", help="ISO date naming the files [default: today, UTC].", show_default=False
    ),
    include_all: bool | None = typer.Option(
        None,
        "--all",
        help="Plan every pair, crack and crackmeter, not only those on watch or in alert.",
        show_default=False,
    ),
    camera: str | None = typer.Option(
        None,
        "--camera",
        help="Camera id of site.toml [default: the finest GSD].",
        show_default=False,
    ),
    min_width_mm: float | None = typer.Option(
        None,
        "--min-width-mm",
        help="Finest crack width to resolve, mm [default: 0.2].",
        show_default=False,
    ),
    px_across: float | None = typer.Option(
        None,
        "--px-across",
        help="Pixels across that width (GSD = width / px) [default: 2].",
        show_default=False,
    ),
    safety_m: float | None = typer.Option(
        None,
        "--safety-m",
        help="Closest approach to the wall, metres [default: 3].",
        show_default=False,
    ),
    home: str | None = typer.Option(
        None,
        "--home",
        help="Take-off point 'x,y,z' in the site frame, metres [default: 15 m out from the wall].",
        show_default=False,
    ),
    firmware: Firmware | None = typer.Option(
        None, "--firmware", help="The autopilot [default: px4].", show_default=False
    ),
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

    from fortezza.options import override
    from fortezza.site import SiteFolder
    from overlays.missions.pipeline import MissionConfig, run

    cfg = MissionConfig()
    config = override(
        cfg,
        date=date,
        include_all=include_all,
        viewpoints=override(
            cfg.viewpoints,
            camera_id=camera,
            min_crack_width_mm=min_width_mm,
            px_across_width=px_across,
            safety_distance_m=safety_m,
        ),
        flight=override(cfg.flight, home_site_m=_xyz(home), firmware=firmware),
    )
    result = run(SiteFolder(site), config=config, force=force)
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


def _xyz(home: str | None) -> tuple[float, float, float] | None:
    if home is None:
        return None
    try:
        x, y, z = (float(v) for v in home.split(","))
    except ValueError:
        raise typer.BadParameter(
            f"{home!r} is not 'x,y,z' (metres, site frame)", param_hint="--home"
        ) from None
    return x, y, z


def register(app: typer.Typer) -> None:
    app.command("mission")(mission)
