"""Statuses and alerts: how a value and its expectation become normal / watch / alert.

Every value of a series is judged on up to four criteria (`Criterion`), each with
its own finding and message (the rule is in docs/monitoring.md, the code in
`verdicts.py`):

* **limits** — always, seasonal or not: the change since the reference epoch (or a
  crack's width) against the fixed limits of site.toml's ``[thresholds]``: opening
  ``opening_watch_mm`` / ``opening_alert_mm``, rotation ``rotation_alert_deg`` (watch
  from half of it), width ``width_alert_mm`` or the crack's own ``width_limit_mm``
  (watch from 80 % of it);
* **rate** — the trend's rate over the last year (`rate.py`) against
  ``rate_alert_mm_per_year`` / ``rate_alert_deg_per_year``;
* **acceleration** — the rise of that rate over the rate of the years before, against
  the same rate limit;
* **seasonal** — the studentised residual of the seasonal model of `baseline.py`,
  against ``thresholds.seasonal_sigma`` (alert) and ``seasonal_sigma - 1`` (watch).

A limit is judged with the measure's own σ (`classify_with_sigma`): an alert when it
is exceeded at ``thresholds.alert_confidence`` (one-sided), a watch, saying so, when
the measure is beyond it only within its uncertainty.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

Status = Literal["normal", "watch", "alert"]
Criterion = Literal["limits", "rate", "acceleration", "seasonal"]
#: The criterion that decided a verdict (the first, in this order, of the worst status).
Method = Criterion
CRITERIA: tuple[Criterion, ...] = ("seasonal", "limits", "rate", "acceleration")
STATUS_RANK: dict[str, int] = {"normal": 0, "watch": 1, "alert": 2}

#: Fraction of a width limit from which a crack is on watch.
WIDTH_WATCH_FRACTION = 0.8
#: Fraction of the rotation alert limit from which a pair is on watch.
ROTATION_WATCH_FRACTION = 0.5


@dataclass(frozen=True, kw_only=True)
class Finding:
    """What one criterion says of one value."""

    criterion: Criterion
    status: Status
    message: str
    measure: float | None = None
    """What was judged: the change or width (unit), the rate or its rise (unit/year),
    the residual (σ)."""
    sigma: float | None = None
    """Standard uncertainty of `measure` (same unit)."""
    limit: float | None = None
    """The alert limit it was judged against (same unit)."""

    def to_json(self) -> dict:
        return {
            "criterion": self.criterion,
            "status": self.status,
            "message": self.message,
            "measure": self.measure,
            "sigma": self.sigma,
            "limit": self.limit,
        }

    @classmethod
    def from_json(cls, d: dict) -> Finding:
        return cls(
            criterion=d["criterion"],
            status=d["status"],
            message=d.get("message", ""),
            measure=d.get("measure"),
            sigma=d.get("sigma"),
            limit=d.get("limit"),
        )


@dataclass(frozen=True, kw_only=True)
class Alert:
    """A verdict on one value of one series (an alert when ``status == "alert"``)."""

    kind: str
    """Subject kind: pair, crack, sensor, marker."""
    subject_id: str
    quantity: str
    time: dt.datetime
    """UTC."""
    value: float
    expected: float | None = None
    """Seasonal model's prediction (None under fixed limits)."""
    residual: float | None = None
    """value - expected."""
    sigma: float | None = None
    """Standard deviation of the residual."""
    limit: float | None = None
    """The alert limit compared against (same unit as value; in σ for "seasonal")."""
    status: Status = "normal"
    method: Method = "limits"
    message: str = ""
    onset: bool = False
    """True when this value starts an episode (status worse than the previous value's,
    a criterion newly in alert, a level change, an outlier); what `Store.alerts()`
    lists."""
    findings: tuple[Finding, ...] = ()
    """Every criterion's finding on this value (`CRITERIA` order)."""

    def finding(self, criterion: Criterion) -> Finding | None:
        """The finding of one criterion, or None when it was not judged."""
        return next((f for f in self.findings if f.criterion == criterion), None)

    @property
    def z(self) -> float | None:
        """Residual in standard deviations (seasonal verdicts)."""
        if self.residual is None or not self.sigma:
            return None
        return self.residual / self.sigma

    def to_json(self) -> dict:
        return {
            "kind": self.kind,
            "subject": self.subject_id,
            "quantity": self.quantity,
            "time": self.time.isoformat(),
            "value": self.value,
            "expected": self.expected,
            "residual": self.residual,
            "sigma": self.sigma,
            "limit": self.limit,
            "status": self.status,
            "method": self.method,
            "message": self.message,
            "onset": self.onset,
            "findings": [f.to_json() for f in self.findings],
        }


def worst(statuses: Iterable[str]) -> Status:
    """The most severe of some statuses ("normal" for none)."""
    best: Status = "normal"
    for s in statuses:
        if STATUS_RANK[s] > STATUS_RANK[best]:
            best = s  # type: ignore[assignment]
    return best


def classify_residual(z: float, *, alert_sigma: float) -> Status:
    """Status of a residual of ``z`` standard deviations."""
    az = abs(z)
    if az > alert_sigma:
        return "alert"
    if az > max(alert_sigma - 1.0, 0.5 * alert_sigma):
        return "watch"
    return "normal"


def classify_with_sigma(
    magnitude: float,
    sigma: float,
    *,
    watch: float | None,
    alert: float | None,
    k: float,
    unit: str,
    confidence: float | None,
) -> tuple[Status, str]:
    """Status of a magnitude (>= 0) with standard uncertainty `sigma` against limits,
    and why, in words.

    Alert when ``magnitude - k·sigma > alert``: beyond the limit at the confidence
    whose one-sided quantile is `k`; watch when the magnitude is beyond the alert
    limit only within that uncertainty, or beyond the watch limit. `confidence`
    None (with ``k = 0``): the value alone is judged.
    """
    at = f" at {confidence:.0%} confidence" if confidence is not None else ""
    if alert is not None and magnitude > alert:
        if magnitude - k * sigma > alert:
            return "alert", f"beyond the alert limit {alert:g} {unit}{at}"
        return "watch", f"beyond the alert limit {alert:g} {unit}, but not{at} (σ {sigma:.2g})"
    if watch is not None and magnitude > watch:
        return "watch", f"beyond the watch limit {watch:g} {unit}"
    limit = alert if alert is not None else watch
    return "normal", f"within limits (alert at {limit:g} {unit})"
