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
* the fitted thermal lag against the true thermal time constant.
"""

from __future__ import annotations

import datetime as dt
from collections import defaultdict
from typing import Any

import numpy as np

from fortezza.errors import UserError
from fortezza.io import read_json
from fortezza.site import SiteFolder

SENSOR_TOLERANCE = dt.timedelta(days=1.5)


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
    sensor_rows: dict[str, Any] = {}
    n_false_sensor = 0
    for (sid, q), truth in truth_by.items():
        mine = [a for a in alerts if a.kind == "sensor" and a.subject_id == sid and a.quantity == q]
        near = [a for a in mine if abs(a.time - anomaly_time) <= SENSOR_TOLERANCE]
        n_false_sensor += len(mine) - len(near)
        times = series["time"]
        t_all = [_t(s) for s in times]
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
            "alerts": len(mine),
            "alert_time_error_h": None
            if not near
            else round((near[0].time - anomaly_time).total_seconds() / 3600, 1),
            "true_jump": true_jump,
            "fitted_jump": None if step is None else step.residual,
            "baseline_rms": float(np.sqrt(np.mean(np.square(err)))) if err else None,
        }
    out["false_sensor_alerts"] = n_false_sensor
    out["sensors"] = sensor_rows
    report = site.read_report("monitor") or {}
    scene = read_json(gt / "scene.json") if (gt / "scene.json").exists() else {}
    out["thermal_lag_days"] = report.get("models", {}).get("thermal_lag_days")
    out["true_thermal_tau_days"] = scene.get("motion", {}).get("thermal_tau_days")
    return out
