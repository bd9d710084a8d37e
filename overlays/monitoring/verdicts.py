"""Verdicts: every value of a series judged normal / watch / alert, on every criterion.

`assess` judges each value on (docs/monitoring.md, `alerts.py`):

1. **limits** — the change since the reference epoch (a crack's width) against the
   fixed limits of site.toml (`limits_for`), always, seasonal or not;
2. **rate** and **acceleration** — the trend's rate over the last year, and its rise
   over the rate before, against the rate limit (`rate.py`);
3. **seasonal** — the studentised residual of the seasonal model and its level
   changes (`baseline.py`), once the series is long enough.

Each limit is judged with the measure's σ at ``thresholds.alert_confidence``. A
value's status is the worst of its findings; it starts an episode (``onset``) when
its status is worse than the previous value's, when a criterion newly reaches
"alert", or at a level change.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from fortezza.config import Thresholds
from overlays.monitoring.alerts import (
    CRITERIA,
    ROTATION_WATCH_FRACTION,
    STATUS_RANK,
    WIDTH_WATCH_FRACTION,
    Alert,
    Finding,
    Status,
    classify_residual,
    classify_with_sigma,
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
from overlays.monitoring.rate import RateConfig, RateEstimate, rates


@dataclass(frozen=True, kw_only=True)
class Limits:
    """Fixed limits for one quantity (magnitudes, same unit as the series)."""

    watch: float | None
    alert: float | None
    relative: bool
    """Judge the change since the first value (crackmeters) rather than the value."""
    always: bool = False
    """A design limit (crack widths): applies even under ``AlertRule(limits_always=False)``."""


@dataclass(frozen=True, kw_only=True)
class AlertRule:
    """Which criteria judge a series; the defaults are the rule of docs/monitoring.md."""

    limits_always: bool = True
    """Fixed limits judge seasonal series too (False: only design limits do)."""
    rates: bool = True
    """Judge the trend's rate and its acceleration."""
    with_sigma: bool = True
    """Judge limits with the measure's σ at the confidence (False: the value alone)."""

    @classmethod
    def previous(cls) -> AlertRule:
        """The rule before rates and σ were judged (the benchmarks' baseline): the
        seasonal residual alone once a series is seasonal, fixed limits on the value
        alone before."""
        return cls(limits_always=False, rates=False, with_sigma=False)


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


def rate_limit_for(unit: str, th: Thresholds) -> float | None:
    """The rate limit (unit/year) of a series in `unit`, or None (rate not judged)."""
    return {"mm": th.rate_alert_mm_per_year, "deg": th.rate_alert_deg_per_year}.get(unit)


def _fmt(v: float) -> str:
    return f"{v:+.3g}"


@dataclass
class _Seasonal:
    fit: SeasonalFit
    findings: list[Finding]
    forced_onset: list[bool]
    expected: list[float]
    residual: list[float]
    sigma: list[float]


def _seasonal(
    times: Sequence[dt.datetime],
    y: np.ndarray,
    s: np.ndarray,
    *,
    unit: str,
    alert_sigma: float,
    temperature: np.ndarray | None,
    thermal_lag_days: float | None,
    config: BaselineConfig,
) -> _Seasonal:
    """The seasonal residual's and level changes' findings on every value."""
    n = len(y)
    fit = fit_seasonal(
        times, y, s, temperature=temperature, thermal_lag_days=thermal_lag_days,
        alert_sigma=alert_sigma, config=config,
    )  # fmt: skip
    step_at = {st.index: st for st in fit.steps}
    since: Step | None = None
    zs = fit.z
    dense = n >= 3 and float(np.median(np.diff(years_since(times)))) * YEAR_DAYS <= 1.5
    out = _Seasonal(fit, [], [False] * n, [], [], [])
    for i in range(n):
        z = float(zs[i])
        st: Status = classify_residual(z, alert_sigma=alert_sigma)
        if dense and st != "normal" and abs(z) <= 2 * alert_sigma:
            # Daily series: one day beyond the limit is a glitch until its
            # neighbour agrees (same sign, same level), else one level down.
            nb = [
                float(zs[j]) for j in (i - 1, i + 1) if 0 <= j < n and np.sign(zs[j]) == np.sign(z)
            ]
            if not any(
                STATUS_RANK[classify_residual(x, alert_sigma=alert_sigma)] >= STATUS_RANK[st]
                for x in nb
            ):
                st = "watch" if st == "alert" else "normal"
        msg = f"{_fmt(y[i] - fit.expected[i])} {unit} from the seasonal baseline ({z:+.1f} σ)"
        expected = float(fit.expected[i])
        resid, rsig = float(y[i] - expected), float(fit.residual_sigma[i])
        if i in step_at:
            since = step_at[i]
            st = "alert"
            out.forced_onset[i] = True
            expected = float(fit.expected[i] - since.size)
            resid, rsig = float(y[i] - expected), since.sigma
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
        out.findings.append(
            Finding(criterion="seasonal", status=st, message=msg, measure=z, sigma=1.0, limit=alert_sigma)
        )  # fmt: skip
        out.expected.append(expected)
        out.residual.append(resid)
        out.sigma.append(rsig)
    return out


def _limit_findings(
    y: np.ndarray, s: np.ndarray, limits: Limits, *, quantity: str, unit: str, k: float,
    confidence: float | None,
) -> list[Finding]:  # fmt: skip
    """The fixed limits' finding on every value: the value (or its change since the
    first) and its σ."""
    ref, ref_s = (y[0], s[0]) if limits.relative and len(y) else (0.0, 0.0)
    what = "change" if limits.relative else quantity
    out = []
    for v, sv in zip(y, s, strict=True):
        d = float(v - ref)
        sig = float(np.hypot(sv, ref_s))
        st, why = classify_with_sigma(
            abs(d), sig, watch=limits.watch, alert=limits.alert, k=k, unit=unit,
            confidence=confidence,
        )  # fmt: skip
        out.append(
            Finding(
                criterion="limits",
                status=st,
                message=f"{what} {d:+.4g} ± {sig:.2g} {unit}: {why}",
                measure=d,
                sigma=sig,
                limit=limits.alert,
            )
        )
    return out


def _rate_findings(
    est: RateEstimate, *, limit: float, unit: str, confidence: float, window_days: float
) -> list[Finding]:
    """The rate's and the acceleration's findings on one value."""
    u = f"{unit}/year"
    st, why = classify_with_sigma(
        abs(est.rate), est.sigma, watch=None, alert=limit, k=est.k, unit=u, confidence=confidence
    )
    if st == "watch" and est.sigma >= limit:
        # Too few values yet to tell a rate from the seasons: no verdict, said so.
        st, why = "normal", f"not yet known to better than the limit {limit:g} {u}"
    out = [
        Finding(
            criterion="rate",
            status=st,
            message=f"rate {_fmt(est.rate)} ± {est.sigma:.2g} {u} over the last "
            f"{window_days:.0f} days: {why}",
            measure=est.rate,
            sigma=est.sigma,
            limit=limit,
        )
    ]
    if est.previous is not None and est.change_sigma is not None:
        rise = float(np.sign(est.rate)) * (est.rate - est.previous)
        st, why = classify_with_sigma(
            max(rise, 0.0), est.change_sigma, watch=None, alert=limit, k=est.k, unit=u,
            confidence=confidence,
        )  # fmt: skip
        out.append(
            Finding(
                criterion="acceleration",
                status=st,
                message=f"rate {'rose' if rise > 0 else 'went'} from {_fmt(est.previous)} to "
                f"{_fmt(est.rate)} {u} since {est.window_start.date()} "
                f"(by {rise:+.3g} ± {est.change_sigma:.2g}): {why}",
                measure=rise,
                sigma=est.change_sigma,
                limit=limit,
            )
        )
    return out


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
    rate_config: RateConfig = RateConfig(),
    rule: AlertRule = AlertRule(),
) -> tuple[list[Alert], SeasonalFit | None]:
    """Verdicts on every value of one series (oldest first), and the seasonal model.

    `values`, `sigmas` (n,) in `unit`; sigma NaN/0 = unknown (the instrument's
    resolution is used). `temperature` (n,) T_eff, °C (or None).
    """
    n = len(values)
    y = np.asarray(values, dtype=float)
    s = np.maximum(np.nan_to_num(np.asarray(sigmas, dtype=float), nan=0.0), config.resolution(unit))
    alert_sigma = thresholds.seasonal_sigma
    conf = thresholds.alert_confidence
    span = (times[-1] - times[0]).total_seconds() / 86400.0 if n else 0.0
    seasonal = n >= config.min_points and span >= config.min_span_days
    if temperature is not None and np.isnan(temperature).any():
        temperature = None
    findings: list[list[Finding]] = [[] for _ in range(n)]
    forced_onset = [False] * n
    sea: _Seasonal | None = None
    if seasonal:
        sea = _seasonal(
            times, y, s, unit=unit, alert_sigma=alert_sigma, temperature=temperature,
            thermal_lag_days=thermal_lag_days, config=config,
        )  # fmt: skip
        forced_onset = sea.forced_onset
        for i, f in enumerate(sea.findings):
            findings[i].append(f)
    if limits is not None and (rule.limits_always or not seasonal or limits.always):
        k = float(stats.norm.ppf(conf)) if rule.with_sigma else 0.0
        for i, f in enumerate(
            _limit_findings(
                y, s, limits, quantity=quantity, unit=unit, k=k,
                confidence=conf if rule.with_sigma else None,
            )
        ):  # fmt: skip
            findings[i].append(f)
    rate_limit = rate_limit_for(unit, thresholds)
    if rule.rates and rate_limit is not None and n:
        excluded = None
        if sea is not None:
            # Isolated outliers only: a run of large residuals is a change the rate
            # must see, not values to leave out.
            big = np.abs(sea.fit.z) > config.robust_c
            nb = np.zeros(n, bool)
            nb[1:] |= big[:-1]
            nb[:-1] |= big[1:]
            excluded = big & ~nb
        estimates = rates(
            times, y, s, confidence=conf, temperature=temperature,
            steps=sea.fit.steps if sea else (), bends=sea.fit.rate_changes if sea else (),
            excluded=excluded, config=rate_config,
        )  # fmt: skip
        for i, est in enumerate(estimates):
            if est is not None:
                findings[i] += _rate_findings(
                    est, limit=rate_limit, unit=unit, confidence=conf,
                    window_days=rate_config.window_days,
                )  # fmt: skip
    out = []
    prev: Status = "normal"
    prev_alert: set[str] = set()
    for i in range(n):
        fs = tuple(sorted(findings[i], key=lambda f: CRITERIA.index(f.criterion)))
        st = worst(f.status for f in fs)
        primary = next((f for f in fs if f.status == st), None)
        in_alert = {f.criterion for f in fs if f.status == "alert"}
        newly = in_alert - prev_alert
        if newly and STATUS_RANK[st] <= STATUS_RANK[prev] and not forced_onset[i]:
            # The episode goes on, a criterion newly in alert starts one: it leads.
            primary = next(f for f in fs if f.criterion in newly)
        onset = (
            forced_onset[i] or STATUS_RANK[st] > STATUS_RANK[prev] or bool(in_alert - prev_alert)
        )
        msgs = [f.message for f in fs if f.status != "normal"]
        if not msgs and primary is not None:
            msgs = [primary.message]
        out.append(
            Alert(
                kind=kind,
                subject_id=subject_id,
                quantity=quantity,
                time=times[i],
                value=float(y[i]),
                expected=None if sea is None else sea.expected[i],
                residual=None if sea is None else sea.residual[i],
                sigma=None if sea is None else sea.sigma[i],
                limit=None if primary is None else primary.limit,
                status=st,
                method="limits" if primary is None else primary.criterion,
                message="; ".join(msgs),
                onset=onset and st != "normal",
                findings=fs,
            )
        )
        # Criteria in alert during this episode (reset when the series is normal again):
        # one that re-crosses within the episode (a limit, with the seasons) starts nothing.
        prev, prev_alert = st, (prev_alert | in_alert) if st != "normal" else set()
    return out, None if sea is None else sea.fit
