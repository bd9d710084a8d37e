"""Statuses and alerts: how a value and its expectation become normal / watch / alert.

Two ways to judge a value (see docs/monitoring.md):

* **seasonal** — once a series is long enough, the seasonal model of `baseline.py`
  predicts each value; the residual, in standard deviations of (measurement ⊕ model
  scatter), is compared with ``thresholds.seasonal_sigma`` (alert) and
  ``seasonal_sigma - 1`` (watch);
* **limits** — before that, the fixed limits of site.toml's ``[thresholds]``: change of
  opening ``opening_watch_mm`` / ``opening_alert_mm``, rotation ``rotation_alert_deg``
  (watch from half of it), width ``width_alert_mm`` or the crack's own
  ``width_limit_mm`` (watch from 80 % of it).

A crack width above its design limit is always an alert, whatever the seasonal model
says: the limit is a property of the structure, not of the statistics.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

Status = Literal["normal", "watch", "alert"]
Method = Literal["seasonal", "limits"]
STATUS_RANK: dict[str, int] = {"normal": 0, "watch": 1, "alert": 2}

#: Fraction of a width limit from which a crack is on watch.
WIDTH_WATCH_FRACTION = 0.8
#: Fraction of the rotation alert limit from which a pair is on watch.
ROTATION_WATCH_FRACTION = 0.5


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
    a level change, an outlier); what `Store.alerts()` lists."""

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


def classify_limits(
    magnitude: float, *, watch: float | None, alert: float | None
) -> tuple[Status, float | None]:
    """Status of a magnitude (>= 0) against fixed limits; returns (status, limit crossed
    or the alert limit)."""
    if alert is not None and magnitude > alert:
        return "alert", alert
    if watch is not None and magnitude > watch:
        return "watch", watch
    return "normal", alert if alert is not None else watch
