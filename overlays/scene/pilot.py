"""`PilotOverlay`: the anomalous areas highlighted, the planned drone viewpoints,
the route with numbered waypoints coloured by their clearance from the model, the
flight time, a button per viewpoint that moves the browser camera to what the
drone's camera would see there, and a download button per flight file.

Scene nodes: ``/overlays/pilot/areas/<id>`` (translucent disc on the wall),
``/overlays/pilot/viewpoints/<n>/frustum`` + ``.../label``,
``/overlays/pilot/route/<flight>/line`` and ``.../wp/<n>``. GUI: a "Drone
viewpoints" folder (flights, warnings, downloads, viewpoints). Viewpoints and flights
come from `overlays.missions` (any objects with the attributes of the protocols
below); this overlay only draws them.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import viser
import viser.transforms as vtf

from overlays.charts import STATUS_RGB
from overlays.scene.geometry import look_at_axes

logger = logging.getLogger(__name__)


# Read-only members (properties), so that the planner's frozen dataclasses match.
class ViewpointLike(Protocol):
    @property
    def position(self) -> Any: ...
    @property
    def look_at(self) -> Any: ...
    @property
    def standoff_m(self) -> float: ...
    @property
    def gsd_mm_per_px(self) -> float: ...
    @property
    def reason(self) -> str: ...


class WaypointLike(Protocol):
    @property
    def position(self) -> Any: ...
    @property
    def clearance_m(self) -> float: ...


class FlightLike(Protocol):
    @property
    def number(self) -> int: ...
    @property
    def duration_s(self) -> float: ...
    @property
    def waypoints(self) -> Sequence[Any]: ...

    @property
    def n_photos(self) -> int: ...

    def path(self) -> np.ndarray: ...


CLEARANCE_RGB = {
    "ok": (40, 160, 70),
    "near": (230, 160, 20),
    "too close": (210, 40, 40),
}
"""Route colours: clear by more than the warning margin, within it, inside the
safety distance."""


def clearance_class(clearance_m: float, safety_m: float, warn_margin_m: float) -> str:
    """ "ok", "near" (within `warn_margin_m` of the safety distance) or "too close"."""
    if clearance_m < safety_m - 1e-3:
        return "too close"
    return "near" if clearance_m < safety_m + warn_margin_m else "ok"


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
    flights: Sequence[FlightLike] = ()
    safety_m: float = 3.0
    """Safety distance from the model, metres."""
    warn_margin_m: float = 1.0
    """Waypoints within this of the safety distance are drawn as a warning."""
    downloads: Mapping[str, bytes] = field(default_factory=dict)
    """{file name: content} offered as download buttons."""
    notes: Sequence[str] = ()
    """What the planner changed, left out or refused."""
    handles: dict[str, Any] = field(default_factory=dict, repr=False)
    buttons: list[Any] = field(default_factory=list, repr=False)
    download_buttons: dict[str, Any] = field(default_factory=dict, repr=False)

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
        for f in self.flights:
            self._install_route(server, f)
        if gui:
            self._install_gui(server)

    def waypoint_classes(self, flight: FlightLike) -> list[str]:
        """Clearance class of each waypoint of `flight` (`clearance_class`)."""
        return [
            clearance_class(float(w.clearance_m), self.safety_m, self.warn_margin_m)
            for w in flight.waypoints
        ]

    def _install_route(self, server: Any, flight: FlightLike) -> None:
        root = f"/overlays/pilot/route/{flight.number}"
        path = np.asarray(flight.path(), dtype=float)
        classes = ["ok", *self.waypoint_classes(flight), "ok"]  # over home, …, over home
        # segment i ends at path point i + 1; take-off and landing are at home
        seg_cls = (
            ["ok"]
            + [
                max(a, b, key=list(CLEARANCE_RGB).index)
                for a, b in zip(classes[:-1], classes[1:], strict=True)
            ]
            + ["ok"]
        )
        points = np.stack([path[:-1], path[1:]], axis=1).astype(np.float32)
        colors = np.array([[CLEARANCE_RGB[c]] * 2 for c in seg_cls], dtype=np.uint8)
        self.handles[f"route/{flight.number}"] = server.scene.add_line_segments(
            f"{root}/line", points=points, colors=colors, thickness=3.0, thickness_units="screen"
        )
        for n, (w, c) in enumerate(zip(flight.waypoints, classes[1:-1], strict=True), start=1):
            self.handles[f"route/{flight.number}/wp/{n}"] = server.scene.add_label(
                f"{root}/wp/{n}",
                f"{n}" if c == "ok" else f"{n} ⚠ {float(w.clearance_m):.1f} m",
                position=tuple(np.asarray(w.position, dtype=float) + [0.0, 0.0, 0.15]),
                anchor="bottom-center",
            )

    def flights_markdown(self) -> str:
        """Flight time, photos and clearance warnings, one line per flight."""
        lines = []
        for f in self.flights:
            classes = self.waypoint_classes(f)
            warn = [i for i, c in enumerate(classes, start=1) if c != "ok"]
            lines.append(
                f"- **Flight {f.number}**: {f.duration_s / 60:.1f} min, {f.n_photos} photos, "
                f"{len(f.waypoints)} waypoints"
                + (f"; ⚠ waypoints {', '.join(map(str, warn))} within "
                   f"{self.safety_m + self.warn_margin_m:g} m of the model" if warn else "")
            )  # fmt: skip
        return "\n".join(lines)

    def _install_gui(self, server: Any) -> None:
        with server.gui.add_folder("Drone viewpoints"):
            if not self.viewpoints:
                server.gui.add_markdown(
                    "\n".join(self.notes) or "Nothing exceeds its limits: no reinspection needed."
                )
                return
            if self.flights:
                server.gui.add_markdown(self.flights_markdown())
            if self.notes:
                server.gui.add_markdown("\n".join(f"- {n}" for n in self.notes))
            for name, data in self.downloads.items():
                b = server.gui.add_button(f"Download {name}", icon=viser.Icon.DOWNLOAD)
                b.on_click(self._download_callback(name, data))
                self.download_buttons[name] = b
            server.gui.add_markdown(
                "Each button shows what the drone's camera would see from that viewpoint."
            )
            for i, vp in enumerate(self.viewpoints, start=1):
                subject = getattr(vp, "subject_id", None)
                shot = getattr(vp, "shot", "")
                title = (
                    f"{subject} ({getattr(vp, 'status', '')})" + (f" {shot}" if shot else "")
                    if subject
                    else vp.reason
                )
                btn = server.gui.add_button(
                    f"V{i}: {title}"[:60],
                    hint=f"{vp.standoff_m:.1f} m stand-off, {vp.gsd_mm_per_px:.2f} mm/px. {vp.reason}",
                    icon=viser.Icon.DRONE,
                )
                btn.on_click(self._go_callback(vp))
                self.buttons.append(btn)

    def _download_callback(self, name: str, data: bytes):
        def download(event: Any) -> None:
            if event.client is not None:
                event.client.send_file_download(name, data)

        return download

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
