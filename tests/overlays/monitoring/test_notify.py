"""Notifications against a real SMTP server (aiosmtpd) and a real HTTP server."""

from __future__ import annotations

import datetime as dt
import json
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from fortezza.config import EmailTarget, Notify, WebhookTarget
from overlays.monitoring.notify import events, send_pending
from overlays.monitoring.store import open_store

UTC = dt.UTC
TOKEN_ENV = "FORTEZZA_TEST_HOOK_TOKEN"
TOKEN = "s3cret-token-value"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def smtp():
    aiosmtpd = pytest.importorskip("aiosmtpd.controller")

    class Handler:
        def __init__(self) -> None:
            self.messages: list[tuple[list[str], str]] = []

        async def handle_DATA(self, server, session, envelope):  # noqa: N802 (aiosmtpd API)
            self.messages.append((list(envelope.rcpt_tos), envelope.content.decode("utf-8")))
            return "250 OK"

    handler = Handler()
    ctl = aiosmtpd.Controller(handler, hostname="127.0.0.1", port=_free_port())
    ctl.start()
    yield ctl.port, handler.messages
    ctl.stop()


@pytest.fixture
def hook():
    """A local webhook: records each POST; `state["fail"]` answers 500 instead."""
    state: dict = {"posts": [], "fail": False}

    class H(BaseHTTPRequestHandler):
        def do_POST(self):  # noqa: N802 (http.server API)
            body = self.rfile.read(int(self.headers["Content-Length"]))
            if state["fail"]:
                self.send_response(500)
                self.end_headers()
                return
            state["posts"].append((self.headers.get("Authorization"), json.loads(body)))
            self.send_response(204)
            self.end_headers()

        def log_message(self, *args):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), H)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/hook", state
    server.shutdown()
    server.server_close()


def _store_with_an_episode(url: str, opening_verdicts):
    """A store whose pair P went into alert in February and back in April."""
    verdicts = opening_verdicts(
        (0.1, 2.0, 2.1, 0.3),
        ("normal", "alert", "alert", "normal"),
        message="opening +2 mm: beyond the alert limit 1 mm",
    )
    store = open_store(url, site_key="S")
    with store.transaction(site_name="S") as tx:
        tx.replace_assessments("pair", "P", "opening_mm", verdicts)
    return store


def _notify(smtp_port: int, hook_url: str, **kw) -> Notify:
    kw.setdefault("max_age_days", 365.0)
    return Notify(
        email=(EmailTarget(host="127.0.0.1", port=smtp_port, starttls=False,
                           sender="fortezza@example.org", to=("eng@example.org",)),),
        webhook=(WebhookTarget(url=hook_url, token_env=TOKEN_ENV),),
        retry_delay_s=0.0, timeout_s=5.0, **kw,
    )  # fmt: skip


def test_onset_and_end_are_sent_once_by_mail_and_webhook(
    store_url, opening_verdicts, smtp, hook, monkeypatch
):
    monkeypatch.setenv(TOKEN_ENV, TOKEN)
    (port, mails), (url, state) = smtp, hook
    with _store_with_an_episode(store_url, opening_verdicts) as store:
        assert [e.what for e in events(store, max_age_days=365)] == ["onset", "end"]
        notify = _notify(port, url)
        rep = send_pending(store, notify, site="Bastion")
        assert (rep.sent, rep.already_sent, rep.failed) == (4, 0, [])
        assert [m[0] for m in mails] == [["eng@example.org"]] * 2
        assert "Subject: [Fortezza] Bastion: ALERT: pair P opening_mm" in mails[0][1]
        assert "beyond the alert limit 1 mm" in mails[0][1]
        assert [p[1]["event"] for p in state["posts"]] == ["onset", "end"]
        assert state["posts"][0][0] == f"Bearer {TOKEN}"
        assert state["posts"][0][1]["subject"] == "P" and state["posts"][0][1]["site"] == "Bastion"
        # A re-run (the step run again) tells nobody anything again.
        rep = send_pending(store, notify, site="Bastion")
        assert (rep.sent, rep.already_sent) == (0, 4)
        assert len(mails) == 2 and len(state["posts"]) == 2


def test_a_failed_target_is_retried_reported_and_sent_later(
    store_url, opening_verdicts, smtp, hook, monkeypatch
):
    monkeypatch.setenv(TOKEN_ENV, TOKEN)
    (port, mails), (url, state) = smtp, hook
    state["fail"] = True
    with _store_with_an_episode(store_url, opening_verdicts) as store:
        notify = _notify(port, url, attempts=2)
        rep = send_pending(store, notify, site="Bastion")
        assert rep.sent == 2 and len(rep.failed) == 2  # mail delivered, webhook not
        assert {f["error"] for f in rep.failed} == {"HTTP 500 Internal Server Error"}
        assert TOKEN not in json.dumps(rep.to_json())
        state_rows = store.notifications()
        assert sorted(s.attempts for s in state_rows.values() if s.status == "failed") == [2, 2]
        assert store.alerts()[0].status == "alert"  # the alert itself is kept
        state["fail"] = False
        rep = send_pending(store, notify, site="Bastion")
        assert (rep.sent, rep.already_sent, rep.failed) == (2, 2, [])
        assert len(mails) == 2 and [p[1]["event"] for p in state["posts"]] == ["onset", "end"]


def test_target_down_or_secret_missing_is_a_clear_failure(store_url, opening_verdicts, monkeypatch):
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    with _store_with_an_episode(store_url, opening_verdicts) as store:
        notify = _notify(_free_port(), f"http://127.0.0.1:{_free_port()}/hook", attempts=1)
        rep = send_pending(store, notify, site="Bastion")
        assert rep.sent == 0 and len(rep.failed) == 4
        errors = {f["target"].split(":")[0]: f["error"] for f in rep.failed}
        assert "ConnectionRefusedError" in errors["email"]
        assert f"environment variable {TOKEN_ENV} is not set" in errors["webhook"]


def test_old_history_is_not_sent_on_first_configuration(
    store_url, opening_verdicts, smtp, hook, monkeypatch
):
    monkeypatch.setenv(TOKEN_ENV, TOKEN)
    (port, mails), (url, _) = smtp, hook
    with _store_with_an_episode(store_url, opening_verdicts) as store:
        rep = send_pending(store, _notify(port, url, max_age_days=45), site="Bastion")
        assert rep.sent == 2 and "alert ended" in mails[0][1]  # the end only (1 month old)
