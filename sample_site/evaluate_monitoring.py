"""Monitoring against the sample site's ground truth: are the right things flagged?

Reads the monitoring store (after `fortezza monitor`) and ``ground_truth/``
(``epochs.json``: the anomalous epoch and the time of the jump; ``sensors.json``:
the noise-free crackmeter and tiltmeter series; ``scene.json``: the motion model)
and returns:

* pairs: how many pairs raise an alert at the anomalous epoch; alerts at other
  epochs are *false*, except first crossings after the jump of a limit the true
  state does exceed (*late*);
* sensors: for the crackmeter and tiltmeter, the time between the alert and the
  true jump, alerts more than 1.5 days from it (false), the fitted jump against
  the true one, and the RMS of the seasonal baseline against the true daily means
  (the jump's own day left out);
* the fitted thermal lag against the true thermal time constant;
* rate alerts (the trend's rate or its acceleration): true when the true rate of
  that quantity (a line and the wall temperature fitted to the noise-free series
  before the jump) is beyond the rate limit, false otherwise;
* a creep scenario (`creep_scenario`): the crackmeter's own series with its true
  trend and jump taken out, a creep added from a known day, and its own measured
  noise kept, judged by the same `verdicts.assess`: days from the creep's start to
  the rate alert, from the true crossing of the opening limit to the limit alert,
  and alerts before the creep (false). It is built on the evaluation side, so the
  photos and the truth the quick preset renders stay as they are.
"""

from __future__ import annotations

import datetime as dt
from collections import defaultdict
from typing import Any

import numpy as np

from fortezza.errors import UserError
from fortezza.io import read_json
from fortezza.site import SiteFolder
from overlays.monitoring.alerts import Criterion
from overlays.monitoring.baseline import YEAR_DAYS, Temperature, years_since
from overlays.monitoring.pipeline import daily_means
from overlays.monitoring.verdicts import assess, limits_for, rate_limit_for

SENSOR_TOLERANCE = dt.timedelta(days=1.5)
RATE_METHODS: tuple[Criterion, ...] = ("rate", "acceleration")
#: The creep scenario: this rate, from this many days after the first reading.
CREEP_MM_PER_YEAR = 1.5
CREEP_START_DAYS = 120


def _t(s: str) -> dt.datetime:
    t = dt.datetime.fromisoformat(s)
    return t if t.tzinfo else t.replace(tzinfo=dt.UTC)


def _daily_truth(times: list[str], values: np.ndarray) -> dict[dt.date, float]:
    acc: dict[dt.date, list[float]] = defaultdict(list)
    for s, v in zip(times, values, strict=True):
        acc[_t(s).date()].append(float(v))
    return {d: float(np.mean(v)) for d, v in acc.items()}


def evaluate(site: SiteFolder) -> dict[str, Any]:
    from overlays.monitoring.store import open_store

    gt = site.ground_truth_dir
    try:
        epochs = read_json(gt / "epochs.json")
    except FileNotFoundError:
        raise UserError(f"{gt}: no epochs.json (not a sample site?)") from None
    if not site.report_path("monitor").exists():
        raise UserError("no monitoring results: run `fortezza monitor SITE` first")
    anomaly_epochs = set(epochs.get("anomaly_epochs") or [])
    anomaly_time = _t(epochs["anomaly_time"])
    cfg = site.load_config()
    with open_store(site, create=False) as store:
        alerts = store.alerts()
        assessments = {
            (a.subject_id, a.quantity): store.assessments("sensor", a.subject_id, a.quantity)
            for a in store.current("sensor")
        }
        n_epochs = len(store.epochs())
    pair_ids = [p.id for p in cfg.pairs]
    flagged = {
        a.subject_id
        for a in alerts
        if a.kind == "pair" and a.time.date().isoformat() in anomaly_epochs
    }
    truth_pairs = read_json(gt / "pairs.json") if (gt / "pairs.json").exists() else {}
    th = cfg.thresholds
    first_anomaly = min(anomaly_epochs) if anomaly_epochs else "9999-12-31"

    def truly_beyond(pair: str, quantity: str, epoch: str) -> bool:
        rec = next((r for r in truth_pairs.get(epoch, []) if r["id"] == pair), None)
        if rec is None:
            return False
        if quantity == "rotation_deg":
            return float(np.linalg.norm(rec["rotation_deg"])) > th.rotation_alert_deg
        return abs(float(rec.get(quantity) or 0.0)) > th.opening_alert_mm

    false_pairs, late_pairs = [], []
    for a in alerts:
        epoch = a.time.date().isoformat()
        if a.kind != "pair" or epoch in anomaly_epochs:
            continue
        row = {"pair": a.subject_id, "quantity": a.quantity, "epoch": epoch, "message": a.message}
        # After the jump, a first crossing of a limit the true state really exceeds
        # is late, not false.
        if epoch > first_anomaly and truly_beyond(a.subject_id, a.quantity, epoch):
            late_pairs.append(row)
        else:
            false_pairs.append(row)
    out: dict[str, Any] = {
        "pairs_flagged_at_anomaly": len(flagged & set(pair_ids)),
        "pairs": len(pair_ids),
        "late_pair_alerts": len(late_pairs),
        "false_pair_alerts": len(false_pairs),
        "epochs": n_epochs,
        "anomaly_epochs": sorted(anomaly_epochs),
    }
    if false_pairs:
        out["false_pair_alert_list"] = false_pairs
    sensors = read_json(gt / "sensors.json") if (gt / "sensors.json").exists() else {}
    series = sensors.get("_series", {})
    truth_by = {}
    if "CM1_opening_mm" in series:
        truth_by[("CM1", "opening")] = np.asarray(series["CM1_opening_mm"], float)
    if "TL1_tilt_deg" in series:
        tl = np.asarray(series["TL1_tilt_deg"], float).reshape(-1, 2)
        truth_by[("TL1", "tilt_x")], truth_by[("TL1", "tilt_y")] = tl[:, 0], tl[:, 1]
    with open_store(site, create=False) as store:
        temperature = Temperature(
            [
                ([p.time for p in pts], np.array([p.value for p in pts]))
                for sn in cfg.sensors
                if sn.kind == "temperature_humidity"
                and (pts := store.series("sensor", sn.id, "temperature"))
            ]
        )
    scene = read_json(gt / "scene.json") if (gt / "scene.json").exists() else {}
    tau = float(scene.get("motion", {}).get("thermal_tau_days") or 3.0)
    times = series.get("time", [])
    t_all = [_t(s) for s in times]
    sensor_rows: dict[str, Any] = {}
    n_false_sensor = n_false_rate = 0
    for (sid, q), truth in truth_by.items():
        unit = "deg" if q.startswith("tilt") else "mm"
        rate_limit = rate_limit_for(unit, th)
        true_rate = _true_rate(t_all, truth, temperature, tau, before=anomaly_time)
        truly_creeping = rate_limit is not None and abs(true_rate) > rate_limit
        mine = [a for a in alerts if a.kind == "sensor" and a.subject_id == sid and a.quantity == q]
        rate_alerts = [a for a in mine if a.method in RATE_METHODS]
        other = [a for a in mine if a.method not in RATE_METHODS]
        near = [a for a in other if abs(a.time - anomaly_time) <= SENSOR_TOLERANCE]
        n_false_sensor += len(other) - len(near)
        if not truly_creeping:
            n_false_rate += len(rate_alerts)
        i_after = next((i for i, t in enumerate(t_all) if t >= anomaly_time), None)
        true_jump = None
        if i_after is not None and i_after > 0:
            true_jump = float(truth[i_after] - truth[i_after - 1])
        daily = _daily_truth(times, truth)
        verdicts = assessments.get((sid, q), [])
        err = [
            v.expected - daily[v.time.date()]
            for v in verdicts
            if v.expected is not None
            and v.time.date() in daily
            and abs(v.time - anomaly_time) > SENSOR_TOLERANCE
        ]
        step = next((a for a in near if "level change" in a.message), None)
        sensor_rows[f"{sid}.{q}"] = {
            "alerts": len(other),
            "alert_time_error_h": None
            if not near
            else round((near[0].time - anomaly_time).total_seconds() / 3600, 1),
            "true_jump": true_jump,
            "fitted_jump": None if step is None else step.residual,
            "baseline_rms": float(np.sqrt(np.mean(np.square(err)))) if err else None,
            "true_rate_per_year": true_rate,
            "rate_alerts": len(rate_alerts),
            "rate_alert_correct": bool(rate_alerts) == truly_creeping,
        }
    out["false_rate_alerts"] = n_false_rate
    out["false_sensor_alerts"] = n_false_sensor
    out["sensors"] = sensor_rows
    report = site.read_report("monitor") or {}
    out["thermal_lag_days"] = report.get("models", {}).get("thermal_lag_days")
    out["true_thermal_tau_days"] = scene.get("motion", {}).get("thermal_tau_days")
    if ("CM1", "opening") in truth_by:
        out["creep_scenario"] = creep_scenario(
            site, truth_by[("CM1", "opening")], t_all, times, temperature,
            anomaly_time=anomaly_time, true_rate=sensor_rows["CM1.opening"]["true_rate_per_year"],
            lag=float(out["thermal_lag_days"] or tau),
        )  # fmt: skip
    return out


def _true_rate(
    t_all: list[dt.datetime],
    truth: np.ndarray,
    temperature: Temperature,
    tau: float,
    *,
    before: dt.datetime,
) -> float:
    """Rate (unit/year) of a noise-free hourly series before `before`: a line and the
    wall temperature (the site's air temperature through the true thermal lag)."""
    keep = [i for i, t in enumerate(t_all) if t < before - SENSOR_TOLERANCE]
    if len(keep) < 48 or not temperature:
        return 0.0
    raw = [t_all[i] for i in keep]
    days, y = daily_means(raw, truth[keep])
    temp = temperature.daily_effective(raw, tau)
    ok = ~np.isnan(temp)
    yrs = years_since(days)
    X = np.column_stack([np.ones(len(days)), yrs - yrs.mean(), temp - np.nanmean(temp)])[ok]
    beta, *_ = np.linalg.lstsq(X, y[ok], rcond=None)
    return float(beta[1])


def creep_scenario(
    site: SiteFolder,
    truth: np.ndarray,
    t_all: list[dt.datetime],
    times: list[str],
    temperature: Temperature,
    *,
    anomaly_time: dt.datetime,
    true_rate: float,
    lag: float,
) -> dict[str, Any]:
    """CM1 creeping through its opening limit (see the module docstring)."""
    from overlays.monitoring.store import open_store

    cfg = site.load_config()
    th = cfg.thresholds
    with open_store(site, create=False) as store:
        pts = store.series("sensor", "CM1", "opening")
    if not pts or len(truth) < 48:
        raise UserError("no CM1 readings in the store: run `fortezza monitor SITE` first")
    raw = [p.time for p in pts]
    days, measured = daily_means(raw, [p.value for p in pts])
    t0 = t_all[0]
    yrs_h = np.array([(t - t0).total_seconds() / 86400 / YEAR_DAYS for t in t_all])
    i_jump = next((i for i, t in enumerate(t_all) if t >= anomaly_time), None)
    jump = np.zeros(len(t_all))
    if i_jump is not None and i_jump > 0:
        jump[i_jump:] = truth[i_jump] - truth[i_jump - 1]
    start = days[0] + dt.timedelta(days=CREEP_START_DAYS)
    creep = CREEP_MM_PER_YEAR * np.clip(
        np.array([(t - start).total_seconds() / 86400 / YEAR_DAYS for t in t_all]), 0, None
    )
    scenario = _daily_truth(times, truth - jump - true_rate * yrs_h + creep)
    base = _daily_truth(times, truth)
    keep = [i for i, d in enumerate(days) if d.date() in scenario]
    days = [days[i] for i in keep]
    true_y = np.array([scenario[d.date()] for d in days])
    noise = np.array([measured[i] - base[days[k].date()] for k, i in enumerate(keep)])
    y = true_y + noise
    verdicts, _ = assess(
        "sensor", "CM1 (creep scenario)", "opening", days, y, np.zeros(len(y)), unit="mm",
        thresholds=th, limits=limits_for("sensor", "opening", th),
        temperature=temperature.daily_effective([r for r in raw if r.date() in scenario], lag),
        thermal_lag_days=lag,
    )  # fmt: skip

    def first(criteria: tuple[Criterion, ...]) -> dt.datetime | None:
        return next(
            (
                a.time
                for a in verdicts
                if any((f := a.finding(c)) and f.status == "alert" for c in criteria)
            ),
            None,
        )

    crossing = next(
        (d for d, v in zip(days, true_y, strict=True) if abs(v - true_y[0]) > th.opening_alert_mm),
        None,
    )
    rate_at, limit_at = first(RATE_METHODS), first(("limits",))
    return {
        "creep_mm_per_year": CREEP_MM_PER_YEAR,
        "creep_start": start.date().isoformat(),
        "rate_alert_days_after_start": None if rate_at is None else (rate_at - start).days,
        "true_limit_crossing": None if crossing is None else crossing.date().isoformat(),
        "limit_alert_days_after_crossing": None
        if limit_at is None or crossing is None
        else (limit_at - crossing).days,
        "alerts_before_creep": sum(
            a.onset and a.status == "alert" and a.time < start for a in verdicts
        ),
    }
