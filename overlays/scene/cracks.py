"""`CrackOverlay`: a crack drawn on the model as a coloured tube along its polyline,
with a label of its latest opening and width.

Scene nodes: ``/overlays/cracks/<id>/line`` (clickable tube mesh) and
``/overlays/cracks/<id>/label``. Colour by status (normal / watch / alert).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from overlays.charts import STATUS_RGB
from overlays.scene.element import SceneElement
from overlays.scene.geometry import tube_mesh

logger = logging.getLogger(__name__)


def crack_label(
    crack_id: str, *, opening_mm: float | None, width_mm: float | None, status: str
) -> str:
    """ "C1 · opening +0.42 mm · width 0.21 mm · watch"."""
    parts = [crack_id]
    if opening_mm is not None:
        parts.append(f"opening {opening_mm:+.2f} mm")
    if width_mm is not None:
        parts.append(f"width {width_mm:.2f} mm")
    if status != "unknown":
        parts.append(status)
    return " · ".join(parts)


@dataclass(kw_only=True)
class CrackOverlay(SceneElement):
    """A crack under watch, drawn on the surface."""

    crack_id: str
    polyline_site_m: np.ndarray
    """(N, 3) float, N >= 2, metres, site frame, points along the crack on the surface."""
    normal_site: np.ndarray
    """(3,) unit outward normal of the wall near the crack (labels sit in front of it)."""
    status: str = "unknown"
    tube_radius_m: float = 0.015

    @property
    def object_id(self) -> str:
        return self.crack_id

    @property
    def root(self) -> str:
        return f"/overlays/cracks/{self.crack_id}"

    @property
    def label_position(self) -> np.ndarray:
        top = self.polyline_site_m[int(np.argmax(self.polyline_site_m[:, 2]))]
        return top + 0.05 * self.normal_site + np.array([0.0, 0.0, 0.05])

    @property
    def centre_site_m(self) -> np.ndarray:
        return self.polyline_site_m[len(self.polyline_site_m) // 2]

    def install(self, server: Any) -> None:
        """Add the tube and label to a viser server (or anything with `.scene`)."""
        # Lift the tube off the surface by its radius so it is not buried in the mesh.
        pts = self.polyline_site_m + self.tube_radius_m * self.normal_site
        verts, faces = tube_mesh(pts, radius_m=self.tube_radius_m)
        line = server.scene.add_mesh_simple(
            f"{self.root}/line",
            verts,
            faces,
            color=STATUS_RGB.get(self.status, STATUS_RGB["unknown"]),
            cast_shadow=False,
            receive_shadow=False,
        )
        self.bind_click(line)
        self.handles["line"] = line
        self.add_label(server)

    def update(self, *, status: str, label: str) -> None:
        """Show another epoch's state (colour and label) on the installed nodes."""
        self.status = status
        self.set_label(label)
        if "line" in self.handles:
            self.handles["line"].color = STATUS_RGB.get(status, STATUS_RGB["unknown"])
