"""`fortezza mission`."""

from __future__ import annotations

from dataclasses import replace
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
    survey: bool = typer.Option(
        False, "--survey", help="Plan the full façade re-survey of the structure instead."
    ),
    survey_gsd: float = typer.Option(
        None, "--survey-gsd-mm", help="GSD of the re-survey, mm/px (default 2)."
    ),
    distances: str = typer.Option(
        None, "--pair-distances", help="Distances of the marker-pair shots, m (default 3,6.5,9)."
    ),
    battery_min: float = typer.Option(
        None, "--battery-min", help="Usable flight time of one battery, minutes (default 20)."
    ),
    geoid_m: float = typer.Option(
        None, "--geoid-m", help="Geoid height N at the site, m: KML altitudes become AMSL."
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
    relative to take-off: take off at the plan's home.

    Example:

        fortezza monitor demo-site && fortezza mission demo-site
        fortezza mission mysite --all --camera sony135 --home 0,-20,0 --battery-min 25
        fortezza mission mysite --survey --survey-gsd-mm 3
    """
    from rich.console import Console
    from rich.table import Table

    from fortezza.errors import UserError
    from fortezza.site import SiteFolder
    from overlays.missions.acquisition import AcquisitionConfig
    from overlays.missions.pipeline import MissionConfig, run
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
    vp_cfg = ViewpointConfig(
        camera_id=camera,
        min_crack_width_mm=min_width_mm,
        px_across_width=px_across,
        safety_distance_m=safety_m,
    )
    acq = AcquisitionConfig()
    if distances:
        try:
            acq = replace(acq, pair_distances_m=tuple(float(v) for v in distances.split(",")))
        except ValueError:
            raise UserError(f"--pair-distances: {distances!r} is not 'd1,d2,…' (metres)") from None
    if survey_gsd is not None:
        acq = replace(acq, survey_gsd_mm_per_px=survey_gsd)
    flight = FlightConfig(home_site_m=home_xyz, firmware=firmware)  # type: ignore[arg-type]
    if battery_min is not None:
        flight = replace(flight, battery_min=battery_min)
    result = run(
        SiteFolder(site),
        force=force,
        config=MissionConfig(
            date=date,
            include_all=include_all,
            survey=survey,
            check_model=not no_model_check,
            viewpoints=vp_cfg,
            acquisition=acq,
            flight=flight,
            geoid_undulation_m=geoid_m,
        ),
    )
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


def register(app: typer.Typer) -> None:
    app.command("mission")(mission)
