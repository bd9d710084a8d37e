"""`PilotOverlay`: the anomalous areas highlighted, a suggested drone viewpoint per
area, and a button per viewpoint that moves the browser camera to what the drone's
camera would see there.

Scene nodes: ``/overlays/pilot/areas/<id>`` (translucent disc on the wall) and
``/overlays/pilot/viewpoints/<n>/frustum`` + ``.../label``. GUI: a "Drone
viewpoints" folder. Viewpoints come from `overlays.missions` (any object with
`position`, `look_at`, `standoff_m`, `gsd_mm_per_px`, `reason`); full flight planning
and exports plug in there, this overlay only draws them.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import viser
import viser.transforms as vtf

from overlays.charts import STATUS_RGB
from overlays.scene.geometry import look_at_axes

logger = logging.getLogger(__name__)


class ViewpointLike(Protocol):
    position: Any
    look_at: Any
    standoff_m: float
    gsd_mm_per_px: float
    reason: str


@dataclass(frozen=True, kw_only=True)
class Area:
    """An area whose measures exceed their limits."""

    id: str
    centre_site_m: np.ndarray
    """(3,) metres, site frame."""
    normal_site: np.ndarray
    """(3,) unit outward normal of the surface."""
    radius_m: float
    status: str
    reason: str


def disc_mesh(
    centre: np.ndarray, normal: np.ndarray, radius_m: float, *, segments: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """A flat disc (fan of triangles) perpendicular to `normal`; (vertices, faces)."""
    n = np.asarray(normal, dtype=float)
    n /= max(np.linalg.norm(n), 1e-12)
    u = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    rim = centre + radius_m * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
    verts = np.vstack([centre, rim]).astype(np.float32)
    faces = [(0, 1 + i, 1 + (i + 1) % segments) for i in range(segments)]
    return verts, np.asarray(faces, dtype=np.uint32)


def look_at_wxyz(position: np.ndarray, look_at: np.ndarray) -> tuple[float, ...]:
    """Orientation (wxyz) of the camera of `look_at_axes`."""
    return tuple(vtf.SO3.from_matrix(look_at_axes(position, look_at)).wxyz)


@dataclass(kw_only=True)
class PilotOverlay:
    """Highlights and viewpoints for the drone pilot."""

    areas: Sequence[Area]
    viewpoints: Sequence[ViewpointLike]
    fov_vertical_rad: float = math.radians(50.0)
    """Vertical field of view of the drone camera."""
    aspect: float = 1.5
    """Image width / height of the drone camera."""
    handles: dict[str, Any] = field(default_factory=dict, repr=False)
    buttons: list[Any] = field(default_factory=list, repr=False)

    def install(self, server: Any, *, gui: bool = True) -> None:
        """Add highlights and frustums; with `gui`, a button per viewpoint."""
        for area in self.areas:
            c = np.asarray(area.centre_site_m) + 0.01 * np.asarray(area.normal_site)
            verts, faces = disc_mesh(c, area.normal_site, area.radius_m)
            self.handles[f"area/{area.id}"] = server.scene.add_mesh_simple(
                f"/overlays/pilot/areas/{area.id}",
                verts,
                faces,
                color=STATUS_RGB.get(area.status, STATUS_RGB["alert"]),
                opacity=0.35,
                side="double",
                cast_shadow=False,
                receive_shadow=False,
            )
        for i, vp in enumerate(self.viewpoints, start=1):
            pos = np.asarray(vp.position, dtype=float)
            root = f"/overlays/pilot/viewpoints/{i}"
            self.handles[f"vp/{i}"] = server.scene.add_camera_frustum(
                f"{root}/frustum",
                fov=self.fov_vertical_rad,
                aspect=self.aspect,
                scale=max(0.15, 0.12 * float(vp.standoff_m)),
                color=(20, 90, 200),
                wxyz=look_at_wxyz(pos, np.asarray(vp.look_at, dtype=float)),
                position=tuple(pos),
            )
            self.handles[f"vp/{i}/label"] = server.scene.add_label(
                f"{root}/label",
                f"V{i} · {vp.standoff_m:.1f} m · {vp.gsd_mm_per_px:.2f} mm/px",
                position=tuple(pos + np.array([0.0, 0.0, 0.1])),
                anchor="bottom-center",
            )
        if gui:
            self._install_gui(server)

    def _install_gui(self, server: Any) -> None:
        with server.gui.add_folder("Drone viewpoints"):
            if not self.viewpoints:
                server.gui.add_markdown("Nothing exceeds its limits: no reinspection needed.")
                return
            server.gui.add_markdown(
                "Each button shows what the drone's camera would see from that viewpoint."
            )
            for i, vp in enumerate(self.viewpoints, start=1):
                subject = getattr(vp, "subject_id", None)
                title = f"{subject} ({getattr(vp, 'status', '')})" if subject else vp.reason
                btn = server.gui.add_button(
                    f"V{i}: {title}"[:60],
                    hint=f"{vp.standoff_m:.1f} m stand-off, {vp.gsd_mm_per_px:.2f} mm/px. {vp.reason}",
                    icon=viser.Icon.DRONE,
                )
                btn.on_click(self._go_callback(vp))
                self.buttons.append(btn)

    def _go_callback(self, vp: ViewpointLike):
        def go(event: Any) -> None:
            if event.client is not None:
                self.move_camera(event.client, vp)

        return go

    def move_camera(self, client: Any, vp: ViewpointLike) -> None:
        """Put `client`'s browser camera where the drone's camera would be."""
        with client.atomic():
            client.camera.fov = self.fov_vertical_rad
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = tuple(np.asarray(vp.position, dtype=float))
            client.camera.look_at = tuple(np.asarray(vp.look_at, dtype=float))
