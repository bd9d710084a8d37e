"""Seasonal baselines: what a measure should be now, given the weather and its history.

A masonry crack breathes with the seasons (cold contracts the blocks and opens it),
creeps slowly, and sometimes jumps. The model of one series y(t) (a pair's opening,
a crackmeter's daily mean, a fine crack's width) is

    y(t) = a + b·(t - t0) + c·T_eff(t) [+ d·sin 2πt/yr + e·cos 2πt/yr] + Σ δ_k·H(t - τ_k) + ε

* ``T_eff`` is the air temperature of the site's temperature sensors seen through the
  wall's thermal inertia: an exponential filter with time constant ``thermal_lag_days``
  (fitted on dense sensor series by a grid search, else the configured default);
* the annual harmonic replaces the temperature term when there is no temperature
  sensor, and joins it once 1.5 years of data separate the two;
* the filter starts from the mean of its first ``thermal_lag_days``, which the wall's
  true temperature at the start need not be: the difference decays as
  exp(-(t - t_1)/τ) from the series' first value t_1, and a dense series (three values
  or more within 3τ of its start) gets that term, so the start-up of the filter is
  not mistaken for a level change in the first days;
* level changes ``δ_k`` at unknown times ``τ_k`` (a block that slipped) are found by a
  likelihood-ratio search over every split of the series, accepted when the step is
  significant (t > ``step_t_min``) and larger than ``alert_sigma`` × the scatter;
  a change of the trend's rate (a creep that starts: a bend, ``max(0, t - τ)``) is
  searched alike and kept when significant, so that one line does not leave the
  residuals of a creeping series structured (the rate itself is judged by
  `rate.py`);
* the fit is a robust (Tukey biweight) weighted least squares with weights
  1/(σ_i² + s²), where σ_i is each value's own uncertainty and s the model scatter
  solved from the residuals' MAD, so one anomaly does not drag the baseline.

Each value is judged (`verdicts.assess`) by its studentised residual z = r / sqrt((σ_i² + s²)(1 - h_ii)):
``|z| > alert_sigma`` (site.toml's ``thresholds.seasonal_sigma``) is an alert, above
``alert_sigma - 1`` a watch; the first value after a level change is an alert, later
ones stay on watch. In daily (dense) series a level needs two consecutive days of
the same sign, or one beyond ``2 × alert_sigma``: a one-day glitch of a logger is
not an alert (it stays a watch). A series too short for this (fewer than ``min_points`` values, or
spanning less than ``min_span_days``) is judged by the fixed limits of site.toml
(`alerts.classify_limits`).
"""

from __future__ import annotations

import datetime as dt
import logging
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

logger = logging.getLogger(__name__)

YEAR_DAYS = 365.25
_EPOCH0 = dt.datetime(2000, 1, 1, tzinfo=dt.UTC)


@dataclass(frozen=True, kw_only=True)
class BaselineConfig:
    """When and how the seasonal model is fitted."""

    min_points: int = 8
    """Fewest values for a seasonal model; fewer → fixed limits."""
    min_span_days: float = 300.0
    """Shortest time span for a seasonal model ("a year of data")."""
    harmonic_with_temperature_days: float = 540.0
    """Span from which the annual harmonic joins the temperature term."""
    max_steps: int = 2
    """Most level changes searched for in one series."""
    max_rate_changes: int = 1
    """Most changes of the trend's rate (bends) searched for in one series."""
    step_t_min: float = 5.0
    """Significance (t statistic) a level change needs."""
    robust_c: float = 4.685
    """Tukey biweight constant, in standard deviations."""
    thermal_lag_days: float = 1.0
    """Default time constant of the wall's thermal inertia, days."""
    lag_start_values: int = 3
    """Values within 3 τ of a series' start from which the filter's start-up transient
    is fitted (`_lag_start`); a sparser series has converged by its second value."""
    lag_grid_days: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0)
    """Time constants tried on dense sensor series."""
    resolution_by_unit: tuple[tuple[str, float], ...] = (("mm", 0.01), ("deg", 0.001))
    """Smallest standard uncertainty credited to a value, per unit: a crackmeter's
    0.01 mm, a tiltmeter's 0.001°. Keeps a near-perfect fit from alerting on
    micrometres; values with a larger own σ are unaffected."""

    def resolution(self, unit: str) -> float:
        return dict(self.resolution_by_unit).get(unit, 0.0)


def years_since(times: Sequence[dt.datetime]) -> np.ndarray:
    """Times as decimal years since 2000-01-01 UTC (the model's time axis)."""
    return np.array([(t - _EPOCH0).total_seconds() / 86400.0 / YEAR_DAYS for t in times])


class Temperature:
    """The site's air temperature, from every temperature sensor, filtered by inertia.

    `times` (UTC) and `values` (°C) of each sensor; queries outside a sensor's
    coverage (± 1 day) are NaN for that sensor; sensors are averaged.
    """

    def __init__(self, records: Sequence[tuple[Sequence[dt.datetime], np.ndarray]]) -> None:
        self._series = []
        for times, values in records:
            if len(times) < 2:
                continue
            t = years_since(times) * YEAR_DAYS  # days
            v = np.asarray(values, dtype=float)
            ok = ~np.isnan(v)
            if ok.sum() >= 2:
                self._series.append((t[ok], v[ok]))
        self._cache: dict[float, list[np.ndarray]] = {}

    def __bool__(self) -> bool:
        return bool(self._series)

    def _filtered(self, tau_days: float) -> list[np.ndarray]:
        if tau_days not in self._cache:
            out = []
            for t, v in self._series:
                if tau_days <= 0:
                    out.append(v)
                    continue
                f = np.empty_like(v)
                f[0] = v[: max(1, int(np.searchsorted(t, t[0] + tau_days)))].mean()
                # Exact response of dT_eff/dt = (T - T_eff)/tau to T linear between
                # samples (irregular steps allowed).
                dtd = np.maximum(np.diff(t), 1e-9)
                e = np.exp(-dtd / tau_days)
                slope_tau = np.diff(v) / dtd * tau_days
                for i in range(1, len(v)):
                    f[i] = (
                        v[i]
                        - slope_tau[i - 1]
                        + (f[i - 1] - v[i - 1] + slope_tau[i - 1]) * e[i - 1]
                    )
                out.append(f)
            self._cache[tau_days] = out
        return self._cache[tau_days]

    def daily_effective(self, raw_times: Sequence[dt.datetime], tau_days: float) -> np.ndarray:
        """Mean T_eff over each UTC day of `raw_times` (days sorted), °C: the
        temperature that matches a daily mean of readings taken at those times."""
        temp = self.effective(raw_times, tau_days)
        acc: dict[dt.date, list[float]] = {}
        for t, v in zip(raw_times, temp, strict=True):
            acc.setdefault(t.date(), []).append(float(v))
        return np.array([np.mean(acc[d]) for d in sorted(acc)])

    def effective(self, times: Sequence[dt.datetime], tau_days: float) -> np.ndarray:
        """T_eff at `times`, °C (NaN where no sensor covers the time)."""
        q = years_since(times) * YEAR_DAYS
        cols = []
        for (t, _), f in zip(self._series, self._filtered(tau_days), strict=True):
            x = np.interp(q, t, f)
            x[(q < t[0] - 1.0) | (q > t[-1] + 1.0)] = np.nan
            cols.append(x)
        if not cols:
            return np.full(len(q), np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: NaN is right
            return np.nanmean(np.vstack(cols), axis=0)


@dataclass(frozen=True, kw_only=True)
class Step:
    """A level change found in a series."""

    index: int
    """First value that departs from the old level (the onset)."""
    after: dt.datetime
    """Time of the last value at the old level."""
    before: dt.datetime
    """Time of the first value at the new level (the change happened in between)."""
    onset: dt.datetime
    """Time of the first value that departs from the old level."""
    size: float
    sigma: float


@dataclass(frozen=True, kw_only=True)
class SeasonalFit:
    """A fitted seasonal model of one series."""

    terms: tuple[str, ...]
    """Columns of the design: const, trend_per_year, per_degc, sin, cos, step_k."""
    coef: dict[str, float]
    coef_sigma: dict[str, float]
    scatter: float
    """Model scatter s (beyond each value's own σ), unit of the series."""
    thermal_lag_days: float | None
    steps: tuple[Step, ...] = ()
    rate_changes: tuple[int, ...] = ()
    """Indices of the first value after each change of the trend's rate (bend)."""
    z: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    """Studentised residual of every value."""
    expected: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    residual_sigma: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def summary(self) -> dict:
        return {
            "terms": list(self.terms),
            "coef": self.coef,
            "coef_sigma": self.coef_sigma,
            "scatter": self.scatter,
            "thermal_lag_days": self.thermal_lag_days,
            "steps": [
                {
                    "between": [s.after.isoformat(), s.before.isoformat()],
                    "size": s.size,
                    "sigma": s.sigma,
                }
                for s in self.steps
            ],
        }


# --- robust weighted least squares ----------------------------------------------------------


def _scatter(r: np.ndarray, s_meas: np.ndarray, w_ok: np.ndarray, dof_factor: float) -> float:
    """s such that the MAD of r / sqrt(σ² + s²) is that of a unit normal."""
    rr, ss = np.abs(r[w_ok]), s_meas[w_ok]
    if len(rr) == 0:
        return 0.0

    def f(s: float) -> float:
        return float(np.median(rr / np.sqrt(ss**2 + s**2 + 1e-300))) / 0.6745 * dof_factor

    if float(np.ptp(ss)) == 0.0:  # one σ for all (or none): closed form
        total = float(np.median(rr)) / 0.6745 * dof_factor
        return math.sqrt(max(total**2 - float(ss[0]) ** 2, 0.0))
    if f(0.0) <= 1.0:
        return 0.0
    lo, hi = 0.0, float(rr.max() * 10 + 1e-12)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) > 1.0 else (lo, mid)
    return hi


def _wls(X: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    sw = np.sqrt(w)
    A = X * sw[:, None]
    beta, *_ = np.linalg.lstsq(A, y * sw, rcond=None)
    cov = np.linalg.pinv(A.T @ A)
    return beta, cov


def robust_fit(
    X: np.ndarray, y: np.ndarray, s_meas: np.ndarray, *, c: float = 4.685, iters: int = 50
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Tukey-biweight IRLS; returns (beta, cov of beta, scatter s, robust weights)."""
    n, p = X.shape
    dof = math.sqrt(n / max(n - p, 1))
    rw = np.ones(n)
    s = 0.0
    beta = np.zeros(p)
    for _ in range(iters):
        var = s_meas**2 + s**2
        var = np.where(var > 0, var, 1e-12)
        beta_new, _ = _wls(X, y, rw / var)
        r = y - X @ beta_new
        s = _scatter(r, s_meas, rw > 0, dof)
        u = r / np.sqrt(np.where(s_meas**2 + s**2 > 0, s_meas**2 + s**2, 1e-12)) / c
        rw_new = np.where(np.abs(u) < 1, (1 - u**2) ** 2, 0.0)
        done = np.allclose(beta_new, beta, rtol=1e-9, atol=1e-12) and np.allclose(rw_new, rw)
        beta, rw = beta_new, rw_new
        if done:
            break
    var = s_meas**2 + s**2
    var = np.where(var > 0, var, 1e-12)
    _, cov = _wls(X, y, np.maximum(rw, 1e-6) / var)
    return beta, cov, s, rw


def _lag_start(
    t_years: np.ndarray, tau_days: float | None, config: BaselineConfig
) -> np.ndarray | None:
    """exp(-(t - t_1)/τ): how an error of the wall temperature's starting value fades
    through the thermal lag (None when τ is 0 or the series has fewer than
    `config.lag_start_values` values within 3 τ of its start)."""
    if not tau_days or tau_days <= 0 or len(t_years) == 0:
        return None
    d = (t_years - t_years[0]) * YEAR_DAYS
    if int((d < 3 * tau_days).sum()) < config.lag_start_values:
        return None
    return np.exp(-d / tau_days)


def _design(
    t_years: np.ndarray, temp: np.ndarray | None, harmonic: bool, lag_start: np.ndarray | None
) -> tuple[np.ndarray, list[str]]:
    cols = [np.ones_like(t_years), t_years - t_years.mean()]
    names = ["const", "trend_per_year"]
    if temp is not None:
        cols.append(temp - temp.mean())
        names.append("per_degc")
        if lag_start is not None:
            cols.append(lag_start)
            names.append("lag_start")
    if harmonic:
        cols += [np.sin(2 * np.pi * t_years), np.cos(2 * np.pi * t_years)]
        names += ["sin", "cos"]
    return np.column_stack(cols), names


def _best_column(
    X: np.ndarray, y: np.ndarray, w: np.ndarray, H: np.ndarray, ks: np.ndarray
) -> tuple[int, float, float, float] | None:
    """Of the candidate columns H (n, m) at indices ks, the one that best explains
    the residual of y on X: (index, coefficient, sigma, t statistic).

    Every candidate at once: the column, weighted and projected off the design,
    explains (e_k·r)² / (e_k·e_k) of the residual sum of squares r·r.
    """
    n, p = X.shape
    if n - p - 1 < 2 or len(ks) == 0:
        return None
    sw = np.sqrt(w)
    Q, _ = np.linalg.qr(X * sw[:, None])
    yw = y * sw
    r = yw - Q @ (Q.T @ yw)
    rss0 = float(r @ r)
    Hw = H * sw[:, None]
    E = Hw - Q @ (Q.T @ Hw)
    ee = np.einsum("ij,ij->j", E, E)
    er = E.T @ r
    ok = ee > 1e-12 * n
    if not ok.any():
        return None
    red = np.where(ok, er**2 / np.where(ok, ee, 1.0), 0.0)
    best = int(np.argmax(red))
    scale2 = max(rss0 - red[best], 1e-300) / (n - p - 1)
    size = float(er[best] / ee[best])
    return (
        int(ks[best]),
        size,
        float(math.sqrt(scale2 / ee[best])),
        float(math.sqrt(red[best] / scale2)),
    )


def _find_step(
    X: np.ndarray, y: np.ndarray, w: np.ndarray, taken: set[int]
) -> tuple[int, float, float, float] | None:
    """Best single level change (>= 2 values on each side): (index, size, sigma, t)."""
    n = len(y)
    if n < 4:
        return None
    ks = np.array([k for k in range(2, n - 1) if k not in taken], dtype=int)
    H = (np.arange(n)[:, None] >= ks[None, :]).astype(float)
    return _best_column(X, y, w, H, ks)


def _find_rate_change(
    X: np.ndarray, y: np.ndarray, w: np.ndarray, t_years: np.ndarray, taken: set[int]
) -> tuple[int, float, float, float] | None:
    """Best single change of the trend's rate (a bend, >= 3 values on each side):
    (index, change of rate per year, sigma, t)."""
    n = len(y)
    if n < 6:
        return None
    ks = np.array([k for k in range(3, n - 2) if k not in taken], dtype=int)
    H = np.clip(t_years[:, None] - t_years[ks][None, :], 0.0, None)
    return _best_column(X, y, w, H, ks)


def fit_seasonal(
    times: Sequence[dt.datetime],
    y: np.ndarray,
    sigma: np.ndarray,
    *,
    temperature: np.ndarray | None,
    thermal_lag_days: float | None,
    alert_sigma: float,
    config: BaselineConfig = BaselineConfig(),
) -> SeasonalFit:
    """Fit the seasonal model (with level changes) to one series.

    `y` and `sigma` (n,) in the series' unit (sigma 0 = unknown); `temperature` (n,)
    T_eff in °C at each time, or None.
    """
    t = years_since(times)
    span_days = (t.max() - t.min()) * YEAR_DAYS
    harmonic = temperature is None or span_days >= config.harmonic_with_temperature_days
    X0, names = _design(t, temperature, harmonic, _lag_start(t, thermal_lag_days, config))
    n = len(y)
    idx = np.arange(n)
    # Level changes: {index where the new level holds: index of a transitional value
    # or None}. A change inside one averaging period (a daily mean half before, half
    # after) shows as two adjacent steps of one sign: they merge into one change,
    # the value in between is given its own parameter (it belongs to neither level).
    steps: dict[int, int | None] = {}
    # Changes of the trend's rate (a creep that starts): index of the first value on
    # the new line. The rate criteria judge the rate; the bend keeps the seasonal
    # residuals of a creeping series honest (one line would leave them structured).
    bends: list[int] = []

    def build(st: dict[int, int | None], bd: list[int]) -> np.ndarray:
        cols = [X0]
        for k in sorted(st):
            cols.append((idx >= k).astype(float)[:, None])
        for k in sorted(st):
            if st[k] is not None:
                cols.append((idx == st[k]).astype(float)[:, None])
        for k in sorted(bd):
            cols.append(np.clip(t - t[k], 0.0, None)[:, None])
        return np.hstack(cols)

    X = X0
    for _ in range(config.max_steps + config.max_rate_changes):
        beta, _, s, rw = robust_fit(X, y, sigma, c=config.robust_c)
        w = 1.0 / np.maximum(sigma**2 + s**2, 1e-12)
        taken = set(steps) | {t for t in steps.values() if t is not None}
        found = _find_step(X, y, w, taken) if len(steps) < config.max_steps else None
        bend = (
            _find_rate_change(X, y, w, t, set(bends))
            if len(bends) < config.max_rate_changes
            else None
        )
        if bend is not None and bend[3] >= config.step_t_min:
            # A bend is slow: residuals that wander (a logger's daily means) make
            # one look significant, so its t is discounted by sqrt((1 + ρ) / (1 - ρ))
            # for the lag-1 autocorrelation ρ of the residuals left with the bend.
            trial = build(steps, [*bends, bend[0]])
            tb, _, sb, _ = robust_fit(trial, y, sigma, c=config.robust_c)
            rr = (y - trial @ tb) / np.sqrt(np.maximum(sigma**2 + sb**2, 1e-12))
            rho = float(rr[1:] @ rr[:-1]) / max(float(rr @ rr), 1e-300)
            rho = min(max(rho, 0.0), 0.95)
            bend = (*bend[:3], bend[3] / math.sqrt((1 + rho) / (1 - rho)))
        if (
            bend is not None
            and bend[3] >= config.step_t_min
            and (found is None or bend[3] > found[3])
        ):
            bends = [*bends, bend[0]]
            X = build(steps, bends)
            continue
        if found is None:
            break
        k, size, _, tstat = found
        trial_steps = dict(steps)
        near = [k0 for k0, tr in steps.items() if tr is None and abs(k - k0) == 1]
        if near:
            k0 = near[0]
            del trial_steps[k0]
            trial_steps[max(k, k0)] = min(k, k0)
        else:
            trial_steps[k] = None
        trial = build(trial_steps, bends)
        _, _, s_after, _ = robust_fit(trial, y, sigma, c=config.robust_c)
        typical = float(np.median(np.sqrt(sigma**2 + s_after**2)))
        if tstat < config.step_t_min or abs(size) <= alert_sigma * typical:
            break
        steps, X = trial_steps, trial
    beta, cov, s, rw = robust_fit(X, y, sigma, c=config.robust_c)
    var = sigma**2 + s**2
    var = np.where(var > 0, var, 1e-12)
    W = np.maximum(rw, 1e-6) / var
    A = X * np.sqrt(W)[:, None]
    h = np.einsum("ij,jk,ik->i", A, np.linalg.pinv(A.T @ A), A)
    r = y - X @ beta
    rs = np.sqrt(var * np.clip(1.0 - np.where(rw > 1e-6, h, 0.0), 0.05, 1.0))
    order = sorted(steps)
    all_names = names + [f"step_{i}" for i in range(len(order))]
    all_names += [f"transition_{i}" for i, k in enumerate(order) if steps[k] is not None]
    all_names += [f"rate_change_{i}" for i in range(len(bends))]
    csig = np.sqrt(np.clip(np.diag(cov), 0, None))
    step_objs = []
    for i, k in enumerate(order):
        tr = steps[k]
        onset = tr if tr is not None else k
        step_objs.append(
            Step(
                index=onset,
                onset=times[onset],
                after=times[onset - 1],
                before=times[k],
                size=float(beta[len(names) + i]),
                sigma=float(csig[len(names) + i]),
            )
        )
    return SeasonalFit(
        terms=tuple(all_names),
        coef={n: float(b) for n, b in zip(all_names, beta, strict=True)},
        coef_sigma={n: float(b) for n, b in zip(all_names, csig, strict=True)},
        scatter=float(s),
        thermal_lag_days=thermal_lag_days if temperature is not None else None,
        steps=tuple(step_objs),
        rate_changes=tuple(sorted(bends)),
        z=r / rs,
        expected=X @ beta,
        residual_sigma=rs,
    )


def best_thermal_lag(
    times: Sequence[dt.datetime],
    y: np.ndarray,
    sigma: np.ndarray,
    temperature: Temperature,
    *,
    alert_sigma: float,
    raw_times: Sequence[dt.datetime] | None = None,
    config: BaselineConfig = BaselineConfig(),
) -> float:
    """The time constant in `config.lag_grid_days` giving the smallest RMS residual
    (outliers beyond the biweight's reach left out).

    `raw_times`: when `y` are daily means of readings at these times, the
    temperature is averaged the same way (`Temperature.daily_effective`).
    """
    best, best_s = config.thermal_lag_days, math.inf
    for tau in config.lag_grid_days:
        if raw_times is not None:
            temp = temperature.daily_effective(raw_times, tau)
        else:
            temp = temperature.effective(times, tau)
        if np.isnan(temp).any():
            continue
        fit = fit_seasonal(
            times, y, sigma, temperature=temp, thermal_lag_days=tau,
            alert_sigma=alert_sigma, config=config,
        )  # fmt: skip
        r = y - fit.expected
        rms = float(np.sqrt(np.mean(r[np.abs(fit.z) < config.robust_c] ** 2)))
        if rms < best_s:
            best, best_s = tau, rms
    return best
