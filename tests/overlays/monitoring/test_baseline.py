"""The seasonal model against known motion: coefficients, level changes, false alarms."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from fortezza.config import Thresholds
from overlays.monitoring.baseline import Temperature, best_thermal_lag
from overlays.monitoring.verdicts import assess, limits_for

UTC = dt.UTC
T0 = dt.datetime(2025, 1, 1, tzinfo=UTC)


def _weather(days: np.ndarray, rng) -> np.ndarray:
    noise = np.convolve(rng.normal(0, 2.5, len(days)), np.ones(16) / 16, mode="same")
    return 15 + 9 * np.sin(2 * np.pi * (days - 105) / 365.25) + 4 * np.sin(2 * np.pi * days) + noise


def _lag(days, temp, tau):
    out = np.empty_like(temp)
    out[0] = temp[0]
    a = 1 - np.exp(-np.diff(days) / tau)
    for i in range(1, len(temp)):
        out[i] = out[i - 1] + a[i - 1] * (temp[i] - out[i - 1])
    return out


def _series(seed, *, step_day=None, step_mm=2.0, days_total=400):
    """Daily crackmeter means driven by 3-hourly air temperature through a 3-day lag."""
    rng = np.random.default_rng(seed)
    hours = np.arange(0, days_total * 24, 3) / 24.0
    air = _weather(hours, rng)
    eff = _lag(hours, air, 3.0)
    days = np.arange(days_total) + 0.5
    eff_d = np.interp(days, hours, eff)
    y = 0.016 * (15 - eff_d) + 0.9 * days / 365.25 + rng.normal(0, 0.01, len(days))
    if step_day is not None:
        y = y + np.where(days >= step_day, step_mm, 0.0)
    times = [T0 + dt.timedelta(days=float(d)) for d in days]
    temp = Temperature([([T0 + dt.timedelta(days=float(h)) for h in hours], air)])
    return times, y, temp


def _run(times, y, temp, lag):
    th = Thresholds()
    return assess(
        "sensor", "CM1", "opening", times, y, np.zeros(len(y)), unit="mm", thresholds=th,
        limits=limits_for("sensor", "opening", th), temperature=temp.effective(times, lag),
        thermal_lag_days=lag,
    )  # fmt: skip


def test_recovers_thermal_coefficient_trend_lag_and_step():
    times, y, temp = _series(1, step_day=200.5)
    lag = best_thermal_lag(times, y, np.zeros(len(y)), temp, alert_sigma=3.0)
    assert lag == pytest.approx(3.0, abs=1.01)
    verdicts, fit = _run(times, y, temp, lag)
    assert fit is not None and fit.coef["per_degc"] == pytest.approx(-0.016, abs=0.002)
    assert fit.coef["trend_per_year"] == pytest.approx(0.9, abs=0.05)
    (step,) = fit.steps
    assert step.size == pytest.approx(2.0, abs=0.02)
    seasonal = [v.finding("seasonal") for v in verdicts]
    onsets = [v for v, f in zip(verdicts, seasonal, strict=True) if v.onset and f.status == "alert"]
    assert [v.time.date() for v in onsets] == [times[200].date()]
    assert all(f.status == "watch" for f in seasonal[201:])  # after the change: on watch
    assert all(f.status != "alert" for f in seasonal[:200])
    # The 0.9 mm/year creep is an alert of its own, from the first judged rate, and
    # the step is not read as a rate.
    rate = [v.finding("rate") for v in verdicts]
    first = next(i for i, f in enumerate(rate) if f is not None)
    assert 170 <= first <= 190 and rate[first].status == "alert"
    assert all(f.status == "alert" for f in rate[first:])
    assert rate[-1].measure == pytest.approx(0.9, abs=0.1)


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_no_false_alerts_on_a_quiet_year(seed):
    times, y, temp = _series(seed)
    verdicts, fit = _run(times, y, temp, 3.0)
    assert fit is not None and fit.steps == ()
    seasonal = [v.finding("seasonal") for v in verdicts]
    assert sum(f.status == "alert" for f in seasonal) <= 1  # 3 σ over 400 values
    assert sum(f.status == "watch" for f in seasonal) <= 0.1 * len(verdicts)
    # The series creeps 0.9 mm/year: that is an alert of its own, the only other one.
    assert {v.method for v in verdicts if v.onset and v.status == "alert"} <= {"rate", "seasonal"}


def test_isolated_outlier_is_an_alert_and_does_not_drag_the_baseline():
    times, y, temp = _series(5)
    y = y.copy()
    y[150] += 0.5
    verdicts, fit = _run(times, y, temp, 3.0)
    assert verdicts[150].status == "alert" and verdicts[150].onset
    assert verdicts[150].residual == pytest.approx(0.5, abs=0.05)
    assert fit.coef["per_degc"] == pytest.approx(-0.016, abs=0.002)
    seasonal = [v.finding("seasonal") for v in verdicts]
    assert [v.time for v, f in zip(verdicts, seasonal, strict=True) if f.status == "alert"] == [
        times[150]
    ]


def test_too_little_data_uses_fixed_limits_with_one_onset():
    th = Thresholds(opening_watch_mm=0.5, opening_alert_mm=1.0)
    times = [T0 + dt.timedelta(days=d) for d in (0, 120, 240, 330)]
    y = np.array([0.0, 0.2, 3.1, 3.3])
    verdicts, fit = assess(
        "pair", "27-20", "opening_mm", times, y, np.full(4, 0.05), unit="mm", thresholds=th,
        limits=limits_for("pair", "opening_mm", th), temperature=None, thermal_lag_days=None,
    )  # fmt: skip
    assert fit is None
    assert [v.status for v in verdicts] == ["normal", "normal", "alert", "alert"]
    assert [v.onset for v in verdicts] == [False, False, True, False]
    assert verdicts[2].method == "limits" and verdicts[2].limit == 1.0
    assert "beyond the alert limit 1 mm" in verdicts[2].message


def test_width_design_limit_applies_even_with_a_seasonal_model():
    th = Thresholds()
    times = [T0 + dt.timedelta(days=30 * i) for i in range(14)]
    y = np.array(
        [0.20, 0.21, 0.22, 0.23, 0.24, 0.25, 0.26, 0.27, 0.28, 0.29, 0.30, 0.31, 0.32, 0.33]
    )
    verdicts, fit = assess(
        "crack", "C2", "max_width_mm", times, y, np.full(14, 0.005), unit="mm", thresholds=th,
        limits=limits_for("crack", "max_width_mm", th, width_limit_mm=0.3), temperature=None,
        thermal_lag_days=None,
    )  # fmt: skip
    assert fit is not None  # a steady creep fits the trend: no seasonal anomaly ...
    limits = [v.finding("limits") for v in verdicts]
    # ... but the design limit holds: 0.31 and 0.32 ± 0.01 mm (σ: the resolution) are
    # beyond 0.3 within their σ (a watch), 0.33 is beyond it at 99 % confidence.
    assert [f.status for f in limits][-3:] == ["watch", "watch", "alert"]
    assert "but not at 99% confidence" in limits[-3].message
    assert limits[3].status == "normal" and limits[5].status == "watch"  # from 80 % of 0.3
    # 0.12 mm/year is beyond the rate limit (0.1) but, in 14 months of 0.01 mm
    # values with seasons to tell apart, not at 99 % confidence: no rate alert.
    assert verdicts[-1].finding("rate").measure == pytest.approx(0.12, abs=0.03)
    assert verdicts[-1].finding("rate").status != "alert"
    onsets = [(v.time, v.method) for v in verdicts if v.onset and v.status == "alert"]
    assert onsets == [(times[13], "limits")]


def test_thermal_filter_is_a_first_order_lag():
    hours = np.arange(0, 30 * 24) / 24.0
    air = np.where(hours >= 10, 10.0, 0.0)
    temp = Temperature([([T0 + dt.timedelta(days=float(h)) for h in hours], air)])
    q = [T0 + dt.timedelta(days=10 + 3.0)]
    assert temp.effective(q, 3.0)[0] == pytest.approx(10 * (1 - np.exp(-1)), abs=0.05)
    assert temp.effective(q, 0.0)[0] == pytest.approx(10.0)
    assert np.isnan(temp.effective([T0 + dt.timedelta(days=40)], 3.0)[0])  # beyond coverage


def test_the_thermal_filter_start_up_is_fitted():
    """Logging starts just after a cold spell: the wall is 6 °C warmer than the first
    days of air the filter starts from. The start-up transient is fitted (exp(-t/τ)):
    its coefficient is the thermal coefficient times the wall's true starting offset,
    no level change is found and nothing is alerted; without the term the first days
    are left with residuals five times larger."""
    import dataclasses

    from overlays.monitoring.baseline import BaselineConfig

    rng = np.random.default_rng(7)
    hours = np.arange(0, 400 * 24, 3) / 24.0
    air = _weather(hours, rng)
    eff = _lag(hours, air, 3.0) + 6.0 * np.exp(-hours / 3.0)  # the wall's own start
    days = np.arange(400) + 0.5
    y = 0.016 * (15 - np.interp(days, hours, eff)) + rng.normal(0, 0.002, len(days))
    times = [T0 + dt.timedelta(days=float(d)) for d in days]
    temp = Temperature([([T0 + dt.timedelta(days=float(h)) for h in hours], air)])
    th = Thresholds()

    def fit_with(config: BaselineConfig):
        return assess(
            "sensor", "CM1", "opening", times, y, np.zeros(len(y)), unit="mm", thresholds=th,
            limits=limits_for("sensor", "opening", th), temperature=temp.effective(times, 3.0),
            thermal_lag_days=3.0, config=config,
        )  # fmt: skip

    verdicts, fit = fit_with(BaselineConfig())
    assert fit is not None and "lag_start" in fit.terms and not fit.steps
    assert not [a for a in verdicts if a.status == "alert"]
    # the filter starts from the mean of its first τ days of air (Temperature._filtered)
    start_offset = air[0] + 6.0 - air[hours < 3.0].mean()
    t1 = np.exp(-0.5 / 3.0)  # the term is 1 at the first value, half a day in
    assert fit.coef["lag_start"] / t1 == pytest.approx(-0.016 * start_offset, rel=0.2)
    first = [abs(a.residual or 0.0) for a in verdicts[:5]]
    without, fit0 = fit_with(dataclasses.replace(BaselineConfig(), lag_start_values=10**6))
    assert fit0 is not None and "lag_start" not in fit0.terms
    assert max(abs(a.residual or 0.0) for a in without[:5]) > 2 * max(first)
