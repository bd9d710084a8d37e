"""`fortezza mission`: a reinspection flight over the areas on watch or in alert.

Reads site.toml (cameras, origin), the marker maps and the monitoring store's current
statuses; writes, under ``missions/``:

* ``<date>.plan`` — QGroundControl plan (needs ``site.origin`` to georeference);
* ``<date>.csv`` — the viewpoints, one row each (site frame and WGS84);
* ``<date>.json`` — the viewpoints with their reasons, for people and the viewer;

and ``reports/mission.json``. With nothing on watch or in alert it writes no plan and
says so (``include_all`` plans a full inspection instead).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
from dataclasses import dataclass, field
from pathlib import Path

from fortezza.errors import UserError
from fortezza.io import Timer, atomic_write_json, atomic_write_text, fingerprint
from fortezza.site import SiteFolder, writes_site
from overlays.missions.plan import FlightConfig, build_plan, viewpoints_csv
from overlays.missions.viewpoints import NoCameraError, Viewpoint, ViewpointConfig, plan_viewpoints

logger = logging.getLogger(__name__)

STEP = "mission"


@dataclass(frozen=True, kw_only=True)
class MissionConfig:
    """Options of the step."""

    date: str | None = None
    """ISO date naming the files; None: today, UTC."""
    include_all: bool = False
    """Plan every located pair/crack/sensor, not only those on watch or in alert."""
    viewpoints: ViewpointConfig = field(default_factory=ViewpointConfig)
    """How the viewpoints are chosen."""
    flight: FlightConfig = field(default_factory=FlightConfig)
    """The flight plan's parameters."""


@dataclass(frozen=True, kw_only=True)
class MissionResult:
    """What `run` wrote."""

    report: Path
    """reports/mission.json."""
    skipped: bool
    viewpoints: tuple[Viewpoint, ...] = ()
    plan: Path | None = None
    """The .plan file (None without anomalous areas or without site.origin)."""
    csv: Path | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)


@writes_site("mission")
def run(
    site: SiteFolder,
    *,
    config: MissionConfig | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> MissionResult:
    """Plan viewpoints for the anomalous areas and write the mission files.

    Args:
        site: the site folder.
        config: the date naming the files, which areas, the viewpoints' and the
            flight's options (`MissionConfig`).
        force: redo even if nothing changed.
    """
    config = config or MissionConfig()
    date, include_all = config.date, config.include_all
    viewpoints, flight = config.viewpoints, config.flight
    del show_progress  # a handful of viewpoints: nothing long enough for a bar
    timer = Timer()
    cfg = site.load_config()
    day = date or dt.datetime.now(dt.UTC).date().isoformat()
    try:
        dt.date.fromisoformat(day)
    except ValueError:
        raise UserError(f"--date: {day!r} is not an ISO date (YYYY-MM-DD)") from None
    files = [site.config_path, site.report_path("monitor"), site.monitoring_db]
    if site.markers_dir.is_dir():
        files += sorted(site.markers_dir.glob("*.json"))
    fp = fingerprint(
        files=[f for f in files if f.exists()],
        options={
            "day": day,
            "all": include_all,
            "vp": dataclasses.asdict(viewpoints),
            "flight": dataclasses.asdict(flight),
        },
    )
    out_json = site.missions_dir / f"{day}.json"
    if not force and site.cache.is_fresh(STEP, fp, [out_json, site.report_path(STEP)]):
        logger.info("mission: nothing changed since %s (--force to redo)", out_json)
        return MissionResult(report=site.report_path(STEP), skipped=True)
    notes: list[str] = []
    with timer("viewpoints"):
        try:
            vps = plan_viewpoints(site, config=viewpoints, include_all=include_all)
            no_camera = None
        except NoCameraError as e:
            vps, no_camera = [], str(e)
    plan_path = csv_path = None
    if no_camera:
        notes.append(f"{no_camera}; add the camera's sensor size and focal length to plan")
    elif not vps:
        notes.append("no area on watch or in alert: no reinspection flight needed")
    else:
        csv_path = site.missions_dir / f"{day}.csv"
        with timer("write"):
            atomic_write_text(csv_path, viewpoints_csv(vps, cfg.site.origin))
            if cfg.site.origin is None:
                notes.append(
                    "site.toml has no [site.origin]: the plan cannot be georeferenced; no .plan written"
                )
            else:
                plan_path = site.missions_dir / f"{day}.plan"
                atomic_write_json(plan_path, build_plan(vps, cfg.site.origin, config=flight))
    atomic_write_json(
        out_json,
        {
            "date": day,
            "viewpoints": [v.to_json() for v in vps],
            "plan": plan_path and plan_path.name,
            "notes": notes,
        },
    )
    for n in notes:
        logger.info("mission: %s", n)
    report = site.write_report(
        STEP,
        {
            "seconds": timer.seconds,
            "date": day,
            "n_viewpoints": len(vps),
            "by_status": {s: sum(v.status == s for v in vps) for s in ("alert", "watch", "normal")},
            "plan": None if plan_path is None else str(plan_path.relative_to(site.root)),
            "csv": None if csv_path is None else str(csv_path.relative_to(site.root)),
            "viewpoints": [
                {
                    k: v.to_json()[k]
                    for k in (
                        "id",
                        "status",
                        "standoff_m",
                        "gsd_mm_per_px",
                        "needed_gsd_mm_per_px",
                        "reason",
                    )
                }
                for v in vps
            ],
            "notes": notes,
        },
    )
    site.cache.store(STEP, fp)
    return MissionResult(
        report=report,
        skipped=False,
        viewpoints=tuple(vps),
        plan=plan_path,
        csv=csv_path,
        notes=tuple(notes),
    )
