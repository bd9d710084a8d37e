"""`CrackMapLayer`: the façade crack map (`cracks/map.json`) as a layer of the scene.

The cracks the photos found are drawn as thin dashed lines in one colour (cyan),
unlike the cracks declared in site.toml (tubes coloured by status, under watch): they
are candidates for an engineer to look at, not measures. Scene nodes:
``/overlays/crackmap/lines`` (every polyline, one node) and
``/overlays/crackmap/label`` (the map's summary at the longest crack's top); hidden
until switched on (`set_visible`, the viewer's "Crack map" checkbox).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from overlays.cracks.crackmap import CrackMap
from overlays.scene.element import SceneElement

MAP_RGB = (0, 200, 230)
"""Cyan: no status colour (green / amber / red) is cyan."""


def dashes(points: np.ndarray, *, dash_m: float, gap_m: float) -> np.ndarray:
    """(K, 2, 3) float32 segments of a dashed line along `points` (N, 3)."""
    p = np.asarray(points, float)
    if len(p) < 2:
        return np.zeros((0, 2, 3), np.float32)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    period = dash_m + gap_m
    starts = np.arange(0.0, s[-1], period)
    ends = np.minimum(starts + dash_m, s[-1])
    out = []
    for a, b in zip(starts, ends, strict=True):
        t = np.concatenate([[a], s[(s > a) & (s < b)], [b]])
        q = np.column_stack([np.interp(t, s, p[:, k]) for k in range(3)])
        out.append(np.stack([q[:-1], q[1:]], axis=1))
    return np.concatenate(out).astype(np.float32) if out else np.zeros((0, 2, 3), np.float32)


def map_label(cmap: CrackMap) -> str:
    """ "Crack map · 3 cracks · 7.4 m · from 46 photos"."""
    n = len(cmap.cracks)
    return (
        f"Crack map · {n} crack{'s' if n != 1 else ''} · {cmap.length_m:.1f} m · "
        f"from {len(cmap.photos)} photos"
    )


@dataclass(kw_only=True)
class CrackMapLayer(SceneElement):
    """Every crack of the map, one switchable layer."""

    crack_map: CrackMap
    normal_site: np.ndarray
    """(3,) unit outward normal of the wall (the lines are lifted off it)."""
    lift_m: float = 0.01
    """Distance the lines float in front of the surface, metres."""
    dash_m: float = 0.05
    gap_m: float = 0.025
    visible: bool = False
    """Shown when installed (the viewer starts with the layer off)."""

    @property
    def object_id(self) -> str:
        return "crackmap"

    @property
    def root(self) -> str:
        return "/overlays/crackmap"

    @property
    def label_position(self) -> np.ndarray:
        if not self.crack_map.cracks:
            return np.zeros(3)
        p = self.crack_map.cracks[0].points_site_m
        return p[int(np.argmax(p[:, 2]))] + 0.05 * self.normal_site + np.array([0.0, 0.0, 0.1])

    def segments(self) -> np.ndarray:
        """(K, 2, 3) float32 dashed segments of every crack, lifted off the wall."""
        parts = [
            dashes(c.points_site_m + self.lift_m * self.normal_site, dash_m=self.dash_m,
                   gap_m=self.gap_m)
            for c in self.crack_map.cracks
        ]  # fmt: skip
        return np.concatenate(parts) if parts else np.zeros((0, 2, 3), np.float32)

    def install(self, server: Any) -> None:
        """Add the lines and the label (hidden unless `visible`)."""
        segs = self.segments()
        if len(segs) == 0:
            return
        self.handles["lines"] = server.scene.add_line_segments(
            f"{self.root}/lines", points=segs, colors=MAP_RGB, thickness=3.0,
            thickness_units="screen",
        )  # fmt: skip
        self.label = self.label or map_label(self.crack_map)
        self.add_label(server)
        self.set_visible(self.visible)

    def set_visible(self, visible: bool) -> None:
        self.visible = visible
        super().set_visible(visible)

    def install_switch(self, server: Any) -> Any:
        """A "Crack map" checkbox in the current GUI folder that shows and hides the layer."""
        box = server.gui.add_checkbox(
            "Crack map (from the photos)",
            self.visible,
            hint="Cracks the survey photos show, found automatically (dashed cyan); "
            "not the cracks under watch.",
        )

        @box.on_update
        def _(_: Any) -> None:
            self.set_visible(bool(box.value))

        return box
