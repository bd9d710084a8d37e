"""Every series judged on limits (with σ), rate, acceleration and the seasonal residual."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from fortezza.config import Thresholds
from overlays.monitoring.alerts import Alert, Criterion
from overlays.monitoring.verdicts import AlertRule, assess, limits_for

T0 = dt.datetime(2025, 1, 15, 12, tzinfo=dt.UTC)
MONTH_DAYS = 365.25 / 12


def _monthly(seed: int, *, years: int = 5, rate: float = 0.0, creep_from_year: float = 0.0):
    """Monthly pair openings: ±0.15 mm seasonal, σ 0.02 mm, a creep `rate` mm/year
    from `creep_from_year`. Returns (times, values, noise-free values)."""
    rng = np.random.default_rng(seed)
    n = 12 * years
    t = np.arange(n) / 12
    phase = rng.uniform(0, 2 * np.pi)
    truth = 0.15 * np.sin(2 * np.pi * t + phase) + rate * np.clip(t - creep_from_year, 0, None)
    times = [T0 + dt.timedelta(days=MONTH_DAYS * i) for i in range(n)]
    return times, truth + rng.normal(0, 0.02, n), truth


def _assess(times, y, sigma=0.02, *, rule=AlertRule(), th=Thresholds(), quantity="opening_mm"):
    unit = "deg" if quantity.endswith("_deg") else "mm"
    verdicts, _ = assess(
        "pair", "P", quantity, times, y, np.full(len(y), sigma), unit=unit, thresholds=th,
        limits=limits_for("pair", quantity, th), temperature=None, thermal_lag_days=None,
        rule=rule,
    )  # fmt: skip
    return verdicts


def _first_alert(verdicts: list[Alert], criterion: Criterion) -> int | None:
    return next(
        (i for i, v in enumerate(verdicts) if (f := v.finding(criterion)) and f.status == "alert"),
        None,
    )


@pytest.mark.parametrize("seed", range(5))
def test_five_year_creep_alerts_on_rate_within_a_year_and_on_the_limit_when_passed(seed):
    # The series: 0.4 mm/year for five years, ±0.15 mm seasonal, σ 0.02 mm,
    # opening alert at 1.0 mm.
    times, y, truth = _monthly(seed, rate=0.4)
    verdicts = _assess(times, y)
    rate = _first_alert(verdicts, "rate")
    assert rate is not None and rate <= 12, [v.message for v in verdicts[:14]]
    assert "rate" in verdicts[rate].message and verdicts[rate].onset
    # Not before the true opening passes the limit, and once it is 3 σ beyond.
    limit = _first_alert(verdicts, "limits")
    assert limit is not None and np.argmax(truth > 1.0) <= limit <= np.argmax(truth > 1.06)
    assert verdicts[limit].onset and "beyond the alert limit 1 mm" in verdicts[limit].message
    assert all(v.status == "alert" for v in verdicts[limit:])
    # The previous rule (seasonal residual alone) never raised an alert on it.
    assert all(v.status != "alert" for v in _assess(times, y, rule=AlertRule.previous()))


@pytest.mark.parametrize("seed", range(5))
def test_stationary_seasonal_series_raises_no_alert(seed):
    times, y, _ = _monthly(seed)
    verdicts = _assess(times, y)
    assert all(v.status != "alert" for v in verdicts), [v.message for v in verdicts]


def test_creep_after_years_of_rest_is_an_acceleration():
    times, y, _ = _monthly(7, years=6, rate=0.4, creep_from_year=3.0)
    verdicts = _assess(times, y)
    acc = _first_alert(verdicts, "acceleration")
    assert acc is not None and 36 < acc <= 36 + 12
    assert "rate rose from" in verdicts[acc].finding("acceleration").message
    rate = _first_alert(verdicts, "rate")
    assert rate is not None and 36 < rate <= 36 + 12  # nothing before the onset


def test_beyond_a_limit_within_the_noise_is_a_watch_not_an_alert():
    # Quick sample site, seed 3: a relative rotation of +0.138° against the 0.1°
    # limit with σ about the limit is noise; 0.5° with the same σ is not.
    times = [T0, T0 + dt.timedelta(days=182), T0 + dt.timedelta(days=304)]
    verdicts = _assess(times, np.array([0.0, 0.138, 0.5]), 0.1, quantity="rotation_deg")
    assert [v.status for v in verdicts] == ["normal", "watch", "alert"]
    assert "but not at 99% confidence" in verdicts[1].message
    # The value alone (the previous rule) alerts on the noise.
    previous = _assess(times, np.array([0.0, 0.138, 0.5]), 0.1, quantity="rotation_deg",
                       rule=AlertRule.previous())  # fmt: skip
    assert previous[1].status == "alert"


@pytest.mark.parametrize("seed", [4, 5])
def test_a_limit_recrossed_with_the_seasons_starts_one_episode(seed):
    times, y, _ = _monthly(seed, rate=0.4)
    verdicts = _assess(times, y)
    limit = [(f := v.finding("limits")) is not None and f.status == "alert" for v in verdicts]
    crossings = [i for i in range(1, len(limit)) if limit[i] and not limit[i - 1]]
    assert len(crossings) >= 2  # the seasons take it back below the limit once
    onsets = [i for i in crossings if verdicts[i].onset]
    assert onsets == crossings[:1] and verdicts[crossings[0]].method == "limits"
