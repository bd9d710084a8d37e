"""Alerts on simulated series: false alarms on stationary series, delay on creep.

    python -m bench.monitoring            # 100 + 100 development, 300 + 300 test series
    python -m bench.monitoring --quick    # a quarter of that (a couple of minutes)

Simulated series with known truth, judged by `overlays.monitoring.verdicts.assess`
under the rule of docs/monitoring.md and, side by side in the same process, under the
rule it replaced (`AlertRule.previous()`: the seasonal residual alone once a series
is seasonal, fixed limits on the value alone before):

* **monthly pair openings**, no temperature sensor (the annual harmonic stands in):
  five years, seasonal amplitude 0.05–0.2 mm with a random phase, a semi-annual
  term, year-to-year changes of the amplitude, σ 0.01–0.05 mm (stated and true);
* **creep**: the same, stationary for two years, then 0.3 mm/year for two;
* **daily crackmeter means** driven by a simulated air temperature through a 3-day
  thermal lag (0.016 mm/°C, σ 0.01 mm), three years, with the temperature term.

The confidence and the seasonal-residual limit are chosen on the *development*
seeds (the most detections within 12 months with at most 1 false alarm per 100
series-years); the tables report the *test* seeds, kept apart (seeds from 10 000).
The rate limit is not fitted: 0.1 mm/year is an engineering choice, the default.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import sys
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from bench.harness import Table, main_guard, write_tables
from fortezza.config import Thresholds
from overlays.monitoring.alerts import Alert, Criterion
from overlays.monitoring.baseline import Temperature
from overlays.monitoring.verdicts import AlertRule, assess, limits_for

T0 = dt.datetime(2025, 1, 15, 12, tzinfo=dt.UTC)
#: The whole chain on processed sample sites is in its own table.
SITES_NOTE = (
    "The monitor on processed quick sample sites of several seeds, against their "
    "ground truth: [monitoring_sites.md](monitoring_sites.md) (`python -m bench.monitoring_sites`)."
)
MONTH_DAYS = 365.25 / 12
CREEP_MM_PER_YEAR = 0.3
CREEP_ONSET_MONTH = 24
TEST_SEED0 = 10_000
GRID_CONFIDENCE = (0.95, 0.98, 0.99)
GRID_SEASONAL_SIGMA = (3.5, 4.0, 4.5)
TARGET_FALSE_PER_100_YEARS = 1.0
RATE_CRITERIA: tuple[Criterion, ...] = ("rate", "acceleration")


@dataclass(frozen=True)
class Series:
    times: list[dt.datetime]
    values: np.ndarray
    sigma: np.ndarray
    years: float
    temperature: np.ndarray | None = None
    onset: int | None = None
    """Index of the first value after the creep starts."""


def monthly(seed: int, *, creep: bool) -> Series:
    rng = np.random.default_rng([seed, 13])
    n = 48 if creep else 60
    t = np.arange(n) / 12
    amp = rng.uniform(0.05, 0.2) * (1 + 0.1 * rng.normal(size=int(t[-1]) + 1))[t.astype(int)]
    ph1, ph2 = rng.uniform(0, 2 * np.pi, 2)
    truth = amp * np.sin(2 * np.pi * t + ph1) + 0.2 * amp * np.sin(4 * np.pi * t + ph2)
    onset = None
    if creep:
        onset = CREEP_ONSET_MONTH
        truth = truth + CREEP_MM_PER_YEAR * np.clip(t - CREEP_ONSET_MONTH / 12, 0, None)
    sigma = rng.uniform(0.01, 0.05)
    times = [T0 + dt.timedelta(days=MONTH_DAYS * i) for i in range(n)]
    return Series(
        times, truth + rng.normal(0, sigma, n), np.full(n, sigma), years=n / 12, onset=onset
    )


def daily(seed: int) -> Series:
    rng = np.random.default_rng([seed, 17])
    days_total = 3 * 365
    hours = np.arange(0, days_total * 24, 3) / 24.0
    noise = np.convolve(rng.normal(0, 2.5, len(hours)), np.ones(16) / 16, mode="same")
    air = 15 + 9 * np.sin(2 * np.pi * (hours - 105) / 365.25) + 4 * np.sin(2 * np.pi * hours)
    air = air + noise
    eff = np.empty_like(air)
    eff[0] = air[0]
    a = 1 - np.exp(-np.diff(hours) / 3.0)
    for i in range(1, len(air)):
        eff[i] = eff[i - 1] + a[i - 1] * (air[i] - eff[i - 1])
    days = np.arange(days_total) + 0.5
    y = 0.016 * (15 - np.interp(days, hours, eff)) + rng.normal(0, 0.01, days_total)
    times = [T0 + dt.timedelta(days=float(d)) for d in days]
    temp = Temperature([([T0 + dt.timedelta(days=float(h)) for h in hours], air)])
    return Series(times, y, np.zeros(days_total), years=3.0, temperature=temp.effective(times, 3.0))


def judge(s: Series, th: Thresholds, rule: AlertRule, *, kind: str) -> list[Alert]:
    quantity = "opening" if kind == "sensor" else "opening_mm"
    verdicts, _ = assess(
        kind, "S", quantity, s.times, s.values, s.sigma, unit="mm", thresholds=th,
        limits=limits_for(kind, quantity, th), temperature=s.temperature,
        thermal_lag_days=3.0 if s.temperature is not None else None, rule=rule,
    )  # fmt: skip
    return verdicts


def false_alarms(series: Iterable[Series], th: Thresholds, rule: AlertRule, *, kind: str):
    """(alert onsets per 100 series-years, % of series with an alert, onsets by criterion)."""
    onsets, years, flagged, n = 0, 0.0, 0, 0
    by: dict[str, int] = {}
    for s in series:
        v = judge(s, th, rule, kind=kind)
        mine = [a for a in v if a.onset and a.status == "alert"]
        onsets += len(mine)
        flagged += bool(mine)
        years += s.years
        n += 1
        for a in mine:
            by[a.method] = by.get(a.method, 0) + 1
    return 100 * onsets / years, 100 * flagged / n, by


def delays(series: Iterable[Series], th: Thresholds, rule: AlertRule) -> tuple[list[float], int]:
    """Months from the creep's onset to the first alert on a rate criterion (any
    alert for the previous rule, which has none); and alerts before the onset."""
    out, early = [], 0
    for s in series:
        v = judge(s, th, rule, kind="pair")
        assert s.onset is not None
        early += any(a.status == "alert" and a.onset for a in v[: s.onset])

        def hit(a: Alert) -> bool:
            if not rule.rates:
                return a.status == "alert"
            return any(f.status == "alert" for c in RATE_CRITERIA if (f := a.finding(c)))

        first = next((i for i in range(s.onset, len(v)) if hit(v[i])), None)
        out.append(float("inf") if first is None else float(first - s.onset + 1))
    return out, early


def within(d: list[float], months: float = 12) -> float:
    return 100 * float(np.mean(np.asarray(d) <= months))


def main() -> None:
    main_guard("monitoring")
    quick = "--quick" in sys.argv
    n_dev, n_test, n_daily = (25, 75, 6) if quick else (100, 300, 20)
    base = Thresholds()
    dev_flat = [monthly(s, creep=False) for s in range(n_dev)]
    dev_creep = [monthly(s, creep=True) for s in range(n_dev)]
    grid = Table(
        f"Development seeds 0–{n_dev - 1}: choosing the confidence and the seasonal limit",
        ["confidence", "seasonal σ", "false alarms /100 series-years", "creep alerted ≤ 12 mo %"],
    )
    best: tuple[tuple[float, float, float, float], Thresholds] | None = None
    for conf in GRID_CONFIDENCE:
        for zs in GRID_SEASONAL_SIGMA:
            th = dataclasses.replace(base, alert_confidence=conf, seasonal_sigma=zs)
            fa, _, _ = false_alarms(dev_flat, th, AlertRule(), kind="pair")
            d, _ = delays(dev_creep, th, AlertRule())
            w = within(d)
            grid.add(conf, zs, fa, w)
            # The most creeps alerted in time; then the fewest false alarms; then the
            # more sensitive seasonal limit; then the higher confidence.
            rank = (w, -fa, -zs, conf)
            if fa <= TARGET_FALSE_PER_100_YEARS and (best is None or rank > best[0]):
                best = (rank, th)
            print(f"conf {conf} seasonal {zs}: false {fa:.2f}/100 y, ≤12 mo {w:.0f} %", flush=True)
    chosen = best[1] if best is not None else base
    grid.note = (
        f"Chosen: confidence {chosen.alert_confidence}, seasonal σ {chosen.seasonal_sigma} "
        f"(the most creeps alerted within 12 months with ≤ {TARGET_FALSE_PER_100_YEARS:g} "
        "false alarm per 100 series-years; ties: fewer false alarms, the lower seasonal "
        "limit, the higher confidence)."
    )
    seeds = range(TEST_SEED0, TEST_SEED0 + n_test)
    test_flat = [monthly(s, creep=False) for s in seeds]
    test_creep = [monthly(s, creep=True) for s in seeds]
    test_daily = [daily(s) for s in range(TEST_SEED0, TEST_SEED0 + n_daily)]
    rules = (("previous rule (baseline)", AlertRule.previous()), ("this rule", AlertRule()))
    t1 = Table(
        f"Test seeds {TEST_SEED0}–{TEST_SEED0 + n_test - 1}: stationary series, false alarms",
        [
            "series",
            "rule",
            "false alarms /100 series-years",
            "series with an alert %",
            "by criterion",
        ],
        note="Target: ≤ 1 false alarm per 100 series-years. An alarm is an alert onset.",
    )
    t2 = Table(
        f"Test seeds: {CREEP_MM_PER_YEAR} mm/year creep from month {CREEP_ONSET_MONTH}",
        ["rule", "alerted ≤ 12 months %", "median delay months", "90th pct months",
         "never alerted %", "alerts before onset"],
        note="Delay: months from the onset to the first rate or acceleration alert (the "
        "previous rule has neither: its first alert of any kind). Target: ≥ 95 % within 12.",
    )  # fmt: skip
    for name, rule in rules:
        # The previous rule with its defaults (seasonal limit 3 σ).
        th = chosen if rule.rates else dataclasses.replace(base, seasonal_sigma=3.0)
        for label, ser, kind in (
            (f"monthly pairs ×{n_test}", test_flat, "pair"),
            (f"daily crackmeter ×{n_daily}", test_daily, "sensor"),
        ):
            fa, pct, by = false_alarms(ser, th, rule, kind=kind)
            t1.add(
                label, name, fa, pct, ", ".join(f"{k} {v}" for k, v in sorted(by.items())) or "–"
            )
        d, early = delays(test_creep, th, rule)
        finite = [x for x in d if np.isfinite(x)]
        t2.add(
            name,
            within(d),
            float(np.median(finite)) if finite else float("nan"),
            float(np.percentile(d, 90)) if finite else float("nan"),
            100 * float(np.mean(~np.isfinite(d))),
            early,
        )
        print(f"{name}: done", flush=True)
    write_tables(
        "monitoring",
        [grid, t1, t2],
        command="python -m bench.monitoring" + (" --quick" if quick else ""),
        intro=(__doc__ or "").split("\n\n")[2].strip() + "\n\n" + SITES_NOTE,
    )


if __name__ == "__main__":
    main()
