"""Verdicts: every value of a series judged normal / watch / alert.

`assess` fits the seasonal model of `baseline.py` when the series is long enough and
reads the studentised residuals and level changes; otherwise it applies the fixed
limits of site.toml (`limits_for`); design limits (crack widths) apply always. The
rules are those of `alerts.py` and docs/monitoring.md.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fortezza.config import Thresholds
from overlays.monitoring.alerts import (
    ROTATION_WATCH_FRACTION,
    STATUS_RANK,
    WIDTH_WATCH_FRACTION,
    Alert,
    Status,
    classify_limits,
    classify_residual,
    worst,
)
from overlays.monitoring.baseline import (
    YEAR_DAYS,
    BaselineConfig,
    SeasonalFit,
    Step,
    fit_seasonal,
    years_since,
)


@dataclass(frozen=True, kw_only=True)
class Limits:
    """Fixed limits for one quantity (magnitudes, same unit as the series)."""

    watch: float | None
    alert: float | None
    relative: bool
    """Judge the change since the first value (crackmeters) rather than the value."""
    always: bool = False
    """Apply even when a seasonal model exists (design limits: crack widths)."""


def limits_for(
    kind: str, quantity: str, th: Thresholds, *, width_limit_mm: float | None = None
) -> Limits | None:
    """The site.toml limits that apply to a quantity, or None (not judged by limits)."""
    if quantity in ("opening_mm", "delta_distance_mm") and kind == "pair":
        return Limits(watch=th.opening_watch_mm, alert=th.opening_alert_mm, relative=False)
    if quantity == "opening" and kind == "sensor":
        return Limits(watch=th.opening_watch_mm, alert=th.opening_alert_mm, relative=True)
    if quantity == "rotation_deg" and kind == "pair":
        a = th.rotation_alert_deg
        return Limits(watch=ROTATION_WATCH_FRACTION * a, alert=a, relative=False)
    if quantity in ("tilt_x", "tilt_y") and kind == "sensor":
        a = th.rotation_alert_deg
        return Limits(watch=ROTATION_WATCH_FRACTION * a, alert=a, relative=True)
    if quantity == "max_width_mm" and kind == "crack":
        a = width_limit_mm or th.width_alert_mm
        return Limits(watch=WIDTH_WATCH_FRACTION * a, alert=a, relative=False, always=True)
    return None


def _fmt(v: float) -> str:
    return f"{v:+.3g}"


def assess(
    kind: str,
    subject_id: str,
    quantity: str,
    times: Sequence[dt.datetime],
    values: np.ndarray,
    sigmas: np.ndarray,
    *,
    unit: str,
    thresholds: Thresholds,
    limits: Limits | None,
    temperature: np.ndarray | None,
    thermal_lag_days: float | None,
    config: BaselineConfig = BaselineConfig(),
) -> tuple[list[Alert], SeasonalFit | None]:
    """Verdicts on every value of one series (oldest first), and the model used.

    `values`, `sigmas` (n,) in `unit`; sigma NaN/0 = unknown. `temperature` (n,)
    T_eff, °C (or None). Seasonal model when the series is long enough, otherwise
    `limits`; design limits (``limits.always``) apply in both cases.
    """
    n = len(values)
    y = np.asarray(values, dtype=float)
    s = np.maximum(np.nan_to_num(np.asarray(sigmas, dtype=float), nan=0.0), config.resolution(unit))
    alert_sigma = thresholds.seasonal_sigma
    span = (times[-1] - times[0]).total_seconds() / 86400.0 if n else 0.0
    seasonal = n >= config.min_points and span >= config.min_span_days
    if seasonal and temperature is not None and np.isnan(temperature).any():
        temperature = None
    fit = None
    statuses: list[Status] = ["normal"] * n
    messages = [""] * n
    expected: list[float | None] = [None] * n
    resid: list[float | None] = [None] * n
    rsig: list[float | None] = [None] * n
    lim_val: list[float | None] = [None] * n
    forced_onset = [False] * n
    method = "seasonal" if seasonal else "limits"
    if seasonal:
        fit = fit_seasonal(
            times, y, s, temperature=temperature, thermal_lag_days=thermal_lag_days,
            alert_sigma=alert_sigma, config=config,
        )  # fmt: skip
        step_at = {st.index: st for st in fit.steps}
        since: Step | None = None
        zs = fit.z
        dense = n >= 3 and float(np.median(np.diff(years_since(times)))) * YEAR_DAYS <= 1.5
        for i in range(n):
            z = float(zs[i])
            st: Status = classify_residual(z, alert_sigma=alert_sigma)
            if dense and st != "normal" and abs(z) <= 2 * alert_sigma:
                # Daily series: one day beyond the limit is a glitch until its
                # neighbour agrees (same sign, same level), else one level down.
                nb = [
                    float(zs[j])
                    for j in (i - 1, i + 1)
                    if 0 <= j < n and np.sign(zs[j]) == np.sign(z)
                ]
                if not any(
                    STATUS_RANK[classify_residual(x, alert_sigma=alert_sigma)] >= STATUS_RANK[st]
                    for x in nb
                ):
                    st = "watch" if st == "alert" else "normal"
            msg = f"{_fmt(y[i] - fit.expected[i])} {unit} from the seasonal baseline ({z:+.1f} σ)"
            expected[i], resid[i], rsig[i] = (
                float(fit.expected[i]),
                float(y[i] - fit.expected[i]),
                float(fit.residual_sigma[i]),
            )
            lim_val[i] = alert_sigma
            if i in step_at:
                since = step_at[i]
                st = "alert"
                forced_onset[i] = True
                expected[i] = float(fit.expected[i] - since.size)
                resid[i] = float(y[i] - expected[i])
                rsig[i] = since.sigma
                msg = (
                    f"level change of {_fmt(since.size)} ± {since.sigma:.2g} {unit} between "
                    f"{since.after.date()} and {since.before.date()}"
                )
            elif since is not None and STATUS_RANK[st] < STATUS_RANK["watch"]:
                st = "watch"
                msg = (
                    f"after the level change of {_fmt(since.size)} {unit} on {since.onset.date()}; "
                    + msg
                )
            statuses[i], messages[i] = st, msg
    if limits is not None and (not seasonal or limits.always):
        ref = y[0] if limits.relative and n else 0.0
        for i in range(n):
            mag = abs(y[i] - ref)
            st, lim = classify_limits(mag, watch=limits.watch, alert=limits.alert)
            what = "change" if limits.relative else quantity
            lmsg = f"{what} {y[i] - ref:+.4g} {unit}" + (
                f" beyond the {st} limit {lim:g} {unit}"
                if st != "normal"
                else f" within limits (alert at {lim:g})"
            )
            if not seasonal or STATUS_RANK[st] > STATUS_RANK[statuses[i]]:
                if not seasonal:
                    lim_val[i] = lim
                    method = "limits"
                statuses[i] = worst([statuses[i], st])
                messages[i] = lmsg if not seasonal or st != "normal" else messages[i]
    out = []
    prev: Status = "normal"
    for i in range(n):
        onset = forced_onset[i] or STATUS_RANK[statuses[i]] > STATUS_RANK[prev]
        out.append(
            Alert(
                kind=kind,
                subject_id=subject_id,
                quantity=quantity,
                time=times[i],
                value=float(y[i]),
                expected=expected[i],
                residual=resid[i],
                sigma=rsig[i],
                limit=lim_val[i],
                status=statuses[i],
                method=method,  # type: ignore[arg-type]
                message=messages[i],
                onset=onset and statuses[i] != "normal",
            )
        )
        prev = statuses[i]
    return out, fit
