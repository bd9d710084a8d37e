"""`fortezza monitor`: load every measure into the store, fit baselines, raise alerts.

Reads ``markers/<epoch>.json`` (pair distances, openings, rotations; marker
positions), ``cracks/<epoch>/*.json`` (fine-crack widths) and the sensor CSV files
named in site.toml; writes them into the monitoring store (idempotent: a re-run
adds nothing twice, a new epoch is appended), judges every monitored series
(`verdicts.assess`) and writes ``reports/monitor.json``.

Everything is parsed before the store is touched, and all writes of a run are one
transaction: a malformed file stops the step with a message naming it (and the
line), and the store keeps what it had.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import math
import time
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fortezza.config import SiteConfig
from fortezza.io import Timer, fingerprint
from fortezza.progress import track
from fortezza.site import SiteFolder, writes_site
from overlays.cracks.io import CrackMeasurement
from overlays.cracks.io import load_all as load_crack_measurements
from overlays.markers.io import EpochMarkers, PairEntry
from overlays.markers.io import load_all as load_marker_epochs
from overlays.monitoring.alerts import STATUS_RANK, Alert
from overlays.monitoring.baseline import BaselineConfig, Temperature, best_thermal_lag
from overlays.monitoring.notify import send_pending
from overlays.monitoring.sensors import SensorData, check_kind, read_sensor_csv
from overlays.monitoring.store import STORE_URL_ENV, NewMeasurement, Store, epoch_time, open_store
from overlays.monitoring.verdicts import assess, limits_for

logger = logging.getLogger(__name__)

STEP = "monitor"

ROTATION_AXES = ("x", "y", "z")
#: Sensor quantities judged (daily means): kind -> quantities.
SENSOR_ASSESSED = {"crackmeter": ("opening",), "tiltmeter": ("tilt_x", "tilt_y")}


@dataclass(frozen=True, kw_only=True)
class MonitorConfig:
    """Options of the step (thresholds and limits are declared in site.toml)."""

    store_url: str | None = None
    """SQLAlchemy URL of the store; None: ``$FORTEZZA_STORE_URL``, else
    ``SITE/monitoring.sqlite``."""
    strict: bool = True
    """A malformed sensor row is an error (False: skipped and listed in the report)."""
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    """Seasonal-model options."""


@dataclass(frozen=True, kw_only=True)
class MonitorResult:
    """What `run` did."""

    report: Path
    """reports/monitor.json."""
    skipped: bool
    """True when nothing changed since the last run (and not forced)."""
    store_url: str
    counts: dict[str, int] = field(default_factory=dict)
    n_alerts: int = 0
    statuses: dict[str, dict[str, str]] = field(default_factory=dict)
    """{"pair": {"27-20": "alert"}, "crack": {...}, "sensor": {...}}."""


def _num(x: Any) -> float | None:
    if x is None:
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _pair_values(p: PairEntry) -> dict[str, tuple[float | None, float | None]]:
    """Quantity → (value, σ) of a pair's scalar measures, None where not computed."""
    d_sigma = p.displacement_sigma_mm or (None, None, None)
    delta_sigma = _num(p.delta_distance_sigma_mm)
    return {
        "distance_mm": (p.distance_mm, p.distance_sigma_mm),
        "delta_distance_mm": (
            p.delta_distance_mm,
            p.distance_sigma_mm if delta_sigma is None else delta_sigma,
        ),
        "opening_mm": (p.opening_mm, d_sigma[0]),
        "sliding_mm": (p.sliding_mm, d_sigma[1]),
        "out_of_plane_mm": (p.out_of_plane_mm, d_sigma[2]),
    }


def _rotation_rows(p: PairEntry, t: dt.datetime, epoch: str) -> dict[str, NewMeasurement]:
    """Quantity → value of the rotation about each crack axis and of its magnitude."""
    if p.rotation_deg is None or any(_num(x) is None for x in p.rotation_deg):
        return {}
    r = np.array(p.rotation_deg)
    s = (
        None
        if p.rotation_sigma_deg is None
        else np.array([_num(x) or 0.0 for x in p.rotation_sigma_deg])
    )
    out = {
        f"rotation_{ax}_deg": NewMeasurement(
            time=t, value=float(r[k]), sigma=None if s is None else float(s[k]), epoch=epoch
        )
        for k, ax in enumerate(ROTATION_AXES)
    }
    norm = float(np.linalg.norm(r))
    sn = None
    if s is not None:
        sn = (
            float(np.sqrt(np.sum((r / norm) ** 2 * s**2))) if norm > 0 else float(np.linalg.norm(s))
        )
    out["rotation_deg"] = NewMeasurement(time=t, value=norm, sigma=sn, epoch=epoch)
    return out


def _pair_rows(epochs: list[EpochMarkers]) -> dict[tuple[str, str], list[NewMeasurement]]:
    """{(pair id, quantity): values} from the marker maps."""
    out: dict[tuple[str, str], list[NewMeasurement]] = defaultdict(list)
    for em in epochs:
        if em.status != "ok":
            continue
        t = epoch_time(dt.date.fromisoformat(em.epoch))
        for p in em.pairs:
            for q, (value, sigma) in _pair_values(p).items():
                if (v := _num(value)) is not None:
                    m = NewMeasurement(time=t, value=v, sigma=_num(sigma), epoch=em.epoch)
                    out[(p.id, q)].append(m)
            for q, m in _rotation_rows(p, t, em.epoch).items():
                out[(p.id, q)].append(m)
    return out


def _marker_rows(epochs: list[EpochMarkers]) -> dict[tuple[str, str], list[NewMeasurement]]:
    out: dict[tuple[str, str], list[NewMeasurement]] = defaultdict(list)
    for em in epochs:
        if em.status != "ok":
            continue
        t = epoch_time(dt.date.fromisoformat(em.epoch))
        for m in em.markers:
            for k, ax in enumerate(("x", "y", "z")):
                sig = float(math.sqrt(max(m.center_cov_mm2[k, k], 0.0))) / 1000.0
                out[(str(m.id), f"{ax}_m")].append(
                    NewMeasurement(
                        time=t, value=float(m.center_site_m[k]), sigma=sig, epoch=em.epoch
                    )
                )
    return out


def _crack_rows(
    records: list[CrackMeasurement],
) -> tuple[dict[tuple[str, str], list[NewMeasurement]], int]:
    """Widths per crack and epoch: the max (and its σ) and the mean over close-ups."""
    grouped: dict[tuple[str, str], list[CrackMeasurement]] = defaultdict(list)
    failed = 0
    for rec in records:
        if not rec.crack:
            logger.warning("%s: no crack id, skipped", rec.path)
            continue
        if rec.status != "ok" or _num(rec.max_width_mm) is None:
            failed += 1
            continue
        grouped[(rec.crack, rec.epoch)].append(rec)
    out: dict[tuple[str, str], list[NewMeasurement]] = defaultdict(list)
    for (crack, epoch), recs in sorted(grouped.items(), key=lambda kv: kv[0][1]):
        t = epoch_time(dt.date.fromisoformat(epoch))
        best = max(recs, key=lambda r: float(r.max_width_mm or 0.0))
        out[(crack, "max_width_mm")].append(
            NewMeasurement(
                time=t,
                value=float(best.max_width_mm or 0.0),
                sigma=_num(best.max_sigma_mm),
                epoch=epoch,
            )
        )
        means = [m for r in recs if (m := _num(r.mean_width_mm)) is not None]
        if means:
            out[(crack, "mean_width_mm")].append(
                NewMeasurement(time=t, value=float(np.mean(means)), sigma=None, epoch=epoch)
            )
    return out, failed


def daily_means(
    times: Sequence[dt.datetime], values: Sequence[float] | np.ndarray
) -> tuple[list[dt.datetime], np.ndarray]:
    """Daily means of readings (`times` UTC): the days (at noon UTC) and the means."""
    acc: dict[dt.date, list[float]] = defaultdict(list)
    for t, v in zip(times, values, strict=True):
        acc[t.date()].append(v)
    days = sorted(acc)
    return [epoch_time(d) for d in days], np.array([np.mean(acc[d]) for d in days])


def _read_sensors(
    site: SiteFolder, cfg: SiteConfig, *, strict: bool, warnings: list[str]
) -> dict[str, SensorData]:
    data = {}
    named = set()
    for s in cfg.sensors:
        path = (site.root / s.csv).resolve()
        named.add(path)
        if not path.exists():
            msg = f"sensor {s.id}: {site.root / s.csv} not found; its readings are not updated"
            logger.warning(msg)
            warnings.append(msg)
            continue
        d = read_sensor_csv(path, sensor_id=s.id, strict=strict)
        for w in check_kind(s, d) + list(d.skipped):
            logger.warning(w)
            warnings.append(w)
        data[s.id] = d
    if site.sensors_dir.is_dir():
        for p in sorted(site.sensors_dir.glob("*.csv")):
            if p.resolve() not in named:
                msg = f"{p}: no sensor in site.toml reads this file (unknown sensor); ignored"
                logger.warning(msg)
                warnings.append(msg)
    return data


def _inputs(site: SiteFolder, cfg: SiteConfig) -> list[Path]:
    files = [site.config_path]
    if site.markers_dir.is_dir():
        files += sorted(site.markers_dir.glob("*.json"))
    if site.cracks_dir.is_dir():
        files += sorted(site.cracks_dir.glob("*/*.json"))
    files += [site.root / s.csv for s in cfg.sensors if (site.root / s.csv).exists()]
    if site.sensors_dir.is_dir():
        files += sorted(site.sensors_dir.glob("*.csv"))
    return sorted(set(files))


@writes_site("monitor")
def run(
    site: SiteFolder,
    *,
    config: MonitorConfig | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> MonitorResult:
    """Load measures into the store, assess them, write ``reports/monitor.json``.

    Args:
        site: the site folder.
        config: where the store is, how strict the sensor files are read, the
            seasonal model (`MonitorConfig`).
        force: redo even if no input changed.
    """
    import os

    config = config or MonitorConfig()
    store_url, strict, baseline = config.store_url, config.strict, config.baseline
    timer = Timer()
    cfg = site.load_config()
    target = store_url or site
    fp = fingerprint(
        files=_inputs(site, cfg),
        options={
            "strict": strict,
            "baseline": baseline,
            "store": store_url or os.environ.get(STORE_URL_ENV),
        },
    )
    outputs = [site.report_path(STEP)]
    if store_url is None and not os.environ.get(STORE_URL_ENV):
        outputs.append(site.monitoring_db)
    if not force and site.cache.is_fresh(STEP, fp, outputs):
        logger.info("monitor: inputs unchanged, nothing to do (--force to redo)")
        with open_store(target, site_key=cfg.site.name) as store:
            # Nothing new to judge, but a notification that failed is tried again,
            # and a sensor may have gone silent since.
            send_pending(store, cfg.notify, site=cfg.site.name)
            silence = sensor_silence(store, cfg)
            body = site.read_report(STEP) or {}
            if silence != body.get("sensor_data", {}):
                for sid, info in silence.items():
                    if info["status"] == "no data":
                        body.setdefault("status", {}).setdefault("sensor", {})[sid] = "no data"
                body["sensor_data"] = silence
                site.write_report(STEP, body)
                for w in _silence_warnings(silence, cfg):
                    logger.warning(w)
            return MonitorResult(
                skipped=True,
                store_url=store.url,
                counts=store.counts(),
                statuses=body.get("status", {}),
                report=outputs[0],
            )

    warnings: list[str] = []
    with timer("read"):
        epochs = load_marker_epochs(site, warnings=warnings)
        cracks, n_failed = _crack_rows(load_crack_measurements(site, warnings=warnings))
        sensors = _read_sensors(site, cfg, strict=strict, warnings=warnings)
        pairs = _pair_rows(epochs)
        markers = _marker_rows(epochs)
    known_pairs = {p.id for p in cfg.pairs}
    for pid in sorted({p for p, _ in pairs} - known_pairs):
        warnings.append(f"markers/: pair {pid!r} is not in site.toml; stored anyway")

    with open_store(target, site_key=cfg.site.name) as store:
        before = store.counts()["measurements"]
        with timer("load"), store.transaction(site_name=cfg.site.name) as tx:
            for p in cfg.pairs:
                tx.subject("pair", p.id, crack=p.crack, detail={"markers": list(p.markers)})
            for c in cfg.cracks:
                tx.subject(
                    "crack",
                    c.id,
                    name=c.name,
                    detail={"kind": c.kind, "width_limit_mm": c.width_limit_mm},
                )
            for s in cfg.sensors:
                tx.subject(
                    "sensor",
                    s.id,
                    crack=s.crack,
                    detail={"kind": s.kind, "position": list(s.position), "csv": s.csv},
                )
            for m in cfg.markers.list:
                tx.subject(
                    "marker",
                    str(m.id),
                    detail={"size_m": m.size_m, "stable": m.stable, "side": m.side},
                )
            for em in epochs:
                tx.epoch(em.epoch, status=em.status)
            for (pid, q), rows in pairs.items():
                unit = "deg" if q.endswith("_deg") else "mm"
                tx.add_measurements("pair", pid, q, rows, unit=unit, source="markers")
            for (mid, q), rows in markers.items():
                tx.add_measurements("marker", mid, q, rows, unit="m", source="markers")
            for (cid, q), rows in cracks.items():
                tx.add_measurements("crack", cid, q, rows, unit="mm", source="cracks")
            for sid, d in track(sensors.items(), "sensors → store", show=show_progress):
                src = f"sensor:{Path(next(s.csv for s in cfg.sensors if s.id == sid)).as_posix()}"
                for col in d.columns:
                    times, vals = d.series(col.quantity)
                    tx.add_measurements(
                        "sensor", sid, col.quantity,
                        [NewMeasurement(time=t, value=float(v)) for t, v in zip(times, vals, strict=True)],
                        unit=col.unit, source=src,
                    )  # fmt: skip
        with timer("assess"):
            models = _assess_all(store, cfg, baseline=baseline, show_progress=show_progress)
        counts = store.counts()
        counts["new_measurements"] = counts["measurements"] - before
        counts["failed_closeups"] = n_failed
        events = store.alerts()
        watch_events = [a for a in store.alerts(include_watch=True) if a.status == "watch"]
        statuses: dict[str, dict[str, str]] = {"pair": {}, "crack": {}, "sensor": {}}
        current = store.current()
        for kind in statuses:
            ids = (
                [p.id for p in cfg.pairs]
                if kind == "pair"
                else [c.id for c in cfg.cracks]
                if kind == "crack"
                else [s.id for s in cfg.sensors]
            )
            for i in ids:
                statuses[kind][i] = store.status(kind, i)  # type: ignore[arg-type]
        url = store.url
        # The verdicts are committed: a notification that fails cannot lose them.
        notes = send_pending(store, cfg.notify, site=cfg.site.name)
        silence = sensor_silence(store, cfg)
        for sid, info in silence.items():
            if info["status"] == "no data":
                statuses["sensor"][sid] = "no data"
        for w in _silence_warnings(silence, cfg):
            logger.warning(w)
            warnings.append(w)
    body = {
        "seconds": timer.seconds,
        "store": url,
        "counts": counts,
        "epochs": [em.epoch for em in epochs],
        "n_alerts": len(events),
        "alerts": [a.to_json() for a in events],
        "watch_events": len(watch_events),
        "status": statuses,
        "current": [a.to_json() for a in current if STATUS_RANK[a.status] > 0],
        "models": models,
        "notifications": notes.to_json(),
        "sensor_data": silence,
        "warnings": warnings
        + [
            f"notification {f['event']} to {f['target']} failed: {f['error']}" for f in notes.failed
        ],
    }
    report = site.write_report(STEP, body)
    site.cache.store(STEP, fp)
    logger.info(
        "monitor: %d measurements (%d new), %d alert(s); store %s",
        counts["measurements"], counts["new_measurements"], len(events), url,
    )  # fmt: skip
    return MonitorResult(
        skipped=False,
        store_url=url,
        counts=counts,
        n_alerts=len(events),
        statuses=statuses,
        report=report,
    )


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def sensor_silence(store: Store, cfg: SiteConfig) -> dict[str, dict[str, Any]]:
    """Sensors with `silent_after_hours`: their newest reading and whether they went
    silent ({id: {last_reading, silent_hours, status: "ok" | "no data"}})."""
    now = _now()
    out: dict[str, dict[str, Any]] = {}
    for s in cfg.sensors:
        if s.silent_after_hours is None:
            continue
        latest = [
            p.time
            for q in store.quantities("sensor", s.id)
            if (p := store.latest("sensor", s.id, q)) is not None
        ]
        last = max(latest) if latest else None
        hours = None if last is None else (now - last).total_seconds() / 3600
        silent = hours is None or hours > s.silent_after_hours
        out[s.id] = {
            "last_reading": None if last is None else last.isoformat(),
            "silent_hours": None if hours is None else round(hours, 2),
            "status": "no data" if silent else "ok",
        }
    return out


def _silence_warnings(silence: dict[str, dict[str, Any]], cfg: SiteConfig) -> list[str]:
    limit = {s.id: s.silent_after_hours for s in cfg.sensors}
    return [
        f"sensor {sid}: no data "
        + (f"for {d['silent_hours']:.1f} h" if d["last_reading"] else "at all")
        + f" (silent after {limit[sid]:g} h): check the logger and its upload"
        for sid, d in silence.items()
        if d["status"] == "no data"
    ]


@dataclass(kw_only=True)
class _Job:
    """One series to judge."""

    kind: str
    subject_id: str
    quantity: str
    times: list[dt.datetime]
    values: np.ndarray
    sigmas: np.ndarray
    unit: str
    raw_times: list[dt.datetime] | None = None
    """For daily means of a sensor: the reading times (temperature is averaged alike)."""
    width_limit_mm: float | None = None
    crack: str | None = None


def _jobs(store: Store, cfg: SiteConfig) -> list[_Job]:
    jobs: list[_Job] = []
    for s in cfg.sensors:
        for q in SENSOR_ASSESSED.get(s.kind, ()):
            pts = store.series("sensor", s.id, q)
            if pts:
                raw = [p.time for p in pts]
                t, v = daily_means(raw, [p.value for p in pts])
                unit = store.quantities("sensor", s.id).get(q, "")
                jobs.append(_Job(kind="sensor", subject_id=s.id, quantity=q, times=t, values=v,
                                 sigmas=np.zeros(len(v)), unit=unit, raw_times=raw, crack=s.crack))  # fmt: skip
    for p in cfg.pairs:
        q = "opening_mm" if store.series("pair", p.id, "opening_mm") else "delta_distance_mm"
        for quantity in (q, "rotation_deg"):
            pts = store.series("pair", p.id, quantity)
            if pts:
                t, v, sg = _points(pts)
                unit = "deg" if quantity.endswith("_deg") else "mm"
                jobs.append(_Job(kind="pair", subject_id=p.id, quantity=quantity, times=t, values=v,
                                 sigmas=sg, unit=unit, crack=p.crack))  # fmt: skip
    for c in cfg.cracks:
        pts = store.series("crack", c.id, "max_width_mm")
        if pts:
            t, v, sg = _points(pts)
            jobs.append(_Job(kind="crack", subject_id=c.id, quantity="max_width_mm", times=t, values=v,
                             sigmas=sg, unit="mm", width_limit_mm=c.width_limit_mm, crack=c.id))  # fmt: skip
    return jobs


def _long_enough(job: _Job, baseline: BaselineConfig) -> bool:
    return (
        len(job.times) >= baseline.min_points
        and (job.times[-1] - job.times[0]).days >= baseline.min_span_days
    )


def _assess_all(
    store: Store, cfg: SiteConfig, *, baseline: BaselineConfig, show_progress: bool
) -> dict[str, Any]:
    """Judge every monitored series; returns the model summaries for the report."""
    th = cfg.thresholds
    temps = [
        ([p.time for p in pts], np.array([p.value for p in pts]))
        for s in cfg.sensors
        if s.kind == "temperature_humidity" and (pts := store.series("sensor", s.id, "temperature"))
    ]
    temperature = Temperature(temps)
    jobs = _jobs(store, cfg)

    def temp_of(job: _Job, tau: float) -> np.ndarray | None:
        if not temperature:
            return None
        if job.raw_times is not None:
            return temperature.daily_effective(job.raw_times, tau)
        return temperature.effective(job.times, tau)

    def temp_everywhere(job: _Job) -> bool:
        t = temp_of(job, 0.0)
        return t is not None and not np.isnan(t).any()

    # Thermal inertia: fitted on the long dense sensor series, used for every series.
    lag = baseline.thermal_lag_days
    lags = [
        best_thermal_lag(
            j.times,
            j.values,
            j.sigmas,
            temperature,
            alert_sigma=th.seasonal_sigma,
            raw_times=j.raw_times,
            config=baseline,
        )  # fmt: skip
        for j in jobs
        if temperature
        and j.raw_times is not None
        and _long_enough(j, baseline)
        and temp_everywhere(j)
    ]
    if lags:
        lag = float(np.median(lags))
    models: dict[str, Any] = {
        "thermal_lag_days": lag,
        "temperature_sensors": len(temps),
        "series": {},
    }
    results: list[tuple[_Job, list[Alert]]] = []
    sensor_steps: list[tuple[str, str | None, Any]] = []
    for job in track(jobs, "baselines", show=show_progress):
        verdicts, fit = assess(
            job.kind, job.subject_id, job.quantity, job.times, job.values, job.sigmas,
            unit=job.unit, thresholds=th,
            limits=limits_for(job.kind, job.quantity, th, width_limit_mm=job.width_limit_mm),
            temperature=temp_of(job, lag), thermal_lag_days=lag, config=baseline,
        )  # fmt: skip
        results.append((job, verdicts))
        if fit is not None and job.kind == "sensor":
            sensor_steps += [
                (f"{job.subject_id} {job.quantity}", job.crack, st) for st in fit.steps
            ]
        models["series"][f"{job.kind}/{job.subject_id}/{job.quantity}"] = {
            "method": verdicts[-1].method if verdicts else "none",
            "n": len(job.values),
            **({"model": fit.summary()} if fit is not None else {}),
        }
    # An epoch alert says which sensor of the same crack saw the change, and when.
    for job, verdicts in results:
        if job.kind == "sensor":
            continue
        for i, a in enumerate(verdicts):
            if not (a.onset and a.status == "alert") or i == 0:
                continue
            lo, hi = job.times[i - 1], job.times[i]
            seen = [
                f"{name} changed by {st.size:+.3g} on {st.onset.date()}"
                for name, crack, st in sensor_steps
                if (crack is None or crack == job.crack) and lo < st.before <= hi
            ]
            if seen:
                verdicts[i] = dataclasses.replace(a, message=a.message + "; " + "; ".join(seen))
    with store.transaction() as tx:
        for job, verdicts in results:
            tx.replace_assessments(job.kind, job.subject_id, job.quantity, verdicts)  # type: ignore[arg-type]
    return models


def _points(pts) -> tuple[list[dt.datetime], np.ndarray, np.ndarray]:
    return (
        [p.time for p in pts],
        np.array([p.value for p in pts], dtype=float),
        np.array([np.nan if p.sigma is None else p.sigma for p in pts], dtype=float),
    )


def follow(
    site: SiteFolder,
    *,
    config: MonitorConfig | None = None,
    every_s: float = 60.0,
    runs: int | None = None,
    show_progress: bool = False,
) -> Iterator[MonitorResult]:
    """Run the step every `every_s` seconds (`runs` times, or until interrupted),
    yielding each result: new sensor rows and marker maps are taken in as they
    arrive (the store keeps each reading once), an unchanged folder is skipped,
    and a sensor that goes silent gets "no data"."""
    n = 0
    while runs is None or n < runs:
        if n:
            time.sleep(every_s)
        yield run(site, config=config, show_progress=show_progress)
        n += 1
