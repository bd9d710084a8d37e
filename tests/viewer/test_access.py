"""Access control with real HTTP and websocket clients: engineer and pilot modes ask
for the password of $FORTEZZA_VIEW_PASSWORD, refuse to start on a network address
without it; public mode asks nothing and serves nothing of the site folder."""

from __future__ import annotations

import base64
import logging
import urllib.error
import urllib.request

import pytest

from fortezza.errors import UserError
from tests.viewer.conftest import FakeBrowser, wait_for

SECRET = "correct horse battery staple"


def _basic(password: str, user: str = "engineer") -> dict[str, str]:
    token = base64.b64encode(f"{user}:{password}".encode()).decode()
    return {"Authorization": f"Basic {token}"}


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


@pytest.fixture(scope="module")
def guarded(viewer_site):
    from viewer.app import start

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FORTEZZA_VIEW_PASSWORD", SECRET)
        app = start(viewer_site, port=0, mode="engineer", refresh_s=0)
    yield app
    app.stop()


def test_wrong_or_missing_password_is_refused(guarded, caplog):
    from websockets.exceptions import InvalidStatus

    url = guarded.url
    status, headers, _ = _get(url)
    assert status == 401 and headers["WWW-Authenticate"].startswith('Basic realm="Fortezza')
    with caplog.at_level(logging.WARNING, logger="viewer.access"):
        assert _get(url, _basic("wrong"))[0] == 401
        assert _get(url + "index.html", {"Authorization": "Basic !!notbase64"})[0] == 401
        assert _get(url, {"Cookie": "fortezza_view=0123abcd"})[0] == 401
        for headers_ in (None, _basic("wrong"), {"Cookie": "fortezza_view=guess"}):
            with pytest.raises(InvalidStatus) as e:
                FakeBrowser(url, headers=headers_)
            assert e.value.response.status_code == 401
    assert "wrong password" in caplog.text and SECRET not in caplog.text
    assert not guarded.server.get_clients()


def test_right_password_opens_page_and_websocket(guarded):
    status, headers, body = _get(guarded.url, _basic(SECRET, user="anyone"))
    assert status == 200 and b"<html" in body.lower()
    cookie = headers["Set-Cookie"].split(";")[0]
    assert cookie.startswith("fortezza_view=") and SECRET not in headers["Set-Cookie"]
    # The page's websocket carries the cookie (browsers do not always resend basic auth).
    server = guarded.server
    for h in ({"Cookie": cookie}, _basic(SECRET)):
        before = set(server.get_clients())
        b = FakeBrowser(guarded.url, headers=h)
        try:  # a client of its own (viser: connected once its camera arrives)
            wait_for(
                lambda seen=before: set(server.get_clients()) - seen or None, what="the client"
            )
        finally:
            b.close()
    assert _get(guarded.url + "index.html", {"Cookie": cookie})[0] == 200


def test_network_address_without_password_refuses_to_start(viewer_site, monkeypatch, capsys):
    from fortezza.cli import main
    from viewer import access

    monkeypatch.delenv("FORTEZZA_VIEW_PASSWORD", raising=False)
    for mode in ("engineer", "pilot"):
        with pytest.raises(UserError, match="FORTEZZA_VIEW_PASSWORD"):
            access.required_secret(mode, "0.0.0.0")
        assert access.required_secret(mode, "127.0.0.1") is None
        assert access.required_secret(mode, "::1") is None
        assert access.required_secret(mode, "localhost") is None
    assert access.required_secret("public", "0.0.0.0") is None
    assert main(["view", str(viewer_site.root), "--host", "0.0.0.0", "--port", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "FORTEZZA_VIEW_PASSWORD" in err and len(err.splitlines()) == 1
    monkeypatch.setenv("FORTEZZA_VIEW_PASSWORD", SECRET)
    assert access.required_secret("engineer", "192.168.1.20") == SECRET


def test_public_mode_needs_no_login_and_serves_no_site_file(viewer_site, monkeypatch):
    from viewer.app import start

    monkeypatch.setenv("FORTEZZA_VIEW_PASSWORD", SECRET)
    app = start(viewer_site, port=0, mode="public", refresh_s=0)
    try:
        assert app.gate is None and _get(app.url)[0] == 200
        # viser serves its own web client only: nothing of the site folder.
        for path in (
            "site.toml",
            "monitoring.sqlite",
            "markers/2026-01-15.json",
            "sensors/CM1.csv",
            "model/mesh.glb",
            "../site.toml",
            "%2e%2e/site.toml",
        ):
            assert _get(app.url + path)[0] == 404, path
        # No engineer control: no slider, no tool, no marker frame.
        b = FakeBrowser(app.url)
        try:
            wait_for(lambda: app.server.get_clients() or None, what="the client")
            wait_for(lambda: any(m.get("type") == "ReplayDoneMessage" for m in b.received))
            # What changed is told in the public's words, marker pairs left out.
            from viewer import describe
            from viewer.live import Change

            app.notify(
                [
                    Change(kind="pair", id="27-20", text="Pair 27-20: 27-20 · 500.70 ± 0.03 mm"),
                    Change(kind="crack", id="C1", text="Crack C1: C1 · opening +1.20 mm"),
                ]
            )
            told = wait_for(lambda: b.notifications() or None, what="the notification")
            assert told[0]["body"] == describe.public_crack_label(app.data, "C1")
        finally:
            b.close()
        kinds = {m.get("type") for m in b.received}
        assert "GuiSliderMessage" not in kinds and "GuiCheckboxMessage" not in kinds
        assert not any("/overlays/pairs" in str(m.get("name", "")) for m in b.received)
        assert not any(str(viewer_site.root) in str(m) for m in b.received)
        assert not app.views and app.measure is None
    finally:
        app.stop()
