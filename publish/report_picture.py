"""The inspection report's picture of the model: `model/mesh.glb` rendered headlessly
(ray casting, `reconstruct.render`) from the viewer's opening camera, with the cracks,
the marker pairs and the sensors drawn over it in the colour of their status.

Frames: the GLB, the cracks' polylines, the marker centres and the sensors are in the
site frame (metres, z up); the camera is OpenCV (x right, y down, z forward).
"""

from __future__ import annotations

import io
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import trimesh
from PIL import Image, ImageDraw

from fortezza.config import SiteConfig
from fortezza.site import SiteFolder
from overlays.charts import STATUS_RGB
from overlays.markers.io import EpochMarkers
from overlays.scene.geometry import look_at_axes
from reconstruct.render import render
from viewer.scene import CameraPose, SiteModel, framing, load_model

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class Picture:
    """The rendered model with its overlays."""

    png: bytes
    camera: CameraPose
    size_px: tuple[int, int]
    """(width, height), after cropping the empty background."""
    drawn: tuple[str, ...]
    """What was drawn over the model: "crack C1", "pair 27-20", "sensor CM1"."""
    textured: bool


def _camera(cam: CameraPose, size_px: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """K (3, 3) and T_cam_site (4, 4) of the viewer's camera on a `size_px` canvas
    (`cam.fov_rad` is the vertical field of view)."""
    w, h = size_px
    f = h / 2 / math.tan(cam.fov_rad / 2)
    K = np.array([[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1.0]])
    R_site_cam = look_at_axes(np.asarray(cam.position), np.asarray(cam.look_at))
    T = np.eye(4)
    T[:3, :3] = R_site_cam.T
    T[:3, 3] = -R_site_cam.T @ np.asarray(cam.position, dtype=float)
    return K, T


def _project(K: np.ndarray, T: np.ndarray, pts_site_m: np.ndarray) -> np.ndarray:
    """(N, 2) pixels of (N, 3) site points; NaN behind the camera."""
    p = np.atleast_2d(np.asarray(pts_site_m, dtype=float)) @ T[:3, :3].T + T[:3, 3]
    uv = p @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = uv[:, :2] / uv[:, 2:3]
    out[p[:, 2] <= 1e-6] = np.nan
    return out


def _texture(model: SiteModel) -> tuple[np.ndarray | None, np.ndarray | None]:
    visual = model.mesh.visual
    if not model.textured or not isinstance(visual, trimesh.visual.TextureVisuals):
        return None, None
    mat = visual.material
    image = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
    if image is None or visual.uv is None:
        return None, None
    return np.asarray(visual.uv, dtype=float), np.asarray(image.convert("RGB"))


def model_picture(
    site: SiteFolder,
    cfg: SiteConfig,
    *,
    markers: EpochMarkers | None,
    statuses: Mapping[tuple[str, str], str],
    size_px: tuple[int, int] = (960, 640),
) -> Picture:
    """Render the model and draw the cracks, pairs (between their markers' centres in
    `markers`, the epoch's marker map) and sensors over it, coloured by `statuses`
    ({(kind, id): status}). Raises `UserError` when the site has no model."""
    model = load_model(site)
    cam = framing(model)
    K, T = _camera(cam, size_px)
    uv, tex = _texture(model)
    mesh = model.mesh
    rgb, _depth = render(
        np.asarray(mesh.vertices), np.asarray(mesh.faces), K, T, size_px,
        uv=uv, texture=tex, background=255,
    )  # fmt: skip
    img = Image.fromarray(rgb)
    draw = ImageDraw.Draw(img)
    drawn: list[str] = []

    def colour(kind: str, oid: str) -> tuple[int, int, int]:
        return STATUS_RGB.get(statuses.get((kind, oid), "unknown"), STATUS_RGB["unknown"])

    def label(xy: np.ndarray, text: str, rgb_: tuple[int, int, int], *, left: bool = False) -> None:
        box = draw.textbbox((0, 0), text)
        x = float(xy[0]) - 10 - (box[2] - box[0]) if left else float(xy[0]) + 8
        y = float(xy[1]) - 6
        box = draw.textbbox((x, y), text)
        draw.rectangle((box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1), fill=(255, 255, 255))
        draw.text((x, y), text, fill=rgb_)

    for c in cfg.cracks:
        if len(c.polyline) < 2:
            continue
        px = _project(K, T, np.asarray(c.polyline))
        if np.isnan(px).any():
            continue
        rgb_ = colour("crack", c.id)
        draw.line([tuple(p) for p in px], fill=rgb_, width=4)
        label(px[np.argmin(px[:, 1])], f"crack {c.id}", rgb_)
        drawn.append(f"crack {c.id}")
    centres = {m.id: m.center_site_m for m in markers.markers} if markers is not None else {}
    for i, p in enumerate(cfg.pairs):
        a, b = p.markers
        if a not in centres or b not in centres:
            continue
        px = _project(K, T, np.stack([centres[a], centres[b]]))
        if np.isnan(px).any():
            continue
        rgb_ = colour("pair", p.id)
        draw.line([tuple(q) for q in px], fill=rgb_, width=3)
        for q in px:
            draw.ellipse((q[0] - 4, q[1] - 4, q[0] + 4, q[1] + 4), outline=rgb_, width=2)
        # left and right in turn: the pairs of one crack sit close together
        label(px[np.argmin(px[:, 0])] if i % 2 else px[np.argmax(px[:, 0])], p.id, rgb_,
              left=bool(i % 2))  # fmt: skip
        drawn.append(f"pair {p.id}")
    for s in cfg.sensors:
        q = _project(K, T, np.asarray(s.position))[0]
        if np.isnan(q).any():
            continue
        rgb_ = colour("sensor", s.id)
        draw.rectangle((q[0] - 5, q[1] - 5, q[0] + 5, q[1] + 5), fill=rgb_, outline=(0, 0, 0))
        label(q, s.id, rgb_)
        drawn.append(f"sensor {s.id}")
    # crop the empty background around the model (a 4 % margin)
    ink = np.flatnonzero(np.asarray(img).min(axis=2).reshape(-1) < 250)
    if ink.size:
        ys, xs = np.divmod(ink, size_px[0])
        m = round(0.04 * max(size_px))
        img = img.crop((
            max(0, xs.min() - m), max(0, ys.min() - m),
            min(size_px[0], xs.max() + m + 1), min(size_px[1], ys.max() + m + 1),
        ))  # fmt: skip
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return Picture(
        png=buf.getvalue(),
        camera=cam,
        size_px=img.size,
        drawn=tuple(drawn),
        textured=uv is not None,
    )
