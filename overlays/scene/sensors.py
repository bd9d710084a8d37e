"""`SensorOverlay`: an icon at a sensor's position and a label with its latest
reading and time.

Scene nodes: ``/overlays/sensors/<id>/icon`` (clickable; shape by kind: a sphere
for temperature/humidity, a box for crackmeters, a cylinder for tiltmeters) and
``/overlays/sensors/<id>/label``.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from overlays.charts import STATUS_RGB
from overlays.scene.cracks import ClickCallback, add_label, bind_click

_KIND_RGB = {
    "temperature_humidity": (40, 120, 220),
    "crackmeter": (150, 60, 200),
    "tiltmeter": (20, 160, 160),
    "other": (90, 90, 90),
}


def sensor_label(
    sensor_id: str, readings: Sequence[tuple[str, float, str]], when: dt.datetime | None
) -> str:
    """ "TH1 · 18.2 °C · 64.0 % · 2026-03-01 10:00 UTC" from (name, value, unit) readings."""
    parts = [sensor_id] + [f"{v:.3g} {u}".strip() for _, v, u in readings]
    if when is not None:
        parts.append(when.strftime("%Y-%m-%d %H:%M UTC"))
    return " · ".join(parts)


@dataclass(kw_only=True)
class SensorOverlay:
    """A sensor fixed on the structure."""

    sensor_id: str
    kind: str
    position_site_m: np.ndarray
    """(3,) metres, site frame."""
    label: str = ""
    status: str = "normal"
    size_m: float = 0.08
    label_moved_to_site_m: np.ndarray | None = None
    """(3,) where the label layout put the label, or None to leave it at `label_position`."""
    label_leader_from_site_m: np.ndarray | None = None
    """(3,) start of the leader line to a moved label (default `label_position`)."""
    label_anchor: str = "bottom-center"
    on_click: ClickCallback | None = None
    handles: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def root(self) -> str:
        return f"/overlays/sensors/{self.sensor_id}"

    @property
    def label_position(self) -> np.ndarray:
        """Just above the icon."""
        return np.asarray(self.position_site_m, dtype=float) + np.array([0.0, 0.0, self.size_m])

    def _colour(self) -> tuple[int, int, int]:
        if self.status in ("watch", "alert"):
            return STATUS_RGB[self.status]
        return _KIND_RGB.get(self.kind, _KIND_RGB["other"])

    def install(self, server: Any) -> None:
        pos = tuple(np.asarray(self.position_site_m, dtype=float))
        s = self.size_m
        name = f"{self.root}/icon"
        if self.kind == "crackmeter":
            icon = server.scene.add_box(
                name, dimensions=(2 * s, s / 2, s / 2), color=self._colour(), position=pos
            )
        elif self.kind == "tiltmeter":
            icon = server.scene.add_cylinder(
                name, radius=s / 2, height=s, color=self._colour(), position=pos
            )
        else:
            icon = server.scene.add_icosphere(
                name, radius=s / 2, color=self._colour(), position=pos, subdivisions=2
            )
        bind_click(icon, self.on_click, self.sensor_id)

        self.handles["icon"] = icon
        add_label(
            server,
            self.root,
            self.label or self.sensor_id,
            position_site_m=self.label_position,
            anchor=self.label_anchor,
            moved_to_site_m=self.label_moved_to_site_m,
            leader_from_site_m=self.label_leader_from_site_m,
            handles=self.handles,
        )

    def update(self, *, label: str, status: str) -> None:
        self.label, self.status = label, status
        if self.handles:
            self.handles["label"].text = label or self.sensor_id
            self.handles["icon"].color = self._colour()

    def set_visible(self, visible: bool) -> None:
        for h in self.handles.values():
            h.visible = visible
