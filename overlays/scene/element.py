"""What the scene overlays share: a labelled, clickable object (nerfstudio's
`ViewerElement` idea, kept small).

`SceneElement` holds the label fields, binds clicks on its main node to
``on_click(object id, client)``, adds ``<root>/label`` (and a ``<root>/leader`` line
when the label layout moved the label) and toggles visibility. A subclass says
where it lives (`root`), what it is called (`object_id`), where its label goes
(`label_position`) and draws its own nodes in `install`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

ClickCallback = Callable[[str, Any], None]
"""Called with (object id, viser client handle) when the object is clicked."""

LEADER_RGB = (60, 60, 60)


def bind_click(handle: Any, on_click: ClickCallback | None, object_id: str) -> None:
    """Forward clicks on the scene node `handle` to ``on_click(object_id, client)``."""
    if on_click is None:
        return

    @handle.on_click
    def _(event: Any) -> None:
        on_click(object_id, event.client)


def add_label(
    server: Any,
    root: str,
    text: str,
    *,
    position_site_m: np.ndarray,
    anchor: str,
    moved_to_site_m: np.ndarray | None,
    leader_from_site_m: np.ndarray | None = None,
    handles: dict[str, Any],
) -> None:
    """``root/label`` at its position, or where the label layout moved it with a thin
    ``root/leader`` line back to what it names (from `leader_from_site_m`, default
    the label's own position)."""
    at = position_site_m if moved_to_site_m is None else moved_to_site_m
    handles["label"] = server.scene.add_label(
        f"{root}/label", text, position=tuple(np.asarray(at, dtype=float)), anchor=anchor
    )
    if moved_to_site_m is not None:
        handles["leader"] = server.scene.add_line_segments(
            f"{root}/leader",
            points=np.stack(
                [
                    position_site_m if leader_from_site_m is None else leader_from_site_m,
                    moved_to_site_m,
                ]
            )[None].astype(np.float32),
            colors=LEADER_RGB,
            thickness=1.5,
            thickness_units="screen",
        )


@dataclass(kw_only=True)
class SceneElement(ABC):
    """A labelled, clickable object of the scene."""

    label: str = ""
    """The label's text; empty: the object's id."""
    label_moved_to_site_m: np.ndarray | None = None
    """(3,) where the label layout put the label, or None to leave it at `label_position`."""
    label_leader_from_site_m: np.ndarray | None = None
    """(3,) start of the leader line to a moved label (default `label_position`)."""
    label_anchor: str = "bottom-center"
    on_click: ClickCallback | None = None
    handles: dict[str, Any] = field(default_factory=dict, repr=False)
    """The installed scene nodes by role ("label", "leader" and the subclass's own)."""

    @property
    @abstractmethod
    def object_id(self) -> str:
        """The id passed to `on_click` and shown when the label is empty."""

    @property
    @abstractmethod
    def root(self) -> str:
        """The scene path of the object's nodes, e.g. ``/overlays/cracks/C1``."""

    @property
    @abstractmethod
    def label_position(self) -> np.ndarray:
        """(3,) metres, site frame: where the label goes unless the layout moved it."""

    @abstractmethod
    def install(self, server: Any) -> None:
        """Add the object's nodes to a viser server (or anything with `.scene`)."""

    def bind_click(self, handle: Any) -> None:
        """Clicks on `handle` call ``on_click(object_id, client)``."""
        bind_click(handle, self.on_click, self.object_id)

    def add_label(self, server: Any) -> None:
        """Add ``root/label`` (and its leader when moved) to the installed nodes."""
        add_label(
            server,
            self.root,
            self.label or self.object_id,
            position_site_m=self.label_position,
            anchor=self.label_anchor,
            moved_to_site_m=self.label_moved_to_site_m,
            leader_from_site_m=self.label_leader_from_site_m,
            handles=self.handles,
        )

    def set_label(self, label: str) -> None:
        """Show another text on the installed label."""
        self.label = label
        if "label" in self.handles:
            self.handles["label"].text = label or self.object_id

    def set_visible(self, visible: bool) -> None:
        for h in self.handles.values():
            h.visible = visible
