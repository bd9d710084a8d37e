"""`fortezza mission`: reinspection flights that re-measure, checked against the model.

Reads site.toml (cameras, origin), the marker maps, the monitoring store's current
statuses and the model (``model/mesh_full.ply``, else ``mesh.obj`` / ``mesh.glb``).
For every subject on watch or in alert it lays out the acquisition set its measuring
step needs (`acquisition`), checks every shot and every leg against the model
(`safety`), orders them into flights that fit the battery (`plan`) and writes, under
``missions/``:

* ``<date>.plan`` — QGroundControl; ``<date>.kmz`` — DJI WPML; ``<date>.litchi.csv``
  — Litchi (``<date>-f<N>.*`` per flight when the battery needs several);
* ``<date>.kml`` / ``<date>.gis.kmz`` — the route and waypoints for a GIS;
* ``<date>.csv`` — the viewpoints, one row each (site frame and WGS84);
* ``<date>.json`` — viewpoints, flights and notes, for people and the viewer;

and ``reports/mission.json``. Nothing is written when the plan is refused (no origin,
a leg that cannot be routed safely, …): the error says why. With nothing on watch or
in alert no flight is planned and the report says so (``include_all`` plans every
subject, ``survey`` the full re-survey of the structure).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fortezza.config import SiteConfig
from fortezza.errors import UserError
from fortezza.io import Timer, atomic_write_bytes, atomic_write_json, fingerprint
from fortezza.site import SiteFolder, writes_site
from overlays.missions.acquisition import (
    AcquisitionConfig,
    check_pair_distances,
    check_shots,
    crack_shots,
    pair_shots,
    survey_camera,
    survey_shots,
)
from overlays.missions.formats import DjiConfig, flight_files, flight_summary
from overlays.missions.plan import Flight, FlightConfig, plan_flights, viewpoints_csv
from overlays.missions.safety import MESH_FILES, Clearance, load_site_mesh
from overlays.missions.viewpoints import (
    NoCameraError,
    Viewpoint,
    ViewpointConfig,
    marker_poses,
    pick_camera,
    plan_viewpoints,
)
from overlays.monitoring.alerts import Status

logger = logging.getLogger(__name__)

STEP = "mission"


@dataclass(frozen=True, kw_only=True)
class MissionConfig:
    """Options of `fortezza mission`."""

    date: str | None = None
    """ISO date naming the files; None: today (UTC)."""
    include_all: bool = False
    """Plan every pair, crack and sensor, not only those on watch or in alert."""
    survey: bool = False
    """Plan the full façade re-survey of the structure instead of the reinspection."""
    check_model: bool = True
    """Check shots and legs against the model (refuse to plan without one)."""
    viewpoints: ViewpointConfig = field(default_factory=ViewpointConfig)
    """How each subject's viewpoint is chosen (GSD, safety distance, camera)."""
    acquisition: AcquisitionConfig = field(default_factory=AcquisitionConfig)
    """The shots of each subject's acquisition set."""
    flight: FlightConfig = field(default_factory=FlightConfig)
    """The flights' parameters (home, speeds, battery, altitude limits)."""
    dji: DjiConfig = field(default_factory=DjiConfig)
    """DJI WPML aircraft and camera."""
    geoid_undulation_m: float | None = None
    """Geoid height N at the site, metres (KML altitudes AMSL = ellipsoidal − N)."""


@dataclass(frozen=True, kw_only=True)
class MissionResult:
    """What `run` wrote."""

    report: Path
    """reports/mission.json."""
    skipped: bool
    viewpoints: tuple[Viewpoint, ...] = ()
    """Every shot flown, in flight order."""
    flights: tuple[Flight, ...] = ()
    files: tuple[Path, ...] = ()
    plan: Path | None = None
    """The (first) QGroundControl .plan, None without a flight."""
    csv: Path | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)


def acquisition_set(
    subjects: list[Viewpoint],
    cfg: SiteConfig,
    site: SiteFolder,
    config: MissionConfig,
) -> list[Viewpoint]:
    """Each subject's viewpoint expanded into the shots its measuring step needs."""
    camera = pick_camera(cfg, config.viewpoints.camera_id)
    poses = marker_poses(site, cfg)
    hairline = {c.id for c in cfg.cracks if c.kind == "hairline"}
    shots: list[Viewpoint] = []
    for v in subjects:
        if v.kind == "pair":
            got = pair_shots(
                v,
                cfg=cfg,
                poses=poses,
                camera=camera,
                config=config.acquisition,
                safety_distance_m=config.viewpoints.safety_distance_m,
            )
        elif v.kind == "crack" and v.subject_id in hairline:
            got = crack_shots(v, cfg=cfg, poses=poses, camera=camera, config=config.acquisition)
        else:
            got = [dataclasses.replace(v, photos=config.acquisition.photos_per_shot)]
        if not got:
            logger.warning("%s: no shot of its acquisition set can be taken", v.id)
        shots += got
    return shots


@dataclass(frozen=True, kw_only=True)
class MissionPlan:
    """Flights planned in memory (nothing written)."""

    flights: tuple[Flight, ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def viewpoints(self) -> list[Viewpoint]:
        return [v for f in self.flights for v in f.viewpoints]


def plan_mission(
    site: SiteFolder,
    *,
    config: MissionConfig,
    statuses: Mapping[tuple[str, str], Status | tuple[Status, str]] | None = None,
    mesh: tuple[np.ndarray, np.ndarray] | None = None,
    timer: Timer | None = None,
    need_origin: bool = True,
) -> MissionPlan:
    """Subjects → acquisition sets → checks against the model → flights.

    statuses: as `plan_viewpoints` takes them (None: the monitoring store's).
    mesh: (vertices, faces) of the model, site frame (None: read from model/).
    need_origin: refuse without a geodetic origin (the flight files need one; the
        viewer draws the route without).

    Raises:
        UserError: no geodetic origin, no model (with `check_model`), a subject with no
            safe shot, a leg that cannot be routed safely, a viewpoint outside the
            altitude limits.
    """
    timer = timer or Timer()
    cfg = site.load_config()
    check_pair_distances(config.acquisition)
    notes: list[str] = []
    with timer("viewpoints"):
        try:
            if config.survey:
                subjects: list[Viewpoint] = []
            else:
                subjects = plan_viewpoints(
                    site,
                    config=config.viewpoints,
                    include_all=config.include_all,
                    statuses=statuses,
                )
            no_camera = None
        except NoCameraError as e:
            subjects, no_camera = [], str(e)
    if no_camera:
        return MissionPlan(
            notes=(f"{no_camera}; add the camera's sensor size and focal length to plan",)
        )
    if not subjects and not config.survey:
        return MissionPlan(notes=("no area on watch or in alert: no reinspection flight needed",))
    if cfg.site.origin is None and need_origin:
        raise UserError(
            "site.toml has no [site.origin] (lat_deg, lon_deg, alt_m): a flight cannot be "
            "georeferenced; add the site frame's WGS84 origin"
        )
    clearance = None
    with timer("model"):
        if config.check_model:
            if mesh is None:
                verts, faces, path = load_site_mesh(site)
                mesh = (verts, faces)
                logger.info("mission: checking against %s (%d triangles)", path, len(faces))
            clearance = Clearance(*mesh)
        else:
            mesh = None
            notes.append("not checked against the model (check_model off): review every leg")
    with timer("acquisition"):
        if config.survey:
            if mesh is None:
                raise UserError("a re-survey is laid out on the model: it needs the model check")
            camera = (
                pick_camera(cfg, config.viewpoints.camera_id)
                if config.viewpoints.camera_id
                else survey_camera(
                    cfg, config.acquisition, max_standoff_m=config.viewpoints.max_standoff_m
                )
            )
            shots = survey_shots(
                *mesh,
                camera=camera,
                config=config.acquisition,
                safety_distance_m=config.viewpoints.safety_distance_m,
            )
        else:
            camera = pick_camera(cfg, config.viewpoints.camera_id)
            shots = acquisition_set(subjects, cfg, site, config)
        if clearance is not None:
            shots, why = check_shots(
                shots,
                clearance,
                camera=camera,
                safety_distance_m=config.viewpoints.safety_distance_m,
                max_standoff_m=config.viewpoints.max_standoff_m,
                cover_tol_m=config.acquisition.cover_tol_m,
            )
            notes += why
            lost = {(s.kind, s.subject_id) for s in subjects} - {
                (s.kind, s.subject_id) for s in shots
            }
            if lost:
                about = [n for n in why if any(n.startswith(f"{k}-{i}") for k, i in lost)]
                raise UserError(
                    f"{', '.join(sorted(i for _, i in lost))}: no shot can be taken safely "
                    "with a view of the target (" + "; ".join(about[:3]) + ")"
                )
    if not shots:
        raise UserError("no viewpoint left to fly after the checks against the model")
    with timer("flights"):
        flights = plan_flights(
            shots,
            config=config.flight,
            clearance=clearance,
            safety_distance_m=config.viewpoints.safety_distance_m,
        )
    for f in flights:
        notes += list(f.notes)
    if len(flights) > 1:
        notes.append(
            f"{len(flights)} flights: the battery ({config.flight.battery_min:g} min, "
            f"{config.flight.reserve_fraction:.0%} reserve) does not hold them all"
        )
    return MissionPlan(flights=tuple(flights), notes=tuple(notes))


@writes_site("mission")
def run(
    site: SiteFolder,
    *,
    config: MissionConfig | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> MissionResult:
    """Plan the reinspection (or re-survey) flights and write the mission files.

    Raises:
        UserError: no geodetic origin, no model (with `check_model`), a leg that cannot
            be routed safely, a viewpoint outside the altitude limits — nothing written.
    """
    del show_progress  # seconds of work: nothing long enough for a bar
    config = config or MissionConfig()
    timer = Timer()
    cfg = site.load_config()
    day = config.date or dt.datetime.now(dt.UTC).date().isoformat()
    try:
        dt.date.fromisoformat(day)
    except ValueError:
        raise UserError(f"--date: {day!r} is not an ISO date (YYYY-MM-DD)") from None
    files = [site.config_path, site.report_path("monitor"), site.monitoring_db]
    files += [site.model_dir / n for n in MESH_FILES]
    if site.markers_dir.is_dir():
        files += sorted(site.markers_dir.glob("*.json"))
    fp = fingerprint(
        files=[f for f in files if f.exists()],
        options={"day": day, "cfg": dataclasses.asdict(config)},
    )
    out_json = site.missions_dir / f"{day}.json"
    if not force and site.cache.is_fresh(STEP, fp, [out_json, site.report_path(STEP)]):
        logger.info("mission: nothing changed since %s (--force to redo)", out_json)
        return MissionResult(skipped=True, report=site.report_path(STEP))
    plan = plan_mission(site, config=config, timer=timer)
    flights, notes = list(plan.flights), list(plan.notes)
    contents: dict[str, bytes] = {}
    if flights:
        assert cfg.site.origin is not None  # plan_mission refuses without one
        with timer("formats"):
            contents = flight_files(
                flights,
                cfg.site.origin,
                stem=day,
                config=config.flight,
                dji=config.dji,
                geoid_undulation_m=config.geoid_undulation_m,
            )
            contents[f"{day}.csv"] = viewpoints_csv(
                [v for f in flights for v in f.viewpoints], cfg.site.origin
            ).encode()
    shots = [v for f in flights for v in f.viewpoints]
    written: list[Path] = []
    if flights:
        for name, data in contents.items():
            p = site.missions_dir / name
            atomic_write_bytes(p, data)
            written.append(p)
    summary = flight_summary(flights)
    atomic_write_json(
        out_json,
        {
            "date": day,
            "viewpoints": [v.to_json() for v in shots],
            "flights": summary,
            "files": [p.name for p in written],
            "notes": notes,
        },
    )
    for n in notes:
        logger.info("mission: %s", n)
    plan_path = next((p for p in written if p.suffix == ".plan"), None)
    csv_path = site.missions_dir / f"{day}.csv" if flights else None
    report = site.write_report(
        STEP,
        {
            "seconds": timer.seconds,
            "date": day,
            "n_viewpoints": len(shots),
            "n_subjects": len({(v.kind, v.subject_id) for v in shots}),
            "n_photos": sum(v.photos for v in shots),
            "minutes": round(sum(f.duration_s for f in flights) / 60, 2),
            "by_status": {
                s: sum(v.status == s for v in shots) for s in ("alert", "watch", "normal")
            },
            "flights": summary,
            "files": [str(p.relative_to(site.root)) for p in written],
            "plan": None if plan_path is None else str(plan_path.relative_to(site.root)),
            "csv": None if csv_path is None else str(csv_path.relative_to(site.root)),
            "viewpoints": [
                {
                    k: v.to_json()[k]
                    for k in (
                        "id",
                        "status",
                        "shot",
                        "standoff_m",
                        "gsd_mm_per_px",
                        "needed_gsd_mm_per_px",
                        "in_frame",
                        "photos",
                        "reason",
                    )
                }
                for v in shots
            ],  # fmt: skip
            "notes": notes,
        },
    )
    site.cache.store(STEP, fp)
    return MissionResult(
        skipped=False,
        report=report,
        viewpoints=tuple(shots),
        flights=tuple(flights),
        files=tuple(written),
        plan=plan_path,
        csv=csv_path,
        notes=tuple(notes),
    )
