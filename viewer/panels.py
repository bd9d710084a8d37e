"""The side panel that opens when a crack, a marker pair or a sensor is clicked:
its details and the plotly charts of its history, one panel per browser.

Engineers get the numbers with their uncertainty; the public gets plain-language
text and the same charts. Without monitoring data the panel says so, no charts.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Any, Literal

import viser

from viewer import describe
from viewer.choices import Mode
from viewer.data import SiteData
from viewer.i18n import DEFAULT, tr

logger = logging.getLogger(__name__)

Kind = Literal["crack", "pair", "sensor"]


@dataclass(kw_only=True)
class Selection:
    kind: Kind
    id: str
    panel: Any
    n_charts: int


@dataclass(kw_only=True)
class DetailsPanels:
    """Per-client details panels (a browser's click opens only its own panel)."""

    data: SiteData
    mode: Mode
    selections: dict[int, Selection] = field(default_factory=dict)
    lang: dict[int, str] = field(default_factory=dict)
    """Client id → language of the public texts (`viewer.public_texts.PublicTexts` sets it)."""
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def _text(self, kind: Kind, obj_id: str, epoch: str | None, lang: str = DEFAULT) -> str:
        if self.mode == "public":
            if kind == "sensor":
                return describe.plain_sensor_text(self.data, obj_id, lang)
            if kind == "pair":
                crack = next(p.crack for p in self.data.cfg.pairs if p.id == obj_id)
                if crack is None:  # a pair declared without a crack
                    return tr(lang, "pair.plain", id=obj_id)
                return describe.plain_crack_text(self.data, crack, lang)
            return describe.plain_crack_text(self.data, obj_id, lang)
        return {
            "crack": describe.crack_details,
            "pair": describe.pair_details,
            "sensor": describe.sensor_details,
        }[kind](self.data, obj_id, epoch)

    def _charts(self, kind: Kind, obj_id: str, epoch: str | None, lang: str = DEFAULT) -> list[Any]:
        return {
            "crack": describe.crack_charts,
            "pair": describe.pair_charts,
            "sensor": describe.sensor_charts,
        }[kind](self.data, obj_id, epoch, lang)

    def title(self, kind: Kind, obj_id: str, lang: str = DEFAULT) -> str:
        """The panel's (and the object's button's) name: "Crack C1", "Lesione C1"."""
        return tr(lang, kind, id=obj_id)

    def show(self, client: viser.ClientHandle, kind: Kind, obj_id: str, epoch: str | None) -> None:
        """Open (or replace) `client`'s panel with the details of one object."""
        with self._lock:
            old = self.selections.pop(client.client_id, None)
            if old is not None:
                old.panel.remove()
            lang = self.lang.get(client.client_id, DEFAULT)
            figs = self._charts(kind, obj_id, epoch, lang)
            panel = client.gui.add_panel()
            with panel.add_tab(self.title(kind, obj_id, lang), viser.Icon.CHART_LINE):
                client.gui.add_markdown(self._text(kind, obj_id, epoch, lang))
                if not figs:
                    client.gui.add_markdown(tr(lang, "no_charts"))
                for fig in figs:
                    client.gui.add_plotly(
                        fig, aspect=1.4, config={"displaylogo": False, "displayModeBar": False}
                    )
                close = client.gui.add_button(tr(lang, "close"), icon=viser.Icon.X)
            close.on_click(lambda e: self.close(e.client))
            panel.dock_left()
            panel.set_width(420)
            self.selections[client.client_id] = Selection(
                kind=kind, id=obj_id, panel=panel, n_charts=len(figs)
            )

    def close(self, client: viser.ClientHandle | None) -> None:
        if client is None:
            return
        with self._lock:
            sel = self.selections.pop(client.client_id, None)
        if sel is not None:
            sel.panel.remove()

    def refresh(
        self,
        clients: dict[int, viser.ClientHandle],
        epoch: str | None,
        *,
        only: set[tuple[str, str]] | None = None,
    ) -> None:
        """Redraw the open panels of `clients` for another epoch (or new data); with
        `only`, just the panels showing one of these (kind, id)."""
        for cid, sel in list(self.selections.items()):
            client = clients.get(cid)
            if client is not None and (only is None or (sel.kind, sel.id) in only):
                self.show(client, sel.kind, sel.id, epoch)

    def forget(self, client_id: int) -> None:
        self.selections.pop(client_id, None)
