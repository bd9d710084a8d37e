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
    survey: bool | None = typer.Option(
        None,
        "--survey",
        help="Plan the full façade re-survey of the structure instead.",
        show_default=False,
    ),
    survey_gsd: float | None = typer.Option(
        None,
        "--survey-gsd-mm",
        help="GSD of the re-survey, mm/px [default: 2].",
        show_default=False,
    ),
    distances: str | None = typer.Option(
        None,
        "--pair-distances",
        help="Distances of the marker-pair shots, m [default: 3,6.5,9].",
        show_default=False,
    ),
    battery_min: float | None = typer.Option(
        None,
        "--battery-min",
        help="Usable flight time of one battery, minutes [default: 20].",
        show_default=False,
    ),
    geoid_m: float | None = typer.Option(
        None,
        "--geoid-m",
        help="Geoid height N at the site, m: KML altitudes become AMSL.",
        show_default=False,
    ),
    no_model_check: bool = typer.Option(
        False, "--no-model-check", help="Do not check against the model (review every leg!)."
    ),
    force: bool = typer.Option(False, "--force", help="Redo even if nothing changed."),
) -> None:
    """Plan reinspection flights that re-measure, checked against the model.

    For every pair, fine crack or crackmeter on watch or in alert (from `fortezza
    monitor`), the shots its measuring step needs: a marker pair from 3 / 6.5 / 9 m at
    spread angles with stable markers in frame (`fortezza markers`), a fine crack at
    the GSD that resolves its width with a site marker in frame (`fortezza cracks`).
    Every shot and leg keeps the safety distance from the model (legs that would cut
    the structure are re-routed), and the flights fit the battery. Writes under
    missions/: `<date>.plan` (QGroundControl), `<date>.kmz` (DJI WPML: DJI Pilot 2),
    `<date>.litchi.csv` (Litchi), `<date>.kml` (any GIS), `<date>.csv` and
    `<date>.json`. Needs [site.origin] in site.toml and the model. Altitudes are
    relative to take-off: take off at the plan's home (docs/missions.md).

    Example:

        fortezza monitor demo-site && fortezza mission demo-site
        fortezza mission mysite --all --camera sony135 --home 0,-20,0 --battery-min 25
        fortezza mission mysite --survey --survey-gsd-mm 3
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
        flight=override(
            cfg.flight, home_site_m=_xyz(home), firmware=firmware, battery_min=battery_min
        ),
        acquisition=override(
            cfg.acquisition,
            pair_distances_m=_floats(distances, "--pair-distances"),
            survey_gsd_mm_per_px=survey_gsd,
        ),
        survey=survey,
        geoid_undulation_m=geoid_m,
        check_model=False if no_model_check else None,
    )
    result = run(SiteFolder(site), config=config, force=force)
    console = Console()
    if result.skipped:
        console.print("Nothing changed since the last plan (use --force to redo).")
        return
    if result.viewpoints:
        table = Table(title=f"{len(result.viewpoints)} shot(s)")
        for col in ("viewpoint", "status", "shot", "distance m", "GSD mm/px", "photos"):
            table.add_column(col)
        for v in result.viewpoints:
            table.add_row(
                v.id,
                v.status,
                v.shot,
                f"{v.standoff_m:.2f}",
                f"{v.gsd_mm_per_px:.3f}",
                str(v.photos),
            )
        console.print(table)
    for f in result.flights:
        console.print(
            f"flight {f.number}: {f.duration_s / 60:.1f} min, {f.n_photos} photos, "
            f"{len(f.waypoints)} waypoints, least clearance {f.min_clearance_m:.2f} m"
        )
    for n in result.notes:
        console.print(n)
    for p in result.files:
        console.print(f"wrote {p}")


def _floats(text: str | None, hint: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise typer.BadParameter(f"{text!r} is not 'a,b,…' (metres)", param_hint=hint) from None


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
