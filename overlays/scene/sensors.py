"""`SensorOverlay`: an icon at a sensor's position and a label with its latest
reading and time.

Scene nodes: ``/overlays/sensors/<id>/icon`` (clickable; shape by kind: a sphere
for temperature/humidity, a box for crackmeters, a cylinder for tiltmeters) and
``/overlays/sensors/<id>/label``.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from overlays.charts import STATUS_RGB
from overlays.scene.element import SceneElement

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
class SensorOverlay(SceneElement):
    """A sensor fixed on the structure."""

    sensor_id: str
    kind: str
    position_site_m: np.ndarray
    """(3,) metres, site frame."""
    status: str = "normal"
    size_m: float = 0.08

    @property
    def object_id(self) -> str:
        return self.sensor_id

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
        self.bind_click(icon)
        self.handles["icon"] = icon
        self.add_label(server)

    def update(self, *, label: str, status: str) -> None:
        self.status = status
        self.set_label(label)
        if "icon" in self.handles:
            self.handles["icon"].color = self._colour()
