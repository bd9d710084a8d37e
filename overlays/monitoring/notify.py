"""Tell people when an alert starts or ends: e-mail (SMTP) and webhooks (JSON POST).

Events come from the store's verdicts (`events`): an *onset* (a value that starts an
alert episode, or a criterion newly in alert within one) and an *end* (the first
value back below alert after an episode). Each (event, target) is told once: what
was sent is recorded in the store's ``notifications`` table, so a re-run tells
nothing again. A target that fails is tried ``attempts`` times, recorded as
failed, reported, and tried again on the next run; the alert itself is in the
store before any notification is tried, so a notification never loses it.

Targets are configured in site.toml ``[notify]`` (`fortezza.config.Notify`);
credentials come from environment variables named there, and neither they nor a
webhook's token are ever logged or written to a report.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import smtplib
import time
import urllib.error
import urllib.parse
import urllib.request
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from email.message import EmailMessage
from typing import Literal

from fortezza.config import EmailTarget, Notify, WebhookTarget
from fortezza.errors import UserError
from overlays.monitoring.alerts import STATUS_RANK, Alert
from overlays.monitoring.store import Store

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class Event:
    """An alert that starts or ends."""

    what: Literal["onset", "end"]
    alert: Alert
    """The verdict on the value where it happens."""

    @property
    def key(self) -> str:
        a = self.alert
        return f"{self.what} {a.kind}/{a.subject_id}/{a.quantity}@{a.time.isoformat()}"

    def to_json(self, site: str) -> dict:
        return {"site": site, "event": self.what, **self.alert.to_json()}

    def subject_line(self, site: str) -> str:
        a = self.alert
        head = "ALERT" if self.what == "onset" else "alert ended"
        if self.what == "onset" and a.status == "watch":
            head = "watch"
        return f"[Fortezza] {site}: {head}: {a.kind} {a.subject_id} {a.quantity}"

    def body(self, site: str) -> str:
        a = self.alert
        lines = [
            f"Site: {site}",
            f"{a.kind} {a.subject_id}, {a.quantity}, {a.time.isoformat()}",
            f"Status: {a.status} ({'starts' if self.what == 'onset' else 'ended'})",
            f"Value: {a.value:.6g}",
            "",
            a.message,
        ]
        lines += [f"- {f.criterion}: {f.status}: {f.message}" for f in a.findings]
        return "\n".join(lines) + "\n"


@dataclass(frozen=True, kw_only=True)
class NotifyReport:
    """What one `send_pending` did (for reports/monitor.json)."""

    sent: int = 0
    already_sent: int = 0
    failed: list[dict] = field(default_factory=list)
    """{event, target, error} of each event not delivered this run."""

    def to_json(self) -> dict:
        return {"sent": self.sent, "already_sent": self.already_sent, "failed": self.failed}


def events(store: Store, *, include_watch: bool = False, max_age_days: float = 30.0) -> list[Event]:
    """Onsets and ends of alert (and watch) episodes, oldest first; only those within
    `max_age_days` of the newest verdict of their series."""
    floor = STATUS_RANK["watch" if include_watch else "alert"]
    series: dict[tuple[str, str, str], list[Alert]] = defaultdict(list)
    for a in store.assessments():
        series[(a.kind, a.subject_id, a.quantity)].append(a)
    out: list[Event] = []
    for verdicts in series.values():
        newest = verdicts[-1].time
        active = False
        for a in verdicts:
            ev: Event | None = None
            if a.onset and STATUS_RANK[a.status] >= floor:
                ev, active = Event(what="onset", alert=a), True
            elif active and STATUS_RANK[a.status] < floor:
                ev, active = Event(what="end", alert=a), False
            if ev is not None and newest - a.time <= dt.timedelta(days=max_age_days):
                out.append(ev)
    return sorted(out, key=lambda e: (e.alert.time, e.key))


def _env(name: str | None, what: str) -> str | None:
    if name is None:
        return None
    v = os.environ.get(name)
    if not v:
        raise UserError(f"{what}: environment variable {name} is not set")
    return v


def _email_sender(t: EmailTarget, timeout_s: float, site: str) -> Callable[[Event], None]:
    def send(ev: Event) -> None:
        user = _env(t.username_env, f"e-mail via {t.host}")
        password = _env(t.password_env, f"e-mail via {t.host}")
        msg = EmailMessage()
        msg["Subject"] = ev.subject_line(site)
        msg["From"] = t.sender
        msg["To"] = ", ".join(t.to)
        msg.set_content(ev.body(site))
        with smtplib.SMTP(t.host, t.port, timeout=timeout_s) as smtp:
            if t.starttls:
                smtp.starttls()
            if user is not None:
                smtp.login(user, password or "")
            smtp.send_message(msg)

    return send


def _webhook_sender(t: WebhookTarget, timeout_s: float, site: str) -> Callable[[Event], None]:
    def send(ev: Event) -> None:
        token = _env(t.token_env, f"webhook {_safe_url(t.url)}")
        req = urllib.request.Request(
            t.url,
            data=json.dumps(ev.to_json(site)).encode("utf-8"),
            headers={"Content-Type": "application/json"}
            | ({"Authorization": f"Bearer {token}"} if token else {}),
            method="POST",
        )
        with urllib.request.urlopen(req, timeout=timeout_s) as resp:  # noqa: S310 (http/https only)
            if not 200 <= resp.status < 300:
                raise OSError(f"HTTP {resp.status}")

    return send


def _safe_url(url: str) -> str:
    """The URL without query, fragment or user info (what logs and reports show)."""
    p = urllib.parse.urlsplit(url)
    host = p.hostname or ""
    return f"{p.scheme}://{host}{f':{p.port}' if p.port else ''}{p.path}"


def targets(notify: Notify, *, site: str) -> list[tuple[str, Callable[[Event], None]]]:
    """(target key, send function) of every configured target."""
    out = [
        (f"email:{t.host}:{','.join(t.to)}", _email_sender(t, notify.timeout_s, site))
        for t in notify.email
    ]
    out += [
        (f"webhook:{_safe_url(t.url)}", _webhook_sender(t, notify.timeout_s, site))
        for t in notify.webhook
    ]
    return out


def _why(e: BaseException) -> str:
    if isinstance(e, urllib.error.HTTPError):
        return f"HTTP {e.code} {e.reason}"
    if isinstance(e, urllib.error.URLError):
        return f"cannot reach it ({e.reason})"
    return f"{type(e).__name__}: {e}"


def send_pending(store: Store, notify: Notify, *, site: str) -> NotifyReport:
    """Tell every target every event it was not told yet; record each outcome."""
    tgs = targets(notify, site=site)
    if not tgs:
        return NotifyReport()
    done = store.notifications()
    sent = already = 0
    failed: list[dict] = []
    for ev in events(store, include_watch=notify.include_watch, max_age_days=notify.max_age_days):
        for key, send in tgs:
            state = done.get((ev.key, key))
            if state is not None and state.status == "sent":
                already += 1
                continue
            error = None
            tries = 0
            for tries in range(1, notify.attempts + 1):
                try:
                    send(ev)
                    error = None
                    break
                except (OSError, smtplib.SMTPException, UserError) as e:
                    error = _why(e)
                    if tries < notify.attempts:
                        time.sleep(notify.retry_delay_s)
            status = "sent" if error is None else "failed"
            store.record_notification(ev.key, key, status=status, attempts=tries, error=error)
            if error is None:
                sent += 1
            else:
                logger.warning(
                    "notification %s to %s failed after %d tries (%s); it is tried again "
                    "on the next run",
                    ev.key, key, tries, error,
                )  # fmt: skip
                failed.append({"event": ev.key, "target": key, "error": error})
    return NotifyReport(sent=sent, already_sent=already, failed=failed)
