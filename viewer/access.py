"""Who may open the viewer: a login in front of viser's server for engineer and pilot modes.

viser serves its web client and its websocket on one port with the `websockets`
library, whose ``process_request`` hook sees every HTTP request and every websocket
handshake before viser does. `gated_server` installs a `Gate` there: a request
passes with HTTP basic auth (any user name, the password of the environment
variable ``FORTEZZA_VIEW_PASSWORD``) or with the session cookie the gate sets on
the first authorised response (browsers send cookies, not always basic-auth
credentials, with the websocket handshake); anything else gets ``401`` and the
browser asks for the password. The secret comes from the environment only (never
site.toml) and is never logged nor written anywhere.

Rules (`required_secret`): public mode needs no login; engineer and pilot modes
need one when the password is set, and refuse to start without it on any address
other than localhost / 127.0.0.1 / ::1. Basic auth sends the password in clear:
beyond a trusted network, put the viewer behind a TLS reverse proxy (docs/viewer.md).
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import hashlib
import hmac
import http
import ipaddress
import logging
import os
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from fortezza.errors import UserError
from viewer.choices import Mode

logger = logging.getLogger(__name__)

PASSWORD_ENV = "FORTEZZA_VIEW_PASSWORD"
COOKIE = "fortezza_view"
REALM = "Fortezza viewer"


def is_local(host: str) -> bool:
    """True for addresses only this machine can reach."""
    if host in ("localhost", "ip6-localhost"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def required_secret(mode: Mode, host: str) -> str | None:
    """The password the viewer must ask for, or None (no login).

    Raises:
        UserError: engineer or pilot mode on a non-local address with no password set.
    """
    if mode == "public":
        return None
    secret = os.environ.get(PASSWORD_ENV) or None
    if secret is None and not is_local(host):
        raise UserError(
            f"--host {host}: {mode} mode reachable from the network needs a login: set "
            f"the environment variable {PASSWORD_ENV} (or bind 127.0.0.1 behind a proxy "
            "that asks for one)"
        )
    return secret


@dataclass(kw_only=True)
class Gate:
    """Checks one HTTP request or websocket handshake against the secret."""

    secret: str = field(repr=False)
    _token: str = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # The cookie holds a keyed hash, not the password itself.
        self._token = hmac.new(
            self.secret.encode(), b"fortezza-view-session", hashlib.sha256
        ).hexdigest()

    def _basic_ok(self, header: str | None) -> bool | None:
        """True/False for a basic-auth header with the right/wrong password; None without one."""
        if not header or not header.lower().startswith("basic "):
            return None
        try:
            user_pass = base64.b64decode(header[6:].strip(), validate=True).decode("utf-8")
        except (binascii.Error, UnicodeDecodeError):
            return False
        password = user_pass.partition(":")[2]
        return hmac.compare_digest(password.encode(), self.secret.encode())

    def _cookie_ok(self, header: str | None) -> bool:
        for part in (header or "").split(";"):
            name, _, value = part.strip().partition("=")
            if name == COOKIE and hmac.compare_digest(value.encode(), self._token.encode()):
                return True
        return False

    def check(self, headers: Any) -> tuple[bool, bool, bool]:
        """(allowed, set the cookie, a wrong password was given) for a request's
        headers (a `Headers` or a dict)."""
        basic = self._basic_ok(headers.get("Authorization"))
        if basic:
            return True, True, False
        if self._cookie_ok(headers.get("Cookie")):
            return True, False, False
        return False, False, basic is False

    def cookie_header(self) -> str:
        return f"{COOKIE}={self._token}; Path=/; HttpOnly; SameSite=Strict"

    def process_request(self, inner: Callable[[Any, Any], Any] | None) -> Callable[[Any, Any], Any]:
        """A websockets ``process_request`` that checks first, then hands the request
        to `inner` (viser's own: its web client's files)."""

        def hook(connection: Any, request: Any) -> Any:
            allowed, set_cookie, wrong = self.check(request.headers)
            if not allowed:
                if wrong:
                    logger.warning("viewer: wrong password from %s", _peer(connection))
                response = connection.respond(http.HTTPStatus.UNAUTHORIZED, "Login required.\n")
                response.headers["WWW-Authenticate"] = f'Basic realm="{REALM}", charset="UTF-8"'
                return response
            response = inner(connection, request) if inner is not None else None
            if response is not None and set_cookie:
                response.headers["Set-Cookie"] = self.cookie_header()
            return response

        return hook


def _peer(connection: Any) -> str:
    try:
        return str(connection.remote_address[0])
    except (AttributeError, IndexError, TypeError):
        return "?"


_patch_lock = threading.Lock()


@contextlib.contextmanager
def gated_server(gate: Gate | None, host: str, port: int) -> Iterator[Callable[[], bool]]:
    """While the ``with`` block creates a `viser.ViserServer` for (host, port), put
    `gate` in front of its ``process_request``. Yields a function telling whether the
    gate was installed: the caller must refuse to serve when it was not (a viser
    whose server no longer goes through ``websockets.asyncio.server.serve``).

    viser creates its websockets server inside its own thread and gives no hook for
    it, so ``serve`` is wrapped for as long as the block runs (viser's constructor
    returns once the socket is bound), and only for the server on (host, port).
    """
    if gate is None:
        yield lambda: True
        return
    import websockets.asyncio.server as ws_server

    installed = threading.Event()
    with _patch_lock:
        original = ws_server.serve

        def serve(handler: Any, h: Any = None, p: Any = None, **kw: Any) -> Any:
            if h == host:  # viser's server (it may try port + 1, + 2 ... when taken)
                kw["process_request"] = gate.process_request(kw.get("process_request"))
                installed.set()
            return original(handler, h, p, **kw)

        ws_server.serve = serve  # type: ignore[assignment,misc]
        try:
            yield installed.is_set
        finally:
            ws_server.serve = original  # type: ignore[misc]
