"""`MarkerPairOverlay`: the two markers of a pair as coordinate frames, the link
between them and its current distance (engineer mode).

Scene nodes: ``/overlays/pairs/<id>/ref``, ``.../moving`` (frames, marker frame:
x along the top edge, y up, z out of the wall), ``.../link`` (clickable tube) and
``.../label``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import viser.transforms as vtf

from overlays.charts import STATUS_RGB
from overlays.scene.element import SceneElement
from overlays.scene.geometry import tube_mesh


def pair_label(pair_id: str, *, distance_mm: float | None, sigma_mm: float | None) -> str:
    """ "27-20 · 512.34 ± 0.80 mm"."""
    if distance_mm is None:
        return pair_id
    sigma = f" ± {sigma_mm:.2f}" if sigma_mm is not None else ""
    return f"{pair_id} · {distance_mm:.2f}{sigma} mm"


def _wxyz(T: np.ndarray) -> tuple[float, ...]:
    R = np.asarray(T, dtype=float)[:3, :3]
    # Re-orthonormalise: a fitted pose may carry rounding noise.
    u, _, vt = np.linalg.svd(R)
    R = u @ vt
    if np.linalg.det(R) < 0:
        R = u @ np.diag([1.0, 1.0, -1.0]) @ vt
    return tuple(vtf.SO3.from_matrix(R).wxyz)


@dataclass(kw_only=True)
class MarkerPairOverlay(SceneElement):
    """A pair of markers glued across a crack."""

    pair_id: str
    T_site_ref: np.ndarray
    """(4, 4) pose of the reference marker, site frame."""
    T_site_moving: np.ndarray
    """(4, 4) pose of the moving marker, site frame."""
    marker_size_m: float = 0.1
    status: str = "unknown"
    label_anchor: str = "top-center"

    @property
    def object_id(self) -> str:
        return self.pair_id

    @property
    def root(self) -> str:
        return f"/overlays/pairs/{self.pair_id}"

    @property
    def label_position(self) -> np.ndarray:
        """Just below the middle of the link."""
        mid = (self.T_site_ref[:3, 3] + self.T_site_moving[:3, 3]) / 2
        return mid - np.array([0.0, 0.0, 0.04])

    def _link(self) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.T_site_ref[:3, 3], self.T_site_moving[:3, 3]
        n = self.T_site_ref[:3, 2]
        lift = 0.01 * n / max(float(np.linalg.norm(n)), 1e-9)
        return tube_mesh(np.stack([a + lift, b + lift]), radius_m=0.004 + self.marker_size_m / 40)

    def install(self, server: Any) -> None:
        axes = self.marker_size_m * 0.8
        for role, T in (("ref", self.T_site_ref), ("moving", self.T_site_moving)):
            self.handles[role] = server.scene.add_frame(
                f"{self.root}/{role}",
                wxyz=_wxyz(T),
                position=tuple(np.asarray(T)[:3, 3]),
                axes_length=axes,
                axes_radius=axes / 25,
            )
        verts, faces = self._link()
        link = server.scene.add_mesh_simple(
            f"{self.root}/link",
            verts,
            faces,
            color=STATUS_RGB.get(self.status, STATUS_RGB["unknown"]),
            cast_shadow=False,
            receive_shadow=False,
        )
        self.bind_click(link)
        self.handles["link"] = link
        self.add_label(server)

    def update(
        self,
        *,
        status: str,
        label: str,
        T_site_ref: np.ndarray | None = None,
        T_site_moving: np.ndarray | None = None,
    ) -> None:
        """Show another epoch: colour, label and (when given) the markers' poses."""
        self.status = status
        self.set_label(label)
        if T_site_ref is not None:
            self.T_site_ref = T_site_ref
        if T_site_moving is not None:
            self.T_site_moving = T_site_moving
        if not self.handles:
            return
        for role, T in (("ref", self.T_site_ref), ("moving", self.T_site_moving)):
            self.handles[role].wxyz = _wxyz(T)
            self.handles[role].position = tuple(np.asarray(T)[:3, 3])
        verts, _ = self._link()
        self.handles["link"].vertices = verts
        self.handles["link"].color = STATUS_RGB.get(status, STATUS_RGB["unknown"])
