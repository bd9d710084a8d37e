"""Engineer tools: measure (two clicks on the model → distance in mm), section plane
(cut the model to look into a crack), light direction (raking light reads relief).

Scene nodes: ``/tools/measure/*``, ``/tools/section/outline``, ``/lights/sun``.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

from viewer.scene import SiteModel, SurfaceQuery
from viewer.section import clip_mesh, section_outline

logger = logging.getLogger(__name__)


@dataclass(kw_only=True)
class MeasureTool:
    """Click two points on the model; the straight distance between them in mm."""

    surface: SurfaceQuery
    points: list[np.ndarray] = field(default_factory=list)
    distance_mm: float | None = None
    _server: Any = None
    _enabled: Any = None
    _result: Any = None

    def install(self, server: viser.ViserServer | viser.ClientHandle) -> None:
        self._server = server
        with server.gui.add_folder("Measure", expand_by_default=False):
            self._enabled = server.gui.add_checkbox(
                "Measure on click", False, hint="Click two points on the model."
            )
            self._result = server.gui.add_markdown("Tick the box, then click two points.")
            clear = server.gui.add_button("Clear measure", icon=viser.Icon.ERASER)
        clear.on_click(lambda _: self.clear())

        @server.scene.on_click()
        def _(event: Any) -> None:
            if not self._enabled.value:
                return
            p = self.surface.cast(np.asarray(event.ray_origin), np.asarray(event.ray_direction))
            if p is None:
                self._result.content = "That click missed the model: click on the wall."
                return
            self.add_point(p)

    @property
    def enabled(self) -> bool:
        return bool(self._enabled and self._enabled.value)

    @enabled.setter
    def enabled(self, value: bool) -> None:
        self._enabled.value = value

    def add_point(self, p_site_m: np.ndarray) -> None:
        """Add a picked point (site frame, metres); the second one gives the distance."""
        if len(self.points) >= 2:
            self.clear()
        self.points.append(np.asarray(p_site_m, dtype=float))
        s = self._server
        with s.atomic():
            s.scene.add_icosphere(
                f"/tools/measure/p{len(self.points)}",
                radius=0.012,
                color=(255, 200, 0),
                position=tuple(self.points[-1]),
            )
            if len(self.points) == 2:
                a, b = self.points
                self.distance_mm = float(np.linalg.norm(b - a) * 1000)
                s.scene.add_line_segments(
                    "/tools/measure/line",
                    np.stack([a, b])[None].astype(np.float32),
                    colors=(255, 200, 0),
                    thickness=3.0,
                    thickness_units="screen",
                )
                s.scene.add_label(
                    "/tools/measure/label",
                    f"{self.distance_mm:.1f} mm",
                    position=tuple((a + b) / 2),
                    anchor="bottom-center",
                )
                self._result.content = (
                    f"**{self.distance_mm:.1f} mm** "
                    f"(Δx {1000 * (b - a)[0]:+.1f}, Δy {1000 * (b - a)[1]:+.1f}, "
                    f"Δz {1000 * (b - a)[2]:+.1f} mm)"
                )
            else:
                self._result.content = "First point set: click the second."

    def clear(self) -> None:
        self.points.clear()
        self.distance_mm = None
        for name in ("p1", "p2", "line", "label"):
            self._server.scene.remove_by_name(f"/tools/measure/{name}")
        if self._result is not None:
            self._result.content = "Tick the box, then click two points."


_AXES = {"across x (east)": 0, "across y (north)": 1, "horizontal (z)": 2}


@dataclass(kw_only=True)
class SectionTool:
    """A section plane perpendicular to a site axis, moved by a slider."""

    model: SiteModel
    origin: np.ndarray | None = None
    normal: np.ndarray | None = None
    n_outline_segments: int = 0
    _server: Any = None
    _gui: dict[str, Any] = field(default_factory=dict)
    _pending: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def install(self, server: viser.ViserServer | viser.ClientHandle) -> None:
        self._server = server
        lo, hi = self.model.bounds_site_m
        g = self._gui
        with server.gui.add_folder("Section plane", expand_by_default=False):
            g["on"] = server.gui.add_checkbox("Cut the model", False)
            g["axis"] = server.gui.add_dropdown(
                "Plane", tuple(_AXES), initial_value="horizontal (z)"
            )
            g["offset"] = server.gui.add_slider(
                "Position (m)",
                min=0.0,
                max=float(max(hi - lo)),
                step=0.01,
                initial_value=float((hi - lo)[2] / 2),
            )
            g["flip"] = server.gui.add_checkbox("Keep the other side", False)
        for h in g.values():
            h.on_update(lambda _: self.request())

    def request(self) -> None:
        """Recompute on a worker thread; slider drags coalesce into the latest state."""
        self._pending.set()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        if not self._lock.acquire(blocking=False):
            return  # the running worker picks the latest state up
        try:
            while self._pending.is_set():
                self._pending.clear()
                g = self._gui
                axis = _AXES[g["axis"].value]
                self.apply(
                    enabled=g["on"].value,
                    axis=axis,
                    offset_m=g["offset"].value,
                    flip=g["flip"].value,
                )
        finally:
            self._lock.release()

    def apply(self, *, enabled: bool, axis: int, offset_m: float, flip: bool) -> None:
        """Cut (or restore) the model: plane ⟂ site `axis` at `offset_m` from the
        model's minimum along it; the kept side is +axis unless `flip`."""
        s = self._server
        own = isinstance(s, viser.ClientHandle)  # one browser's tool: its own mesh variant
        if not enabled:
            self.origin = self.normal = None
            with s.atomic():
                s.scene.remove_by_name("/tools/section/outline")
                if own:  # the shared mesh shows again
                    s.scene.remove_by_name("/site/mesh")
                else:
                    s.scene.add_glb("/site/mesh", self.model.glb)
            return
        lo = self.model.bounds_site_m[0]
        origin = self.model.centre_site_m.copy()
        origin[axis] = lo[axis] + offset_m
        normal = np.zeros(3)
        normal[axis] = -1.0 if flip else 1.0
        cut = clip_mesh(self.model.mesh, origin, normal)
        outline = section_outline(self.model.mesh, origin, normal)
        self.origin, self.normal = origin, normal
        self.n_outline_segments = len(outline)
        with s.atomic():
            if cut is None:  # all cut away; an empty node, so a shared mesh does not show
                s.scene.add_frame("/site/mesh", show_axes=False)
            else:
                s.scene.add_mesh_trimesh("/site/mesh", cut)
            if len(outline):
                s.scene.add_line_segments(
                    "/tools/section/outline",
                    outline.astype(np.float32),
                    colors=(230, 20, 20),
                    thickness=3.0,
                    thickness_units="screen",
                )
            else:
                s.scene.remove_by_name("/tools/section/outline")


def sun_position(azimuth_deg: float, elevation_deg: float, *, far_m: float = 1000.0):
    """Directional light position: three.js lights shine from their position to the
    world origin, so far away in the wanted direction (azimuth from east, towards
    north) gives that direction anywhere in the site."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    return (
        far_m * math.cos(el) * math.cos(az),
        far_m * math.cos(el) * math.sin(az),
        far_m * math.sin(el),
    )


@dataclass(kw_only=True)
class LightTool:
    """Direction and strength of a directional light ("sun")."""

    azimuth_deg: float = 240.0
    elevation_deg: float = 35.0
    intensity: float = 2.0
    ambient: float = 0.8
    """Ambient ("sky") light, so that faces turned away from the sun stay readable."""
    _light: Any = None
    _gui: dict[str, Any] = field(default_factory=dict)

    def install(self, server: viser.ViserServer) -> None:
        """The lights (every mode): a sun and an even sky.

        No environment map and no shadows: on a browser without a GPU (software
        WebGL) the environment map's pre-filtering and the shadow pass cost 5-20 s
        before the first frame (docs/bench/viewer.md), and on this diffuse masonry
        (roughness 1, not metallic) they change the picture by almost nothing.
        """
        server.scene.configure_default_lights(enabled=False)
        server.scene.configure_environment_map(None)
        server.scene.add_light_ambient("/lights/ambient", intensity=self.ambient)
        self._light = server.scene.add_light_directional(
            "/lights/sun",
            intensity=self.intensity,
            position=sun_position(self.azimuth_deg, self.elevation_deg),
        )

    def install_gui(self, server: viser.ViserServer | viser.ClientHandle) -> None:
        """Sliders for the sun's direction and strength (engineer mode). On a tool not
        installed (one browser's own), the sun is that browser's alone: a
        client-scoped ``/lights/sun`` that shadows the shared one."""
        if self._light is None:
            self._light = server.scene.add_light_directional(
                "/lights/sun",
                intensity=self.intensity,
                position=sun_position(self.azimuth_deg, self.elevation_deg),
            )
        g = self._gui
        with server.gui.add_folder("Light", expand_by_default=False):
            g["az"] = server.gui.add_slider(
                "Azimuth (°)", min=0, max=360, step=5, initial_value=self.azimuth_deg
            )
            g["el"] = server.gui.add_slider(
                "Elevation (°)", min=2, max=90, step=1, initial_value=self.elevation_deg
            )
            g["i"] = server.gui.add_slider(
                "Intensity", min=0.0, max=5.0, step=0.1, initial_value=self.intensity
            )
            raking = server.gui.add_button("Raking light", hint="Low sun to read the relief")
        for h in g.values():
            h.on_update(lambda _: self.set(g["az"].value, g["el"].value, g["i"].value))

        @raking.on_click
        def _(_: Any) -> None:
            g["el"].value = 8.0

    def set(self, azimuth_deg: float, elevation_deg: float, intensity: float) -> None:
        self.azimuth_deg, self.elevation_deg, self.intensity = (
            azimuth_deg,
            elevation_deg,
            intensity,
        )
        self._light.position = sun_position(azimuth_deg, elevation_deg)
        self._light.intensity = intensity
