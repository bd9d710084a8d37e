"""A small, fully known site folder for the viewer tests (and the viewer bench when
the sample site is not built): a textured wall with a through crack watched by two
marker pairs, a hairline crack with close-up widths, two sensors and a tour.

Everything is written with the documented schemas (docs/site-folder.md), so the
viewer reads it exactly as it reads a processed site.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from fortezza.site import SiteFolder
from overlays.cracks.io import CrackMeasurement, WidthSample, write_record
from overlays.markers.io import EpochMarkers, MarkerEntry, PairEntry, write_epoch

WALL_X_M = (-3.0, 3.0)
WALL_Y_M = (-0.4, 0.4)
WALL_Z_M = (0.0, 4.0)
EPOCHS = ("2026-01-15", "2026-04-15", "2026-07-15")
#: Change of opening (mm) per epoch of each pair: 27-20 ends on watch, 11-12 in alert.
OPENING_MM = {"27-20": (0.0, 0.3, 0.7), "11-12": (0.0, 0.2, 1.2)}
#: Max width (mm) of the hairline crack C2 per epoch (limit 0.3 → watch at the end).
WIDTH_MM = (0.12, 0.18, 0.26)
MARKERS = {27: (-0.25, 2.0), 20: (0.25, 2.0), 11: (-0.25, 1.0), 12: (0.25, 1.0)}
PAIRS = {"27-20": (27, 20), "11-12": (11, 12)}

SITE_TOML = """\
[site]
name = "Test bastion"
description = "A wall of the test fortress, cracked in the middle."
reference_epoch = "2026-01-15"

[[cameras]]
id = "canon"
width = 5184
height = 3456
sensor_width_mm = 22.3
sensor_height_mm = 14.9
focal_length_mm = 24.0

[markers]
dictionary = "DICT_4X4_50"
{markers}

[[pairs]]
id = "27-20"
markers = [27, 20]
crack = "C1"

[[pairs]]
id = "11-12"
markers = [11, 12]
crack = "C1"

[[cracks]]
id = "C1"
name = "Main crack"
kind = "through"
polyline = [[0.0, -0.4, 0.3], [0.05, -0.4, 1.5], [-0.03, -0.4, 2.5], [0.0, -0.4, 3.6]]

[[cracks]]
id = "C2"
name = "Hairline crack"
kind = "hairline"
polyline = [[1.8, -0.4, 1.0], [1.9, -0.4, 1.6]]
width_limit_mm = 0.3

[[sensors]]
id = "TH1"
kind = "temperature_humidity"
position = [-2.0, -0.45, 2.5]
csv = "sensors/TH1.csv"

[[sensors]]
id = "CM1"
kind = "crackmeter"
position = [0.0, -0.45, 0.8]
csv = "sensors/CM1.csv"
crack = "C1"

[[tour]]
title = "The bastion"
text = "The whole wall, seen from the moat."
position = [0.0, -12.0, 3.0]
look_at = [0.0, 0.0, 2.0]

[[tour]]
title = "The main crack"
text = "The crack runs from the foot of the wall to its top."
position = [0.5, -3.0, 2.0]
look_at = [0.0, -0.4, 2.0]
"""


def brick_texture(size_px: int = 512, seed: int = 0) -> Image.Image:
    """A brick-like RGB image (mortar lines, varied bricks) so that texturing shows."""
    rng = np.random.default_rng(seed)
    img = np.zeros((size_px, size_px, 3), np.uint8)
    img[:] = (205, 195, 180)
    bh, bw = size_px // 16, size_px // 8
    for r in range(16):
        off = (bw // 2) * (r % 2)
        for c in range(-1, 9):
            x0, y0 = c * bw + off, r * bh
            tone = rng.integers(-30, 30)
            col = np.clip(np.array([170, 95, 70]) + tone, 0, 255)
            img[y0 + 2 : y0 + bh - 2, max(x0 + 2, 0) : max(min(x0 + bw - 2, size_px), 0)] = col
    noise = rng.integers(-12, 12, img.shape)
    return Image.fromarray(np.clip(img.astype(int) + noise, 0, 255).astype(np.uint8))


def wall_mesh(*, subdivisions: int = 3, textured: bool = True) -> trimesh.Trimesh:
    """The wall as a box, UV-mapped by planar projection on its front (x, z)."""
    ext = [WALL_X_M[1] - WALL_X_M[0], WALL_Y_M[1] - WALL_Y_M[0], WALL_Z_M[1] - WALL_Z_M[0]]
    m = trimesh.creation.box(extents=ext)
    m.apply_translation([0.0, 0.0, ext[2] / 2])
    for _ in range(subdivisions):
        m = m.subdivide()
    if textured:
        v = m.vertices
        uv = np.stack([(v[:, 0] - WALL_X_M[0]) / ext[0], (v[:, 2] - WALL_Z_M[0]) / ext[2]], axis=1)
        m.visual = trimesh.visual.TextureVisuals(uv=uv, image=brick_texture())
    return m


def _T_marker(x: float, z: float, dx_mm: float = 0.0) -> list[list[float]]:
    """Marker on the front face (normal -y): x_m = +x, y_m = +z, z_m = -y."""
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = (1, 0, 0), (0, 0, 1), (0, -1, 0)
    T[:3, 3] = (x + dx_mm / 1000, WALL_Y_M[0], z)
    return T.tolist()


def marker_map(epoch_index: int) -> EpochMarkers:
    epoch = EPOCHS[epoch_index]
    moving = {20: OPENING_MM["27-20"][epoch_index], 12: OPENING_MM["11-12"][epoch_index]}
    markers = tuple(
        MarkerEntry.from_pose(
            id=mid,
            size_m=0.1,
            T_site_marker=np.asarray(_T_marker(x, z, moving.get(mid, 0.0))),
            center_cov_mm2=np.eye(3) * 0.04,
            n_images=6,
            reproj_px=0.3,
        )
        for mid, (x, z) in MARKERS.items()
    )
    pairs = []
    for pid, (ref, mov) in PAIRS.items():
        opening = OPENING_MM[pid][epoch_index]
        pairs.append(
            PairEntry(
                id=pid,
                crack="C1",
                markers=(ref, mov),
                distance_mm=500.0 + opening,
                # σ as the markers step reports them (tens of µm): the store judges the
                # limits with σ, so 11-12's 1.2 mm is beyond 1.0 mm at its confidence
                distance_sigma_mm=0.03,
                delta_distance_mm=opening,
                delta_distance_sigma_mm=None,
                opening_mm=opening,
                sliding_mm=0.02 * epoch_index,
                out_of_plane_mm=-0.01 * epoch_index,
                displacement_sigma_mm=(0.03, 0.03, 0.05),
                rotation_deg=(0.0, 0.0, 0.01 * epoch_index),
                rotation_sigma_deg=(0.02, 0.02, 0.02),
            )
        )
    return EpochMarkers(
        epoch=epoch,
        status="ok",
        reason="",
        n_images=8,
        n_images_used=8,
        markers=markers,
        pairs=tuple(pairs),
    )


def _write_sensors(root: Path) -> None:
    (root / "sensors").mkdir(parents=True, exist_ok=True)
    t0 = dt.datetime(2026, 1, 15, tzinfo=dt.UTC)
    th = ["time,temperature [°C],humidity [%]"]
    cm = ["time,opening [mm]"]
    for h in range(0, 24 * 200, 24):
        t = (t0 + dt.timedelta(hours=h)).isoformat()
        temp = 10 + 8 * np.sin(2 * np.pi * h / (24 * 365)) + 3 * np.sin(2 * np.pi * h / 24)
        th.append(f"{t},{temp:.2f},{60 + 10 * np.cos(h / 50):.1f}")
        cm.append(f"{t},{2.0 + 0.004 * h / 24:.3f}")
    (root / "sensors" / "TH1.csv").write_text("\n".join(th) + "\n", encoding="utf-8")
    (root / "sensors" / "CM1.csv").write_text("\n".join(cm) + "\n", encoding="utf-8")


def build_site(
    root: Path,
    *,
    model: bool = True,
    textured: bool = True,
    monitoring: bool = True,
    subdivisions: int = 3,
) -> SiteFolder:
    """Write the test site under `root` (an empty or absent folder)."""
    root.mkdir(parents=True, exist_ok=True)
    markers = "\n".join(
        f"[[markers.list]]\nid = {mid}\nsize_m = 0.1\nstable = {'true' if mid in (27, 11) else 'false'}\n"
        for mid in MARKERS
    )
    (root / "site.toml").write_text(SITE_TOML.format(markers=markers), encoding="utf-8")
    for e in EPOCHS:
        (root / "photos" / e).mkdir(parents=True, exist_ok=True)
    if model:
        (root / "model").mkdir(exist_ok=True)
        glb = wall_mesh(subdivisions=subdivisions, textured=textured).export(file_type="glb")
        (root / "model" / "mesh.glb").write_bytes(glb)
    if monitoring:
        (root / "markers").mkdir(exist_ok=True)
        for i, e in enumerate(EPOCHS):
            write_epoch(SiteFolder(root), marker_map(i))
            d = root / "cracks" / e
            d.mkdir(parents=True, exist_ok=True)
            w = WIDTH_MM[i]
            profile = tuple(
                WidthSample(
                    s_mm=s, width_mm=w * (0.6 + 0.4 * s / 20), sigma_mm=0.02, x_px=0, y_px=0
                )
                for s in range(0, 21, 5)
            )
            rec = CrackMeasurement(
                photo=f"closeups/{e}/c2.jpg",
                epoch=e,
                crack="C2",
                status="ok",
                reason="",
                gsd_mm_per_px=0.03,
                width_profile=profile,
                max_width_mm=w,
                max_sigma_mm=0.02,
                max_at_px=(10, 10),
                mean_width_mm=float(np.mean([p.width_mm for p in profile])),
                exceeds_limit=w > 0.3,
                limit_mm=None,
                overlay=f"cracks/{e}/c2.png",
            )
            write_record(d / "c2.json", rec)
        _write_sensors(root)
    return SiteFolder(root)
