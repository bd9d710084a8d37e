"""The public guided tour: the saved viewpoints of site.toml's [[tour]], each with a
short text, walked through with previous / next (as 3DHOP and Voyager tours do).

Each browser has its own place in the tour: the GUI is built per client.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import viser

from fortezza.config import TourStop

logger = logging.getLogger(__name__)


@dataclass(kw_only=True)
class Tour:
    stops: Sequence[TourStop]
    index: dict[int, int] = field(default_factory=dict)
    """Current stop per client id."""
    _text: dict[int, Any] = field(default_factory=dict)

    def install_for(self, client: viser.ClientHandle) -> None:
        """Add the tour's folder to one browser's panel."""
        if not self.stops:
            return
        with client.gui.add_folder("Guided tour", order=5):
            self._text[client.client_id] = client.gui.add_markdown(
                f"{len(self.stops)} stops. Press **Next** to start."
            )
            prev = client.gui.add_button("Previous", icon=viser.Icon.PLAYER_TRACK_PREV)
            nxt = client.gui.add_button("Next", icon=viser.Icon.PLAYER_TRACK_NEXT)
        prev.on_click(lambda e: self.step(e.client, -1))
        nxt.on_click(lambda e: self.step(e.client, +1))

    def step(self, client: viser.ClientHandle | None, delta: int) -> None:
        if client is None:
            return
        cur = self.index.get(client.client_id, -1)
        self.go(client, max(0, min(len(self.stops) - 1, cur + delta)))

    def go(self, client: viser.ClientHandle, i: int) -> None:
        """Move `client`'s camera to stop `i` and show its text."""
        stop = self.stops[i]
        self.index[client.client_id] = i
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = stop.position
            client.camera.look_at = stop.look_at
        text = self._text.get(client.client_id)
        if text is not None:
            text.content = f"**{i + 1}/{len(self.stops)} · {stop.title}**\n\n{stop.text}"
