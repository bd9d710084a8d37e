"""The public mode's texts per browser, in its language (`PublicTexts`): the
catalogue and the choice of language are `viewer.i18n`, the figures' sentences
`viewer.describe`."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import viser

from fortezza.config import SiteConfig
from viewer import describe
from viewer.i18n import DEFAULT, NAMES, accept_language, offered, pick, tr, translated


@dataclass(kw_only=True)
class PublicTexts:
    """Per browser, the public mode's texts in its language: the site's name and
    description, the tour, the cracks' 3D labels (client-side variants that shadow the
    shared English ones), the details panels' words (through `lang`, which the panels
    read), and a language switch when the site offers more than one."""

    cfg: SiteConfig
    data: Any
    """`viewer.data.SiteData` (the figures in the labels)."""
    tour: Any
    """`viewer.tour.Tour`."""
    cracks: Callable[[], dict[str, Any]]
    """Crack id → its installed (shared) `CrackOverlay`, as the app holds them now."""
    lang: dict[int, str]
    """Client id → language (shared with `viewer.panels.DetailsPanels`)."""
    on_change: Any = None
    """Called with the client after its language changed (e.g. to close its panel)."""
    objects: Sequence[tuple[str, str]] = ()
    """(kind, id) of the cracks and sensors listed in the panel, in order."""
    on_select: Any = None
    """Called with (client, kind, id) when one of them is clicked in the list."""
    languages: list[str] = field(default_factory=list)
    _handles: dict[int, list[Any]] = field(default_factory=dict)
    _labels: dict[int, dict[str, Any]] = field(default_factory=dict)
    """Client id → crack id → its client-side label (languages other than English)."""

    def __post_init__(self) -> None:
        self.languages = offered(self.cfg)

    def install_for(self, client: Any, server: Any) -> None:
        lang = pick(accept_language(server, client.client_id), self.languages)
        self.lang[client.client_id] = lang
        if len(self.languages) > 1:
            names = [NAMES[code] for code in self.languages]
            switch = client.gui.add_dropdown(
                " / ".join(tr(code, "language") for code in self.languages),
                options=names,
                initial_value=NAMES[lang],
                order=0.5,
            )
            switch.on_update(
                lambda e: self.set_language(client, self.languages[names.index(switch.value)])
            )
        self._show(client, lang)

    def set_language(self, client: Any, lang: str) -> None:
        """Show `client` the public texts in `lang`."""
        if lang == self.lang.get(client.client_id):
            return
        self.lang[client.client_id] = lang
        for h in self._handles.pop(client.client_id, []):
            h.remove()
        self.tour.remove_for(client.client_id)
        self._show(client, lang)
        if self.on_change is not None:
            self.on_change(client)

    def forget(self, client_id: int) -> None:
        self.lang.pop(client_id, None)
        self._handles.pop(client_id, None)
        self._labels.pop(client_id, None)

    def refresh(self, data: Any) -> None:
        """New figures (the live refresh): every client-side label says them."""
        self.data = data
        for client_id, labels in list(self._labels.items()):
            lang = self.lang.get(client_id, DEFAULT)
            for cid, handle in labels.items():
                handle.text = describe.public_crack_label(data, cid, lang)

    def _select(self, client: Any, kind: str, oid: str) -> Callable[[Any], None]:
        def cb(_: Any) -> None:
            if self.on_select is not None:
                self.on_select(client, kind, oid)

        return cb

    def _show(self, client: Any, lang: str) -> None:
        c = translated(self.cfg, lang)
        handles = [client.gui.add_markdown(f"## {c.site.name}\n\n{c.site.description}", order=0)]
        if self.objects:  # the list, its buttons named in `lang`
            folder = client.gui.add_folder(tr(lang, "list"), order=10)
            handles.append(folder)
            with folder:
                client.gui.add_markdown(tr(lang, "list.hint"))
                for kind, oid in self.objects:
                    b = client.gui.add_button(tr(lang, kind, id=oid), icon=viser.Icon.CHART_LINE)
                    b.on_click(self._select(client, kind, oid))
        labels: dict[str, Any] = {}
        if lang != DEFAULT:
            with client.atomic():
                for cid, ov in self.cracks().items():
                    shared = ov.handles.get("label")
                    if shared is None:
                        continue
                    label = client.scene.add_label(
                        f"{ov.root}/label",
                        describe.public_crack_label(self.data, cid, lang),
                        position=tuple(shared.position),
                        anchor=ov.label_anchor,
                    )
                    handles.append(label)
                    labels[cid] = label
        self._handles[client.client_id] = handles
        self._labels[client.client_id] = labels
        self.tour.install_for(client, stops=c.tour, lang=lang)
