"""Label layout: keep the overlays' labels from covering each other in the opening view.

viser draws labels at a constant size on screen, in the order they come, with no
collision handling: on a wall framed whole, a crackmeter beside a crack and a
marker pair below it put three labels on the same few pixels. `layout_labels`
projects every label's box with the opening camera and moves the ones that would
overlap, the least it can (up or down first, then sideways), in priority order
(cracks, then marker pairs, then sensors); a moved label gets a leader line to what
it names. Zooming in only spreads the anchors further apart on screen, so the
opening (widest) view is the one to lay out for.

Frames: positions in the site frame (metres); screen boxes in pixels of the
assumed viewport, x to the right, y down.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from overlays.scene.geometry import look_at_axes
from viewer.scene import CameraPose

Anchor = Literal["bottom-center", "top-center", "center-center"]


@dataclass(frozen=True, kw_only=True)
class Callout:
    """A label to place: what it says and where it hangs."""

    key: str
    """Anything unique (the overlay's scene path)."""
    position_site_m: np.ndarray
    """(3,) where the label would sit without layout, site frame."""
    text: str
    anchor: Anchor = "bottom-center"
    """Which point of the label's box is at its position (viser's `anchor`)."""


@dataclass(frozen=True, kw_only=True)
class LabelStyle:
    """Size of viser's screen-space labels, measured on its client (13 px font)."""

    char_px: float = 7.0
    """Mean advance of one character, px (a little over the measured 6.7)."""
    height_px: float = 18.0
    """Box height with its padding, px."""
    pad_px: float = 10.0
    """Horizontal padding of the box, both sides together, px."""
    gap_px: float = 3.0
    """Free space kept between two boxes, px."""
    viewport_px: tuple[int, int] = (1000, 700)
    """Canvas (width, height) the layout assumes: a laptop browser with the side
    panel open. On a larger canvas the labels only get further apart."""


def project_px(
    cam: CameraPose, p_site_m: np.ndarray, style: LabelStyle
) -> tuple[np.ndarray, float]:
    """(pixel (2,), depth m) of a site point in the assumed viewport of `cam`; a
    depth ≤ 0 means behind the camera (the pixel is then NaN)."""
    R_site_cam = look_at_axes(np.asarray(cam.position), np.asarray(cam.look_at))
    q = R_site_cam.T @ (np.asarray(p_site_m, dtype=float) - np.asarray(cam.position, dtype=float))
    W, H = style.viewport_px
    focal_px = H / 2 / math.tan(cam.fov_rad / 2)
    if q[2] <= 1e-6:
        return np.array([math.nan, math.nan]), float(q[2])
    return np.array([W / 2 + focal_px * q[0] / q[2], H / 2 + focal_px * q[1] / q[2]]), float(q[2])


def _box(centre_px: np.ndarray, c: Callout, style: LabelStyle) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) of a label's box on screen."""
    w = len(c.text) * style.char_px + style.pad_px
    h = style.height_px
    x, y = float(centre_px[0]), float(centre_px[1])
    y0 = {"bottom-center": y - h, "top-center": y, "center-center": y - h / 2}[c.anchor]
    return (x - w / 2, y0, x + w / 2, y0 + h)


def _overlap(a: tuple[float, ...], b: tuple[float, ...], gap: float) -> bool:
    return a[0] < b[2] + gap and b[0] < a[2] + gap and a[1] < b[3] + gap and b[1] < a[3] + gap


def layout_labels(
    callouts: Sequence[Callout], camera: CameraPose, *, style: LabelStyle | None = None
) -> dict[str, np.ndarray]:
    """New positions (site frame) for the callouts that must move, by key.

    Callouts earlier in the sequence keep their place first. Each is tried where it
    is, then shifted by whole label heights up or down and by half its width
    sideways, nearest first, until its box is clear of those already placed; the
    shift is made in the plane through its position facing the camera, so it stays
    at its own depth. Callouts behind the camera are left alone.
    """
    style = style or LabelStyle()
    R_site_cam = look_at_axes(np.asarray(camera.position), np.asarray(camera.look_at))
    right, down = R_site_cam[:, 0], R_site_cam[:, 1]
    focal_px = style.viewport_px[1] / 2 / math.tan(camera.fov_rad / 2)
    step_y = style.height_px + style.gap_px
    placed: list[tuple[float, float, float, float]] = []
    moved: dict[str, np.ndarray] = {}
    for c in callouts:
        p = np.asarray(c.position_site_m, dtype=float)
        px, depth = project_px(camera, p, style)
        if depth <= 1e-6:
            continue
        half_w = (len(c.text) * style.char_px + style.pad_px) / 2
        candidates = sorted(
            {
                (sx * half_w, sy * k * step_y)
                for k in range(13)
                for sx in (0, -1, 1)
                for sy in (-1, 1)
            },
            key=lambda d: (math.hypot(1.5 * d[0], d[1]), d[1], d[0]),  # up/down first
        )
        for dx, dy in candidates:
            box = _box(px + (dx, dy), c, style)
            if not any(_overlap(box, b, style.gap_px) for b in placed):
                break
        else:  # nowhere free nearby: leave it where it was
            dx, dy, box = 0.0, 0.0, _box(px, c, style)
        placed.append(box)
        if dx or dy:
            m_per_px = depth / focal_px
            moved[c.key] = p + m_per_px * (dx * right + dy * down)
    return moved
