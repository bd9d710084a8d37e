"""`View`: what one audience of the viewer sees and works with.

A view holds the overlays drawn at its epoch, its epoch slider and its engineer
tools. The shared view lives on the server (every browser sees it: public and pilot
modes, and engineer mode with ``--presenter``); in engineer mode each browser
otherwise gets a view of its own, drawn in its client-scoped scene and panel
(viser: a client-scoped node shadows the server's node of the same name for that
one browser), so one engineer's epoch or section leaves the others' alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import viser

from overlays.scene.cracks import CrackOverlay
from overlays.scene.markers import MarkerPairOverlay
from overlays.scene.sensors import SensorOverlay
from viewer.tools import LightTool, MeasureTool, SectionTool


@dataclass(kw_only=True)
class View:
    """One audience's state; `target` is the `viser.ViserServer` (shared) or one
    browser's `viser.ClientHandle`."""

    target: Any = None
    epoch: str | None = None
    """The epoch shown; None: the latest, with the sensors' latest readings (a live
    view follows new epochs and readings)."""
    cracks: dict[str, CrackOverlay] = field(default_factory=dict)
    pairs: dict[str, MarkerPairOverlay] = field(default_factory=dict)
    sensors: dict[str, SensorOverlay] = field(default_factory=dict)
    measure: MeasureTool | None = None
    section: SectionTool | None = None
    light: LightTool | None = None
    slider: Any = None
    """The epoch slider (a GUI handle), once there are two epochs to choose from."""
    slider_text: Any = None

    @property
    def client_id(self) -> int | None:
        """The browser's id, or None for the shared view."""
        return self.target.client_id if isinstance(self.target, viser.ClientHandle) else None

    @property
    def labelled_overlays(self) -> list[CrackOverlay | MarkerPairOverlay | SensorOverlay]:
        """Cracks, then pairs, then sensors: the order their labels keep their place."""
        return [*self.cracks.values(), *self.pairs.values(), *self.sensors.values()]
