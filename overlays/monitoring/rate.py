"""The trend's rate as it stood at each value: how fast is it moving now, and faster than before?

At each value i of a series, from the values up to it only (so the verdict on a
value is what could have been said that day), one weighted least-squares fit

    y(t) = a + b·(t - t_i) + c·min(0, t - τ) + [seasonal terms] + Σ δ_k·H(t - τ_k)

over the last ``window_days`` (the *window*, τ = t_i - window) and up to
``history_days`` before it. ``b`` is the rate over the window (unit/year) and
``b + c`` the rate before it, so ``-c`` is the change of rate (acceleration); the
hinge joins the two lines, so a creep that starts is one bend, not a jump. The
seasonal terms are the temperature T_eff when there is one (the annual harmonic
joins it once the fit spans ``harmonic_with_temperature_days``), else the annual
harmonic: less than a year of data then leaves the rate uncertain, which its σ
says. Level changes the seasonal model found (`baseline.Step`) get a column of
their own, so a jump is not read as a rate, and so do its changes of rate before
the window (the rate before is the one just before it); values the seasonal model
rejected as outliers are left out.

σ of the rate: from the fit's covariance with weights 1/σ_i², scaled by the
reduced χ² when the scatter exceeds the values' σ, and by (1 + ρ)/(1 - ρ) for the
lag-1 autocorrelation ρ of the residuals (daily means of a logger are not
independent draws); the confidence quantile is Student's t with the fit's degrees
of freedom.
"""

from __future__ import annotations

import datetime as dt
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from overlays.monitoring.baseline import YEAR_DAYS, Step, years_since


@dataclass(frozen=True, kw_only=True)
class RateConfig:
    """Which values the rate at each value is fitted on."""

    window_days: float = 365.0
    """The recent span whose rate is judged."""
    min_points: int = 6
    """Fewest values in the window for a rate."""
    min_span_days: float = 180.0
    """Shortest span of the window's values for a rate, with a temperature term."""
    min_span_days_harmonic: float = 330.0
    """Shortest span without one: the annual harmonic and a trend are not told apart
    reliably in less (a semi-annual part of the seasons reads as a rate)."""
    history_days: float = 3 * YEAR_DAYS
    """How far before the window the fit reaches (the rate before, and the seasonal
    terms, anchored on it)."""
    min_history_points: int = 4
    """Fewest values before the window for a rate before it (acceleration)."""
    min_history_span_days: float = 180.0
    """Shortest span of the values before the window for a rate before it."""
    harmonic_with_temperature_days: float = 540.0
    """Fit span from which the annual harmonic joins the temperature term."""
    max_autocorrelation: float = 0.9
    """Cap of the residuals' lag-1 autocorrelation used to widen σ."""


@dataclass(frozen=True, kw_only=True)
class RateEstimate:
    """The rate at one value."""

    rate: float
    """Over the window, unit/year."""
    sigma: float
    previous: float | None
    """Over the history before the window, unit/year (None: too little history)."""
    change_sigma: float | None
    """σ of ``rate - previous``."""
    k: float
    """Student's t quantile at the confidence, for this fit's degrees of freedom."""
    window_start: dt.datetime
    n: int
    """Values in the fit."""


@functools.lru_cache(maxsize=4096)
def t_quantile(confidence: float, dof: int) -> float:
    """Student's t one-sided quantile (cached: evaluated at every value of a series)."""
    return float(stats.t.ppf(confidence, dof))


def _fit(
    t: np.ndarray, y: np.ndarray, s: np.ndarray, cols: list[np.ndarray], max_rho: float
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """WLS of y on cols; (coef, scaled covariance, dof) or None when degenerate."""
    X = np.column_stack(cols)
    n, p = X.shape
    dof = n - p
    if dof < 2:
        return None
    w = 1.0 / s
    A = X * w[:, None]
    beta, _, rank, _ = np.linalg.lstsq(A, y * w, rcond=None)
    if rank < p:
        return None
    cov = np.linalg.inv(A.T @ A)
    r = (y - X @ beta) * w
    chi2 = float(r @ r) / dof
    factor = max(chi2, 1.0)
    if n >= 8:
        order = np.argsort(t)
        rr = r[order]
        den = float(rr @ rr)
        rho = float(rr[1:] @ rr[:-1]) / den if den > 0 else 0.0
        rho = min(max(rho, 0.0), max_rho)
        factor *= (1 + rho) / (1 - rho)
    return beta, cov * factor, dof


def rates(
    times: Sequence[dt.datetime],
    values: np.ndarray,
    sigmas: np.ndarray,
    *,
    confidence: float,
    temperature: np.ndarray | None = None,
    steps: Sequence[Step] = (),
    bends: Sequence[int] = (),
    excluded: np.ndarray | None = None,
    config: RateConfig = RateConfig(),
) -> list[RateEstimate | None]:
    """The rate as it stood at each value (None where too little data).

    `values`, `sigmas` (n,) in the series' unit, oldest first; `sigmas` > 0 (the
    caller floors them at the instrument's resolution). `temperature` (n,) T_eff, °C,
    or None. `excluded` (n,) bool: values left out (outliers).
    """
    n = len(values)
    t_days = years_since(times) * YEAR_DAYS
    y = np.asarray(values, dtype=float)
    s = np.asarray(sigmas, dtype=float)
    keep = np.ones(n, bool) if excluded is None else ~np.asarray(excluded, bool)
    step_idx = sorted({st.index for st in steps})
    out: list[RateEstimate | None] = [None] * n
    for i in range(n):
        ti = t_days[i]
        tau = ti - config.window_days
        sel = keep[: i + 1] & (t_days[: i + 1] > tau - config.history_days)
        idx = np.flatnonzero(sel)
        win = idx[t_days[idx] > tau]
        min_span = (
            config.min_span_days if temperature is not None else config.min_span_days_harmonic
        )
        if len(win) < config.min_points or np.ptp(t_days[win]) < min_span:
            continue
        hist = idx[t_days[idx] <= tau]
        with_history = (
            len(hist) >= config.min_history_points
            and np.ptp(t_days[hist]) >= config.min_history_span_days
        )
        if not with_history:
            idx = win
        tt = t_days[idx]
        yrs = (tt - ti) / YEAR_DAYS
        cols = [np.ones(len(idx)), yrs]
        if with_history:
            cols.append(np.minimum(0.0, tt - tau) / YEAR_DAYS)
            # A bend of the history (found by the seasonal model) keeps its line
            # apart, so "the rate before" is the one just before the window.
            for b in bends:
                tb = t_days[b]
                if (idx < b).sum() >= config.min_history_points and (
                    (idx >= b) & (tt <= tau)
                ).sum() >= config.min_history_points:
                    cols.append(np.minimum(0.0, tt - tb) / YEAR_DAYS)
        span = float(np.ptp(tt))
        if temperature is not None:
            temp = temperature[idx]
            cols.append(temp - temp.mean())
        if temperature is None or span >= config.harmonic_with_temperature_days:
            ang = 2 * np.pi * tt / YEAR_DAYS
            cols += [np.sin(ang), np.cos(ang)]
        for k in step_idx:
            h = (idx >= k).astype(float)
            if 0 < h.sum() < len(h):
                cols.append(h)
        fit = _fit(tt, y[idx], s[idx], cols, config.max_autocorrelation)
        if fit is None:
            continue
        beta, cov, dof = fit
        k_t = t_quantile(confidence, dof)
        prev = csig = None
        if with_history:
            prev = float(beta[1] + beta[2])
            csig = math.sqrt(max(float(cov[2, 2]), 0.0))
        out[i] = RateEstimate(
            rate=float(beta[1]),
            sigma=math.sqrt(max(float(cov[1, 1]), 0.0)),
            previous=prev,
            change_sigma=csig,
            k=k_t,
            window_start=times[int(win[0])],
            n=len(idx),
        )
    return out
