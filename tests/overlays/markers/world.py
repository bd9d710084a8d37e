"""An independent test world for the markers step: three pairs of planar markers
across one crack, photographed epoch after epoch, rendered exactly.

Not the sample site's renderer nor its tone curve: each marker is drawn by exact
area sampling (ss×ss sub-samples per pixel through the exact homography of the
marker plane), blurred by a chosen point-spread function in linear light, given
sensor noise, then written through a chosen camera response and JPEG quality.
The moving block (markers 20, 23, 4) opens, slides and turns by known amounts per
epoch, so every measure of the step has an exact truth.

The study's geometry: two 0.1 m pairs and one 0.2 m pair, 6 photos each from 3,
6.5 and 9 m over ±30° of yaw, the Canon EOS M (5184×3456, 22.3 mm sensor) at
24 mm, or the same at half resolution.

`make_world(root, Variant(...))` writes a site folder (site.toml, photos/<epoch>/)
and returns the truth; `evaluate(world, per_photo_pnp)` compares the step's output
(markers/<epoch>.json) with it. Used by tests/overlays/markers/test_world.py
(small cases) and bench/markers.py (every combination).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from fortezza.config import Camera, Crack, Marker, Markers, Pair, Site, SiteConfig, save_config
from fortezza.site import SiteFolder
from reconstruct.detect import aruco_dictionary

SENSOR_W_MM, FOCAL_MM = 22.3, 24.0
FULL = (5184, 3456)
R_WALL = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
"""Marker axes in the site frame (x right, y into the wall, z up): the markers face −y."""
MARKERS: dict[int, tuple[float, float, float]] = {
    27: (0.0, 1.5, 0.1),
    20: (0.33, 1.52, 0.1),
    38: (0.2, 2.2, 0.1),
    23: (0.5, 2.15, 0.1),
    3: (-0.1, 1.0, 0.2),
    4: (0.4, 0.95, 0.2),
}
"""id → (x, z, size): wall position of the centre, metres, and side, metres."""
STABLE = (27, 38, 3)
MOVING = (20, 23, 4)
PAIRS = ((27, 20), (38, 23), (3, 4))
CRACK = ((0.12, 0.0, 0.6), (0.35, 0.0, 2.6))
EPOCHS = ("2026-01-10", "2026-03-10", "2026-05-10", "2026-07-10")
MOTION: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((0.0003, 0.0, 0.0001), (0.0, 0.0, 0.0)),
    ((0.0008, -0.0002, -0.0002), (0.05, 0.03, 0.0)),
    ((0.0015, 0.0003, 0.0004), (0.0, -0.05, 0.08)),
)
"""Per epoch, the moving block's translation (site frame, m) and rotation (about
site x, y = wall normal, z; degrees) about its centroid."""
DISTANCES_M = (3.0, 6.5, 9.0)


def _srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def _filmic(x: np.ndarray) -> np.ndarray:
    """An S-curve on sRGB (deep shadows, rolled-off highlights, steep mid-tones)."""
    return np.tanh(2.2 * _srgb(x) - 1.1) / np.tanh(1.1) / 2 + 0.5


def _contrast(x: np.ndarray, c: float = 0.15) -> np.ndarray:
    s = _srgb(x)
    return s + c * s * (1 - s) * (2 * s - 1)


RESPONSES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "linear": lambda x: np.clip(x, 0, 1),
    "srgb": _srgb,
    "gamma 1.8": lambda x: np.clip(x, 0, 1) ** (1 / 1.8),
    "gamma 2.6": lambda x: np.clip(x, 0, 1) ** (1 / 2.6),
    "filmic": _filmic,
    "srgb+contrast": _contrast,
}
"""Camera responses: linear light (0–1) → encoded value (0–1)."""

Psf = Literal["gauss", "soft", "defocus"]


@dataclass(frozen=True, kw_only=True)
class Variant:
    """One rendering of the world."""

    response: str = "srgb"
    """Key of RESPONSES."""
    scale: float = 1.0
    """Image size relative to the study camera's 5184×3456."""
    psf: Psf = "gauss"
    """"gauss": Gaussian σ 0.5–0.8 px; "soft": 1.1–1.5 px; "defocus": a disc of
    radius 1.6 px then Gaussian 0.4 px."""
    noise: float = 0.006
    """Sensor noise σ at mid-grey, linear light (plus shot noise ∝ √I)."""
    jpeg: int | None = 92
    """JPEG quality, None for PNG."""
    heights: tuple[float, float] = (1.4, 1.8)
    """Range of the camera heights, m (the markers' centres are at 0.95–2.2 m): the
    default is hand-held at eye level; a wider range (crouching to a step-ladder)
    views the markers from above and below, which is what constrains their tilt
    about the horizontal axis."""
    seed: int = 0
    photos_per_distance: int = 6
    epochs: int = 4
    supersample: int = 4

    @property
    def name(self) -> str:
        q = f"q{self.jpeg}" if self.jpeg else "png"
        h = (
            ""
            if self.heights == (1.4, 1.8)
            else f", heights {self.heights[0]:g}–{self.heights[1]:g} m"
        )
        return f"{self.response}, {self.scale:g}×, {self.psf}, noise {self.noise:g}, {q}{h}"


@dataclass
class World:
    site: SiteFolder
    variant: Variant
    truth: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)
    """epoch → marker id → T_site_marker (4×4)."""
    photos: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    """epoch → photo name → T_cam_site."""


def _rot(deg: tuple[float, float, float]) -> np.ndarray:
    return cv2.Rodrigues(np.radians(np.asarray(deg, float)))[0]


def marker_poses(epoch_index: int) -> dict[int, np.ndarray]:
    """T_site_marker of every marker at one epoch."""
    t, r = MOTION[epoch_index]
    pivot = np.mean([[MARKERS[m][0], 0.0, MARKERS[m][1]] for m in MOVING], axis=0)
    R = _rot(r)
    out = {}
    for mid, (x, z, _) in MARKERS.items():
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R_WALL, (x, 0.0, z)
        if mid in MOVING:
            T[:3, :3] = R @ R_WALL
            T[:3, 3] = pivot + R @ (T[:3, 3] - pivot) + np.asarray(t)
        out[mid] = T
    return out


def camera_matrix(scale: float) -> tuple[np.ndarray, int, int]:
    W, H = round(FULL[0] * scale), round(FULL[1] * scale)
    f = FOCAL_MM / SENSOR_W_MM * W
    return np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]]), W, H


def camera_poses(
    rng: np.random.Generator, per_distance: int, heights: tuple[float, float] = (1.4, 1.8)
) -> list[tuple[str, np.ndarray]]:
    out = []
    for dist in DISTANCES_M:
        for k in range(per_distance):
            yaw = np.radians(np.linspace(-30, 30, per_distance)[k] + rng.uniform(-3, 3))
            tgt = np.array([0.15, 0, 1.6]) + rng.normal(0, 0.05, 3)
            C = np.array([tgt[0] + dist * np.sin(yaw), -dist * np.cos(yaw), rng.uniform(*heights)])
            z = (tgt - C) / np.linalg.norm(tgt - C)
            x = np.cross(z, [0, 0, 1.0])
            x /= np.linalg.norm(x)
            R = np.array([x, np.cross(z, x), z])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, -R @ C
            out.append((f"d{dist:g}m_{k}.jpg", T))
    return out


def _psf_kernel(psf: Psf, rng: np.random.Generator) -> np.ndarray:
    if psf == "defocus":
        r, n = 1.6, 9
        g = (np.arange(8 * n) + 0.5) / 8 - n / 2
        disc = ((g[:, None] ** 2 + g[None, :] ** 2) <= r * r).astype(float)
        k = disc.reshape(n, 8, n, 8).mean(axis=(1, 3))
        k = cv2.GaussianBlur(k, (0, 0), 0.4)
        return k / k.sum()
    s = rng.uniform(0.5, 0.8) if psf == "gauss" else rng.uniform(1.1, 1.5)
    n = int(np.ceil(4 * s)) * 2 + 1
    g = cv2.getGaussianKernel(n, s)
    return g @ g.T


def render(
    K: np.ndarray,
    size: tuple[int, int],
    T_cam_site: np.ndarray,
    poses: dict[int, np.ndarray],
    variant: Variant,
    rng: np.random.Generator,
) -> bytes:
    """One photo, encoded (JPEG or PNG bytes). Only the markers' paper is
    supersampled; the wall around is a flat grey."""
    W, H = size
    d = aruco_dictionary("DICT_4X4_50")
    gain = rng.uniform(0.8, 1.05)  # exposure
    paper, ink, wall = 0.85 * gain, 0.035 * gain, 0.25 * gain
    kern = _psf_kernel(variant.psf, rng)
    pad = kern.shape[0] // 2 + 3
    enc_fn = RESPONSES[variant.response]

    def finish(lin: np.ndarray) -> np.ndarray:
        sd = variant.noise * np.sqrt(0.3 + 1.4 * np.clip(lin, 0, 1))  # read + shot noise
        lin = lin + rng.standard_normal(lin.shape, dtype=np.float32) * sd.astype(np.float32)
        return np.clip(np.round(enc_fn(lin) * 255), 0, 255).astype(np.uint8)

    # the flat wall: one noisy tile repeated (nothing is measured on it)
    tile = finish(np.full((256, 256), wall, np.float32))
    img = np.tile(tile, (H // 256 + 1, W // 256 + 1))[:H, :W].copy()
    ss = variant.supersample
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    margin = 0.3
    for mid, T in poses.items():
        s = MARKERS[mid][2]
        Tcm = T_cam_site @ T
        S = np.array([[s, 0, -s / 2], [0, -s, s / 2], [0, 0, 1.0]])
        Hm = K @ np.c_[Tcm[:3, 0], Tcm[:3, 1], Tcm[:3, 3]] @ S  # (u, v) ∈ [0,1]² → px
        q = np.array([[-margin, -margin, 1], [1 + margin, -margin, 1], [1 + margin, 1 + margin, 1], [-margin, 1 + margin, 1]]) @ Hm.T  # fmt: skip
        q = q[:, :2] / q[:, 2:]
        x0, y0 = np.floor(q.min(0)).astype(int) - 2 * pad
        x1, y1 = np.ceil(q.max(0)).astype(int) + 2 * pad
        if x0 < 0 or y0 < 0 or x1 >= W or y1 >= H:
            continue  # not wholly in the frame: leave it out
        cells = d.markerSize + 2
        pat = cv2.aruco.generateImageMarker(d, mid, cells).astype(np.float64) / 255.0
        ys, xs = np.mgrid[y0 : y1 + 1, x0 : x1 + 1].astype(np.float64)
        Hi = np.linalg.inv(Hm)
        acc = np.zeros(xs.shape)
        for oy in offs:
            for ox in offs:
                X = Hi[0, 0] * (xs + ox) + Hi[0, 1] * (ys + oy) + Hi[0, 2]
                Y = Hi[1, 0] * (xs + ox) + Hi[1, 1] * (ys + oy) + Hi[1, 2]
                Z = Hi[2, 0] * (xs + ox) + Hi[2, 1] * (ys + oy) + Hi[2, 2]
                u, v = X / Z, Y / Z
                val = np.full(xs.shape, wall)
                on = (u > -margin) & (u < 1 + margin) & (v > -margin) & (v < 1 + margin)
                val[on] = paper
                inside = (u >= 0) & (u < 1) & (v >= 0) & (v < 1)
                ci = np.clip((v[inside] * cells).astype(int), 0, cells - 1)
                cj = np.clip((u[inside] * cells).astype(int), 0, cells - 1)
                val[inside] = ink + (paper - ink) * pat[ci, cj]
                acc += val
        lin = cv2.filter2D(
            (acc / ss**2).astype(np.float32), -1, kern.astype(np.float32),
            borderType=cv2.BORDER_REPLICATE,
        )  # fmt: skip
        img[y0 + pad : y1 + 1 - pad, x0 + pad : x1 + 1 - pad] = finish(lin)[pad:-pad, pad:-pad]
    if variant.jpeg:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, variant.jpeg])
    else:
        ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def site_config(
    variant: Variant, *, response: str | None = None, nominal_focal_mm: float | None = None
) -> SiteConfig:
    """The world's site.toml: the camera calibrated exactly, or (nominal_focal_mm)
    known only by a nominal focal length and the sensor width, as from EXIF."""
    K, W, H = camera_matrix(variant.scale)
    poses = marker_poses(0)
    intrinsics: dict = (
        {"focal_length_mm": nominal_focal_mm, "sensor_width_mm": SENSOR_W_MM}
        if nominal_focal_mm
        else {"model": "PINHOLE", "params": (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5)}
    )
    return SiteConfig(
        site=Site(name=f"plane-pair world ({variant.name})", reference_epoch=EPOCHS[0]),
        cameras=(
            Camera(
                id="eos_m_24mm",
                width=W,
                height=H,
                **intrinsics,
                **({"response": response} if response else {}),
            ),
        ),
        markers=Markers(
            dictionary="DICT_4X4_50",
            list=tuple(
                Marker(
                    id=m,
                    size_m=MARKERS[m][2],
                    stable=m in STABLE,
                    surveyed_corners=_corners(poses[m], MARKERS[m][2]) if m in STABLE else None,
                )
                for m in sorted(MARKERS)
            ),
        ),
        pairs=tuple(Pair(id=f"{a}-{b}", markers=(a, b), crack="C1") for a, b in PAIRS),
        cracks=(Crack(id="C1", polyline=CRACK),),
    )


def _corners(T: np.ndarray, s: float) -> tuple[tuple[float, float, float], ...]:
    h = s / 2
    P = np.array([[-h, h, 0, 1], [h, h, 0, 1], [h, -h, 0, 1], [-h, -h, 0, 1]])
    return tuple(tuple(float(v) for v in p[:3]) for p in P @ T.T)


def make_world(
    root: Path,
    variant: Variant,
    *,
    response: str | None = None,
    nominal_focal_mm: float | None = None,
) -> World:
    """Write the site folder of one variant (photos of every epoch) under `root`;
    `response` and `nominal_focal_mm` go into its site.toml (`site_config`)."""
    root.mkdir(parents=True, exist_ok=True)
    site = SiteFolder(root)
    cfg = site_config(variant, response=response, nominal_focal_mm=nominal_focal_mm)
    save_config(cfg, site.config_path)
    K, W, H = camera_matrix(variant.scale)
    world = World(site=site, variant=variant)
    for e, epoch in enumerate(EPOCHS[: variant.epochs]):
        rng = np.random.default_rng([variant.seed, e])
        poses = marker_poses(e)
        world.truth[epoch] = poses
        d = site.photos_dir / epoch
        d.mkdir(parents=True, exist_ok=True)
        world.photos[epoch] = {}
        for name, T in camera_poses(rng, variant.photos_per_distance, variant.heights):
            if not variant.jpeg:
                name = name.replace(".jpg", ".png")
            (d / name).write_bytes(render(K, (W, H), T, poses, variant, rng))
            world.photos[epoch][name] = T
    return world


@dataclass
class Scores:
    """Errors of the step's measures against the world's truth."""

    distance_mm: dict[float, list[float]] = field(default_factory=dict)
    """Nominal camera distance (m) → per-distance pair distance errors, mm (all epochs)."""
    distance_z: dict[float, list[float]] = field(default_factory=dict)
    """The same errors over their reported σ."""
    opening_mm: list[float] = field(default_factory=list)
    """Opening-change errors (later epochs × pairs), mm."""
    delta_distance_mm: list[float] = field(default_factory=list)
    rotation_deg: list[float] = field(default_factory=list)
    """Rotation-change errors, every component, degrees."""
    rotation_size: list[float] = field(default_factory=list)
    """Marker size (m) of the pair of each rotation component."""
    change_z: list[float] = field(default_factory=list)
    """Errors over σ of every change (Δ distance, 3 displacement, 3 rotation)."""
    warnings: list[str] = field(default_factory=list)


def nominal(distance_m: float) -> float:
    return min(DISTANCES_M, key=lambda d: abs(d - distance_m))


def evaluate(world: World) -> Scores:
    """Compare markers/<epoch>.json with the truth."""
    from overlays.markers.io import load_all
    from overlays.markers.measures import crack_frame, true_measure

    sc = Scores()
    t0 = world.truth[EPOCHS[0]]
    for e in load_all(world.site):
        sc.warnings += list(e.warnings)
        te = world.truth.get(e.epoch)
        if te is None or e.status != "ok":
            continue
        for p in e.pairs:
            a, b = p.markers
            frame = crack_frame(t0[a], t0[b], CRACK)
            tm = true_measure(te[a], te[b], t0[a], t0[b], frame)
            for g in p.by_distance:
                if g.distance_mm is None or not g.distance_sigma_mm:
                    continue
                err = g.distance_mm - tm[0]
                nom = nominal(g.distance_m)
                sc.distance_mm.setdefault(nom, []).append(err)
                sc.distance_z.setdefault(nom, []).append(err / g.distance_sigma_mm)
            if e.epoch == EPOCHS[0] or p.opening_mm is None:
                continue
            got = [p.delta_distance_mm, p.opening_mm, p.sliding_mm, p.out_of_plane_mm]
            sig = [p.delta_distance_sigma_mm, *(p.displacement_sigma_mm or (0, 0, 0))]
            rot = np.array(p.rotation_deg or (np.nan,) * 3) - tm[5:]
            sc.opening_mm.append(float(got[1] - tm[2]))
            sc.delta_distance_mm.append(float(got[0] - tm[1]))
            sc.rotation_deg += [float(r) for r in rot]
            sc.rotation_size += [MARKERS[a][2]] * 3
            errs = [*(np.array(got, float) - tm[1:5]), *rot]
            sigs = [*sig, *(p.rotation_sigma_deg or (np.inf,) * 3)]
            sc.change_z += [
                float(x / s) if s else float("inf") for x, s in zip(errs, sigs, strict=True)
            ]
    return sc
