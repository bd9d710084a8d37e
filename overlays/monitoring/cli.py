"""`fortezza monitor`."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import typer


def monitor(
    site: Path = typer.Argument(..., help="Site folder."),
    force: bool = typer.Option(False, "--force", help="Redo even if no input changed."),
    store: str | None = typer.Option(
        None,
        "--store",
        help="SQLAlchemy URL of the store, e.g. postgresql+psycopg://user@host/db "
        "(default: $FORTEZZA_STORE_URL, else SITE/monitoring.sqlite).",
    ),
    skip_bad_rows: bool | None = typer.Option(
        None,
        "--skip-bad-rows",
        help="Skip malformed sensor CSV rows (listed in the report) instead of stopping.",
    ),
    show_all: bool = typer.Option(
        False, "--all", help="List every series, not only those on watch or in alert."
    ),
    follow: bool = typer.Option(
        False,
        "--follow",
        help="Keep running: take in new sensor rows and marker maps as they arrive (Ctrl-C stops).",
    ),
    every: float = typer.Option(
        60.0, "--every", min=1.0, help="Seconds between runs with --follow."
    ),
) -> None:
    """Load every measure into the monitoring store; seasonal baselines and alerts.

    Reads `markers/<epoch>.json` (pair openings, rotations), `cracks/<epoch>/*.json`
    (fine-crack widths) and the sensor CSVs of site.toml; writes them into the store
    (re-running adds nothing twice; new epochs are appended), fits each series'
    seasonal baseline (temperature with thermal lag + trend + annual harmonic + level
    changes) or, with less than a year of data, applies site.toml's [thresholds];
    writes `reports/monitor.json` and prints the statuses and alerts.

    Example:

        fortezza monitor demo-site
        fortezza monitor mysite --store postgresql+psycopg://me@dbhost/fortezza
        fortezza monitor mysite --follow --every 300   # a logger uploading to sensors/
    """
    from rich.console import Console
    from rich.table import Table

    from fortezza.options import override
    from fortezza.site import SiteFolder
    from overlays.monitoring.pipeline import MonitorConfig, run
    from overlays.monitoring.store import open_store

    folder = SiteFolder(site)
    config = override(
        MonitorConfig(),
        store_url=store,
        strict=None if skip_bad_rows is None else not skip_bad_rows,
    )
    console = Console()
    if follow:
        from overlays.monitoring.pipeline import follow as follow_site

        try:
            for r in follow_site(folder, config=config, every_s=every):
                silent = [s for s, v in r.statuses.get("sensor", {}).items() if v == "no data"]
                console.print(
                    f"{dt.datetime.now().strftime('%H:%M:%S')} "
                    + ("unchanged" if r.skipped else
                       f"{r.counts.get('new_measurements', 0)} new measurements, {r.n_alerts} alert(s)")
                    + (f"; no data from {', '.join(silent)}" if silent else "")
                )  # fmt: skip
        except KeyboardInterrupt:
            return
        return
    result = run(folder, config=config, force=force)
    cfg = folder.load_config()
    with open_store(store or folder, site_key=cfg.site.name) as st:
        counts = st.counts()
        current = st.current()
        events = st.alerts()
    console.print(
        f"[bold]{cfg.site.name}[/]: {counts['epochs']} epochs, {counts['subjects']} subjects, "
        f"{counts['measurements']} measurements in {result.store_url}"
        + (" (unchanged)" if result.skipped else "")
    )
    if not counts["measurements"]:
        console.print(
            "No measures yet: run `fortezza markers`/`fortezza cracks`, or add sensor CSVs."
        )
        return
    silent = [s for s, v in result.statuses.get("sensor", {}).items() if v == "no data"]
    if silent:
        console.print(f"[bold red]No data[/] from {', '.join(silent)} (see reports/monitor.json)")
    colour = {"normal": "green", "watch": "yellow", "alert": "bold red"}
    table = Table(title="Current status")
    for col in ("subject", "quantity", "latest", "status", "method", "why"):
        table.add_column(col)
    for a in current:
        if show_all or a.status != "normal":
            table.add_row(
                f"{a.kind} {a.subject_id}", a.quantity, f"{a.value:.4g} ({a.time.date()})",
                f"[{colour[a.status]}]{a.status}[/]", a.method, a.message,
            )  # fmt: skip
    if table.row_count:
        console.print(table)
    else:
        console.print("[green]Every series is normal.[/]")
    if events:
        ev = Table(title=f"Alerts ({len(events)})")
        for col in ("time", "subject", "quantity", "value", "why"):
            ev.add_column(col)
        for a in events:
            ev.add_row(
                a.time.date().isoformat(),
                f"{a.kind} {a.subject_id}",
                a.quantity,
                f"{a.value:.4g}",
                a.message,
            )
        console.print(ev)


def series(
    site: Path = typer.Argument(..., help="Site folder."),
    out: Path = typer.Option(..., "--out", help="series.csv or series.xlsx."),
    store: str | None = typer.Option(
        None, "--store", help="SQLAlchemy URL of the store (default as for `fortezza monitor`)."
    ),
) -> None:
    """Export every measured series (value, unit, σ, source, verdict) as CSV or Excel.

    Example:

        fortezza series demo-site --out demo-series.xlsx
    """
    from fortezza.site import SiteFolder
    from overlays.monitoring.export import export_series
    from overlays.monitoring.store import open_store

    folder = SiteFolder(site)
    cfg = folder.load_config()
    with open_store(store or folder, site_key=cfg.site.name, create=False) as st:
        n = export_series(st, out)
    typer.echo(f"{out}: {n} measurements")


def register(app: typer.Typer) -> None:
    app.command("monitor")(monitor)
    app.command("series")(series)
