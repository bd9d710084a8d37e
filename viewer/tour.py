"""The public guided tour: the saved viewpoints of site.toml's [[tour]], each with a
short text, walked through with previous / next (as 3DHOP and Voyager tours do).

Each browser has its own place in the tour, and its own language: the GUI is built
per client.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import viser

from fortezza.config import TourStop
from viewer.i18n import DEFAULT, tr

logger = logging.getLogger(__name__)


@dataclass(kw_only=True)
class Tour:
    stops: Sequence[TourStop]
    index: dict[int, int] = field(default_factory=dict)
    """Current stop per client id."""
    _text: dict[int, Any] = field(default_factory=dict)
    _folder: dict[int, Any] = field(default_factory=dict)
    _stops: dict[int, Sequence[TourStop]] = field(default_factory=dict)
    """The stops as each client reads them (its language)."""

    def install_for(
        self,
        client: viser.ClientHandle,
        *,
        stops: Sequence[TourStop] | None = None,
        lang: str = DEFAULT,
    ) -> None:
        """Add the tour's folder to one browser's panel (`stops`: the tour in `lang`)."""
        stops = self.stops if stops is None else stops
        if not stops:
            return
        self._stops[client.client_id] = stops
        with client.gui.add_folder(tr(lang, "tour"), order=5) as folder:
            self._folder[client.client_id] = folder
            self._text[client.client_id] = client.gui.add_markdown(
                tr(lang, "tour.start", n=len(stops))
            )
            prev = client.gui.add_button(tr(lang, "previous"), icon=viser.Icon.PLAYER_TRACK_PREV)
            nxt = client.gui.add_button(tr(lang, "next"), icon=viser.Icon.PLAYER_TRACK_NEXT)
        prev.on_click(lambda e: self.step(e.client, -1))
        nxt.on_click(lambda e: self.step(e.client, +1))
        if client.client_id in self.index:  # reinstalled (another language): same stop
            self._show_text(client.client_id, self.index[client.client_id])

    def remove_for(self, client_id: int) -> None:
        """Take the tour's folder out of a client's panel (it keeps its place)."""
        folder = self._folder.pop(client_id, None)
        if folder is not None:
            folder.remove()
        self._text.pop(client_id, None)

    def step(self, client: viser.ClientHandle | None, delta: int) -> None:
        if client is None:
            return
        cur = self.index.get(client.client_id, -1)
        n = len(self._stops.get(client.client_id, self.stops))
        self.go(client, max(0, min(n - 1, cur + delta)))

    def go(self, client: viser.ClientHandle, i: int) -> None:
        """Move `client`'s camera to stop `i` and show its text."""
        stop = self._stops.get(client.client_id, self.stops)[i]
        self.index[client.client_id] = i
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = stop.position
            client.camera.look_at = stop.look_at
        self._show_text(client.client_id, i)

    def _show_text(self, client_id: int, i: int) -> None:
        stops = self._stops.get(client_id, self.stops)
        text = self._text.get(client_id)
        if text is not None:
            text.content = f"**{i + 1}/{len(stops)} · {stops[i].title}**\n\n{stops[i].text}"
