"""`CrackOverlay`: a crack drawn on the model as a coloured tube along its polyline,
with a label of its latest opening and width.

Scene nodes: ``/overlays/cracks/<id>/line`` (clickable tube mesh) and
``/overlays/cracks/<id>/label``. Colour by status (normal / watch / alert).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from overlays.charts import STATUS_RGB

logger = logging.getLogger(__name__)

ClickCallback = Callable[[str, Any], None]
"""Called with (object id, viser client handle) when the object is clicked."""


def bind_click(handle: Any, on_click: ClickCallback | None, object_id: str) -> None:
    """Forward clicks on the scene node `handle` to ``on_click(object_id, client)``."""
    if on_click is None:
        return

    @handle.on_click
    def _(event: Any) -> None:
        on_click(object_id, event.client)


LEADER_RGB = (60, 60, 60)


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


def tube_mesh(
    points_m: np.ndarray, *, radius_m: float, sides: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """A closed-ring tube around a polyline.

    points_m: (N, 3) float, N >= 2, site frame. Returns (vertices (N*sides, 3) float32,
    faces (M, 3) uint32); rings are perpendicular to the local tangent.
    """
    pts = np.asarray(points_m, dtype=float)
    if len(pts) < 2:
        raise ValueError("tube_mesh: need at least two points")
    tangents = np.gradient(pts, axis=0)
    tangents /= np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-12)
    # A reference direction not parallel to the tangent, carried along the curve.
    ref = np.array([0.0, 0.0, 1.0])
    if abs(tangents[0] @ ref) > 0.9:
        ref = np.array([1.0, 0.0, 0.0])
    angles = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    rings = []
    for p, t in zip(pts, tangents, strict=True):
        u = np.cross(t, ref)
        if np.linalg.norm(u) < 1e-9:
            u = np.cross(t, [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(t, u)
        ref = u  # parallel transport keeps the rings from twisting
        rings.append(p + radius_m * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v))
    verts = np.concatenate(rings).astype(np.float32)
    faces = []
    for i in range(len(pts) - 1):
        for k in range(sides):
            a, b = i * sides + k, i * sides + (k + 1) % sides
            c, d = a + sides, b + sides
            faces += [(a, b, d), (a, d, c)]
    return verts, np.asarray(faces, dtype=np.uint32)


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
class CrackOverlay:
    """A crack under watch, drawn on the surface."""

    crack_id: str
    polyline_site_m: np.ndarray
    """(N, 3) float, N >= 2, metres, site frame, points along the crack on the surface."""
    normal_site: np.ndarray
    """(3,) unit outward normal of the wall near the crack (labels sit in front of it)."""
    status: str = "unknown"
    label: str = ""
    tube_radius_m: float = 0.015
    label_moved_to_site_m: np.ndarray | None = None
    """(3,) where the label layout put the label, or None to leave it at `label_position`."""
    label_leader_from_site_m: np.ndarray | None = None
    """(3,) start of the leader line to a moved label (default `label_position`)."""
    label_anchor: str = "bottom-center"
    on_click: ClickCallback | None = None
    handles: dict[str, Any] = field(default_factory=dict, repr=False)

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
        bind_click(line, self.on_click, self.crack_id)

        self.handles["line"] = line
        add_label(
            server,
            self.root,
            self.label or self.crack_id,
            position_site_m=self.label_position,
            anchor=self.label_anchor,
            moved_to_site_m=self.label_moved_to_site_m,
            leader_from_site_m=self.label_leader_from_site_m,
            handles=self.handles,
        )

    def update(self, *, status: str, label: str) -> None:
        """Show another epoch's state (colour and label) on the installed nodes."""
        self.status, self.label = status, label
        if "line" in self.handles:
            self.handles["line"].color = STATUS_RGB.get(status, STATUS_RGB["unknown"])
            self.handles["label"].text = label or self.crack_id

    def set_visible(self, visible: bool) -> None:
        for h in self.handles.values():
            h.visible = visible
