"""Close-ups of the sample site's fine-crack panel, rendered at the true pixel pitch.

The panel is a patch of stone wall (panel frame, millimetres: x right, y up, z out
of the wall towards the camera; origin near the middle of the layout) holding

- a 3×3 chessboard of 20 mm squares on a white card (Kye et al. 2021's marker),
  black squares at x ∈ [−62, −2], y ∈ [−30, 30];
- an ArUco marker, DICT_4X4_50 id 40, 40 mm black square centred at (44, 0),
  on a white card;
- a hairline crack between them, a gently meandering vertical line near x = 12,
  made of segments of known width (0.127 … 1.0 mm, `CRACK_SEGMENTS`);
- a horizontal mortar joint below (lighter, rough, with thin dark shadow lines
  along its edges — line-like distractors that are not cracks), stains and pits.

The camera is the Kye et al. full frame (Sony A7R IV: 35.7 × 23.8 mm, 9504 × 6336
px, pixel pitch 3.756 µm) with f = 50/100/135 mm, 0.2–2 m from the panel, optionally
turned about the panel's vertical axis (`tilt_deg`). Only the crop that holds the
layout is rendered, at the true pixel pitch; its offset is folded into the
principal point of the recorded intrinsics.

Every pixel is the *area* integral of the scene over its footprint on the panel,
computed analytically: the footprint is the parallelogram spanned by the local
Jacobian of the pixel → panel mapping, and its projection on the normal of an edge
(the crack's, a marker cell's) is the convolution of two boxes, whose CDF is closed
form (`_box2_cdf`). Texture is band-limited value noise (octaves finer than ~3
pixels are left out, as the pixel would average them away). Then a Gaussian lens
PSF (diffraction at f/8 plus a little defocus), photon and read noise, the sRGB tone
curve and JPEG compression.

`ground_truth/closeups.json`: `{"key": {preset, seed, ideal, version}, "panel": {the
layout above, mm}, "images": {"closeups/<epoch>/<name>.jpg": truth}}`, where each
truth holds `focal_mm`, `distance_m`, `tilt_deg`, `roll_deg`, `camera` (site.toml id),
`pixel_pitch_mm`, `gsd_mm_per_px` (nominal, at the panel centre), `crop_px`
[x0, y0, w, h] of the rendered crop in the full frame, `K` (3×3 of the crop: principal
point moved by the crop offset; OpenCV convention), `K_full_frame`,
`T_camera_panel` (4×4, metres), `H_px_panel_mm` (panel mm → crop pixels),
`psf_sigma_px`, `ideal`, `crack`, `width_profile[]` (every 0.25 mm along the crack:
`s_mm`, `width_mm`, `width_px` across the crack in the image, `x_px`, `y_px`),
`segments[]` (`width_mm`, `y_mm`, `width_px` and `gsd_mm_per_px` over the segment's
core — 1 mm clear of width steps and tapers —, `center_px`, `polygon_px` of the core,
`centerline_px`), `aruco` (`id`, `size_mm`, `corners_px` TL TR BR BL) and `chessboard`
(`square_mm`, `inner_corners_px`), and `epoch`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from fortezza.config import Camera, Crack, Marker
from fortezza.io import atomic_write_bytes, atomic_write_json
from fortezza.progress import track
from fortezza.site import SiteFolder
from sample_site.closeup_scene import (  # noqa: F401  (re-exported)
    CHESS_ORIGIN_MM,
    CHESS_SQUARE_MM,
    CRACK_ID,
    CRACK_SEGMENTS,
    CRACK_X_MM,
    JOINT_Y_MM,
    LAYOUT_MM,
    MARKER_CENTER_MM,
    MARKER_ID,
    MARKER_SIZE_MM,
    NEEDED_MM,
    _interval_cover,
    _markers_reflectance,
    _Surface,
    _window,
    crack_center_dxdy,
    crack_center_x,
    crack_width_mm,
)

logger = logging.getLogger(__name__)

SENSOR_W_MM, SENSOR_H_MM = 35.7, 23.8
WIDTH_PX, HEIGHT_PX = 9504, 6336
PITCH_MM = SENSOR_W_MM / WIDTH_PX
MAKE, MODEL = "SONY", "ILCE-7RM4"
FOCALS_MM = (50.0, 100.0, 135.0)

QUICK_SHOTS: tuple[tuple[float, float, float], ...] = (
    # (focal mm, distance m, tilt deg)
    (50.0, 0.8, 0.0),
    (50.0, 1.2, 0.0),
    (50.0, 1.6, 0.0),
    (50.0, 2.0, 0.0),
    (50.0, 1.2, 30.0),
)
FULL_DISTANCES_M = (0.2, 0.3, 0.45, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0)


@dataclass(frozen=True, kw_only=True)
class CloseupAdditions:
    """What the close-ups add to site.toml: cameras, the panel's marker, the crack."""

    cameras: tuple[Camera, ...]
    markers: tuple[Marker, ...]
    cracks: tuple[Crack, ...]
    crack_names: dict[str, dict[str, str]]
    """Language code → crack id → the crack's name in it (`[i18n.<code>.cracks]`)."""


def camera_id(focal_mm: float) -> str:
    return f"sony_a7r4_{int(round(focal_mm))}mm"


def closeup_camera(focal_mm: float) -> Camera:
    f_px = focal_mm / PITCH_MM
    return Camera(
        id=camera_id(focal_mm),
        make_model=f"{MAKE} {MODEL}",
        width=WIDTH_PX,
        height=HEIGHT_PX,
        sensor_width_mm=SENSOR_W_MM,
        sensor_height_mm=SENSOR_H_MM,
        focal_length_mm=focal_mm,
        model="PINHOLE",
        params=(f_px, f_px, (WIDTH_PX - 1) / 2, (HEIGHT_PX - 1) / 2),
    )


# --- geometry ------------------------------------------------------------------------


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """R_camera_panel for an OpenCV camera (x right, y down, z forward) at `eye`."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def _pose(distance_m: float, tilt_deg: float, roll_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(R_camera_panel, C_panel_mm): the camera looks at the layout's centre."""
    target = np.array([0.5 * (NEEDED_MM[0] + NEEDED_MM[2]), 0.5 * (LAYOUT_MM[1] + LAYOUT_MM[3]), 0])
    t = math.radians(tilt_deg)
    eye = target + 1000.0 * distance_m * np.array([math.sin(t), 0.0, math.cos(t)])
    r = _look_at(eye, target, np.array([0.0, 1.0, 0.0]))
    a = math.radians(roll_deg)
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    return rz @ r, eye


def _homography_panel_to_px(k: np.ndarray, r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """H mapping panel (x, y, 1) in mm to homogeneous pixels."""
    t = -r @ c
    return k @ np.column_stack([r[:, 0], r[:, 1], t])


def _project(h: np.ndarray, pts_mm: np.ndarray) -> np.ndarray:
    p = np.column_stack([pts_mm, np.ones(len(pts_mm))]) @ h.T
    return p[:, :2] / p[:, 2:3]


# --- rendering -------------------------------------------------------------------------


def _srgb_encode(lin: np.ndarray) -> np.ndarray:
    lin = np.clip(lin, 0.0, 1.0)
    return np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)


def _jacobian(hinv: np.ndarray, u: np.ndarray, v: np.ndarray):
    """Panel coordinates (mm) of pixels (u, v) and the 2×2 Jacobian d(X, Y)/d(u, v)."""
    a = hinv[0, 0] * u + hinv[0, 1] * v + hinv[0, 2]
    b = hinv[1, 0] * u + hinv[1, 1] * v + hinv[1, 2]
    c = hinv[2, 0] * u + hinv[2, 1] * v + hinv[2, 2]
    X, Y = a / c, b / c
    jac = (
        (hinv[0, 0] - X * hinv[2, 0]) / c,  # dX/du
        (hinv[0, 1] - X * hinv[2, 1]) / c,  # dX/dv
        (hinv[1, 0] - Y * hinv[2, 0]) / c,  # dY/du
        (hinv[1, 1] - Y * hinv[2, 1]) / c,  # dY/dv
    )
    return X, Y, jac


def _crack_cover(X: np.ndarray, Y: np.ndarray, jac: tuple) -> np.ndarray:
    """Analytic fraction of each pixel's footprint inside the crack."""
    slope = crack_center_dxdy(Y)
    inv = 1.0 / np.sqrt(1.0 + slope**2)
    nx, ny = inv, -slope * inv  # unit normal of the centre line
    dist = (X - crack_center_x(Y)) * inv
    half = 0.5 * crack_width_mm(Y)
    p = np.abs(nx * jac[0] + ny * jac[2])
    q = np.abs(nx * jac[1] + ny * jac[3])
    return _interval_cover(dist, -half, half, p, q)


@dataclass(frozen=True, kw_only=True)
class _Shot:
    focal_mm: float
    distance_m: float
    tilt_deg: float = 0.0


def _shot_rng(seed: int, shot: _Shot) -> np.random.Generator:
    key = (seed, round(shot.focal_mm), round(shot.distance_m * 1000), round(shot.tilt_deg * 10))
    return np.random.default_rng(abs(hash(key)) % 2**32)


def _render(shot: _Shot, *, seed: int, ideal: bool, surface: _Surface | None = None):
    """Linear render of one close-up → (sRGB BGR uint8 image before JPEG, truth dict)."""
    rng = _shot_rng(seed, shot)
    surface = surface or _Surface(seed)
    roll = float(rng.uniform(-2.0, 2.0))
    r, c = _pose(shot.distance_m, shot.tilt_deg, roll)
    f_px = shot.focal_mm / PITCH_MM
    k_full = np.array([[f_px, 0, (WIDTH_PX - 1) / 2], [0, f_px, (HEIGHT_PX - 1) / 2], [0, 0, 1]])
    h_full = _homography_panel_to_px(k_full, r, c)
    x0, y0, x1, y1 = NEEDED_MM
    need = _project(h_full, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
    if need.min() < 0 or need[:, 0].max() > WIDTH_PX - 1 or need[:, 1].max() > HEIGHT_PX - 1:
        raise ValueError(
            f"the panel does not fit the frame at f = {shot.focal_mm:g} mm, {shot.distance_m:g} m"
        )
    lx0, ly0, lx1, ly1 = LAYOUT_MM
    lay = _project(h_full, np.array([[lx0, ly0], [lx1, ly0], [lx1, ly1], [lx0, ly1]]))
    cx0 = int(max(0, math.floor(lay[:, 0].min())))
    cy0 = int(max(0, math.floor(lay[:, 1].min())))
    cx1 = int(min(WIDTH_PX, math.ceil(lay[:, 0].max()) + 1))
    cy1 = int(min(HEIGHT_PX, math.ceil(lay[:, 1].max()) + 1))
    w, h = cx1 - cx0, cy1 - cy0
    k = k_full.copy()
    k[0, 2] -= cx0
    k[1, 2] -= cy0
    hp = _homography_panel_to_px(k, r, c)
    hinv = np.linalg.inv(hp)
    gsd = float(1000.0 * shot.distance_m * PITCH_MM / shot.focal_mm)
    # Lens PSF: diffraction at f/8 (σ ≈ 0.45 λN, λ = 0.55 µm) plus a little defocus.
    diffraction_px = 0.45 * 0.55e-3 * 8 / PITCH_MM
    defocus_px = 0.0 if ideal else float(rng.uniform(0.2, 0.5))
    psf = float(math.hypot(diffraction_px, defocus_px))
    halo = int(math.ceil(4 * psf)) + 2
    lin = np.empty((h, w), np.float32)
    exposure = 0.9 / 0.86
    strip = max(64, int(4_000_000 // max(w, 1)))
    for r0 in range(0, h, strip):
        r1 = min(h, r0 + strip)
        a0, a1 = max(0, r0 - halo), min(h, r1 + halo)
        v, u = np.mgrid[a0:a1, 0:w].astype(np.float64)
        X, Y, jac = _jacobian(hinv, u, v)
        alb = surface.albedo(X, Y, jac, gsd)
        surface.paint_pits(alb, X, Y, hp, a0, gsd)
        alb = _markers_reflectance(X, Y, jac, alb)
        win = _window(X, Y, CRACK_X_MM - 4, CRACK_X_MM + 4, LAYOUT_MM[1], LAYOUT_MM[3])
        if win is not None:
            Xw, Yw = X[win], Y[win]
            cover = _crack_cover(Xw, Yw, tuple(j[win] for j in jac))
            gap = 0.045 * (1.0 + 0.15 * surface.noise(Xw, Yw, gsd, 5, coarse_mm=3.0, fine_mm=0.4))
            alb[win] = alb[win] * (1.0 - cover) + gap * cover
        light = 1.0 + 0.08 * X / 70.0 + 0.05 * Y / 50.0
        img = (exposure * light * alb).astype(np.float32)
        img = cv2.GaussianBlur(img, (0, 0), psf, borderType=cv2.BORDER_REFLECT)
        lin[r0:r1] = img[r0 - a0 : r0 - a0 + (r1 - r0)]
    if not ideal:
        full_well = 4000.0
        read = 0.002
        lin += rng.standard_normal(lin.shape, dtype=np.float32) * np.sqrt(
            np.maximum(lin, 0) / full_well + read**2
        ).astype(np.float32)
    tint = np.array([0.93, 1.0, 1.05], np.float32)  # B, G, R
    image = np.empty((h, w, 3), np.uint8)
    for r0 in range(0, h, strip):  # by strips: a 0.2 m close-up is 58 Mpx
        srgb = _srgb_encode(lin[r0 : r0 + strip, :, None] * tint[None, None, :])
        image[r0 : r0 + strip] = np.round(255.0 * srgb).astype(np.uint8)
    truth = _truth(shot, k, k_full, r, c, hp, (cx0, cy0, w, h), gsd, psf, roll, ideal)
    return image, truth


def _edge_px(hp: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre, left and right edge of the crack in the image at panel heights y."""
    xc = crack_center_x(y)
    slope = crack_center_dxdy(y)
    inv = 1.0 / np.sqrt(1.0 + slope**2)
    n = np.column_stack([inv, -slope * inv])
    half = 0.5 * crack_width_mm(y)[:, None]
    cpt = np.column_stack([xc, y])
    return _project(hp, cpt), _project(hp, cpt - half * n), _project(hp, cpt + half * n)


def _truth(shot, k, k_full, r, c, hp, crop, gsd, psf, roll, ideal) -> dict[str, Any]:
    y = np.arange(CRACK_SEGMENTS[-1][1], CRACK_SEGMENTS[0][2] + 1e-9, 0.25)
    cen, left, right = _edge_px(hp, y)
    _, l2, _ = _edge_px(hp, y + 0.01)
    tang = l2 - left
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    d = right - left
    width_px = np.abs(d[:, 0] * tang[:, 1] - d[:, 1] * tang[:, 0])
    xs = crack_center_x(y)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(xs), np.diff(y)))])
    profile = [
        {
            "s_mm": float(si),
            "width_mm": float(wm),
            "width_px": float(wp),
            "x_px": float(p[0]),
            "y_px": float(p[1]),
        }
        for si, wm, wp, p in zip(s, crack_width_mm(y), width_px, cen, strict=True)
    ]
    segments = []
    top, bottom = CRACK_SEGMENTS[0][2], CRACK_SEGMENTS[-1][1]
    for width, ya, yb in CRACK_SEGMENTS:
        # The segment's core: 1 mm clear of width steps and of the tapered ends.
        y0, y1 = max(ya + 1.0, bottom + 2.5), min(yb - 1.0, top - 2.5)
        yy = np.linspace(y0, y1, 12)
        cc, ll, rr = _edge_px(hp, yy)
        sel = (y >= y0) & (y <= y1)
        segments.append(
            {
                "width_mm": width,
                "y_mm": [ya, yb],
                "width_px": float(np.mean(width_px[sel])),
                "gsd_mm_per_px": float(width / np.mean(width_px[sel])),
                "center_px": cc[len(cc) // 2].tolist(),
                "polygon_px": np.vstack([ll, rr[::-1]]).tolist(),
                "centerline_px": cc.tolist(),
            }
        )
    mx, my = MARKER_CENTER_MM
    hs = MARKER_SIZE_MM / 2
    aruco = _project(
        hp,
        np.array([[mx - hs, my + hs], [mx + hs, my + hs], [mx + hs, my - hs], [mx - hs, my - hs]]),
    )
    ox, oy = CHESS_ORIGIN_MM
    sq = CHESS_SQUARE_MM
    inner = _project(hp, np.array([[ox + sq * i, oy + sq * j] for j in (2, 1) for i in (1, 2)]))
    t_cam_panel = np.eye(4)
    t_cam_panel[:3, :3] = r
    t_cam_panel[:3, 3] = -r @ c / 1000.0
    return {
        "focal_mm": shot.focal_mm,
        "distance_m": shot.distance_m,
        "tilt_deg": shot.tilt_deg,
        "roll_deg": roll,
        "camera": camera_id(shot.focal_mm),
        "pixel_pitch_mm": PITCH_MM,
        "gsd_mm_per_px": gsd,
        "crop_px": list(crop),
        "K": k.tolist(),
        "K_full_frame": k_full.tolist(),
        "T_camera_panel": t_cam_panel.tolist(),
        "H_px_panel_mm": hp.tolist(),
        "psf_sigma_px": psf,
        "ideal": ideal,
        "crack": CRACK_ID,
        "width_profile": profile,
        "segments": segments,
        "aruco": {"id": MARKER_ID, "size_mm": MARKER_SIZE_MM, "corners_px": aruco.tolist()},
        "chessboard": {"square_mm": CHESS_SQUARE_MM, "inner_corners_px": inner.tolist()},
    }


def _jpeg(image: np.ndarray, *, quality: int, focal_mm: float) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:  # pragma: no cover - defensive
        raise RuntimeError("JPEG encoding failed")
    import piexif

    exif = piexif.dump(
        {
            "0th": {piexif.ImageIFD.Make: MAKE, piexif.ImageIFD.Model: MODEL},
            "Exif": {
                piexif.ExifIFD.FocalLength: (int(round(focal_mm * 100)), 100),
                piexif.ExifIFD.FNumber: (8, 1),
                piexif.ExifIFD.FocalPlaneXResolution: (
                    int(WIDTH_PX / SENSOR_W_MM * 10 * 1000),
                    1000,
                ),
                piexif.ExifIFD.FocalPlaneYResolution: (
                    int(HEIGHT_PX / SENSOR_H_MM * 10 * 1000),
                    1000,
                ),
                piexif.ExifIFD.FocalPlaneResolutionUnit: 3,
            },
        }
    )
    return _insert_exif(buf.tobytes(), exif)


def _insert_exif(jpeg: bytes, exif: bytes) -> bytes:
    import io

    import piexif

    out = io.BytesIO()
    piexif.insert(exif, jpeg, out)
    return out.getvalue()


def render_closeup(
    focal_mm: float,
    distance_m: float,
    *,
    seed: int = 0,
    ideal: bool = False,
    tilt_deg: float = 0.0,
) -> tuple[np.ndarray, dict[str, Any]]:
    """One close-up in memory: (BGR uint8 image as decoded from its JPEG, truth).

    truth holds what `ground_truth/closeups.json` holds per image (intrinsics of the
    crop, pose, GSD, PSF, the true width profile in mm and px, segment polygons,
    the markers' true corners). Raises ValueError when the panel does not fit the
    frame at that focal length and distance.
    """
    image, truth = _render(
        _Shot(focal_mm=focal_mm, distance_m=distance_m, tilt_deg=tilt_deg), seed=seed, ideal=ideal
    )
    data = _jpeg(image, quality=100 if ideal else 92, focal_mm=focal_mm)
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if decoded is None:
        raise RuntimeError("the close-up's own JPEG did not decode")
    return decoded, truth


def shots(preset: str) -> list[_Shot]:
    """The close-ups of a preset (quick and large: f = 50 mm at 4 distances + one
    oblique)."""
    if preset in ("quick", "large"):
        return [_Shot(focal_mm=f, distance_m=d, tilt_deg=t) for f, d, t in QUICK_SHOTS]
    out = []
    for f in FOCALS_MM:
        for d in FULL_DISTANCES_M:
            out.append(_Shot(focal_mm=f, distance_m=d))
    out += [_Shot(focal_mm=50.0, distance_m=1.0, tilt_deg=t) for t in (20.0, 35.0, 45.0)]
    return out


def write_closeups(
    site: SiteFolder,
    *,
    preset: str = "quick",
    seed: int = 0,
    ideal: bool = False,
    show_progress: bool = True,
) -> CloseupAdditions:
    """Render the preset's close-ups into `closeups/<epoch>/` and their truth into
    `ground_truth/closeups.json`; returns what to add to site.toml.

    The epoch is the site's latest photo epoch (or 2026-03-01 when there is none).
    Idempotent: files already rendered with the same preset/seed/ideal are kept.
    """
    epochs = site.epochs()
    epoch = epochs[-1] if epochs else "2026-03-01"
    gt_path = site.ground_truth_dir / "closeups.json"
    key = {"preset": preset, "seed": seed, "ideal": ideal, "version": 1}
    used: list[_Shot] = []
    images: dict[str, Any] = {}
    old: dict[str, Any] = {}
    if gt_path.exists():
        import json

        old = json.loads(gt_path.read_text(encoding="utf-8"))
    surface = _Surface(seed)
    for shot in track(shots(preset), "close-ups", show=show_progress):
        name = f"{camera_id(shot.focal_mm)}_{shot.distance_m:.2f}m"
        if shot.tilt_deg:
            name += f"_tilt{shot.tilt_deg:g}"
        rel = f"closeups/{epoch}/{name}.jpg"
        path = site.root / rel
        if old.get("key") == key and rel in old.get("images", {}) and path.exists():
            images[rel] = old["images"][rel]
            used.append(shot)
            continue
        try:
            image, truth = _render(shot, seed=seed, ideal=ideal, surface=surface)
        except ValueError as e:
            logger.info("close-up skipped: %s", e)
            continue
        atomic_write_bytes(path, _jpeg(image, quality=100 if ideal else 92, focal_mm=shot.focal_mm))
        truth["epoch"] = epoch
        images[rel] = truth
        used.append(shot)
    atomic_write_json(
        gt_path,
        {
            "key": key,
            "panel": {
                "frame": "panel: mm, x right, y up, z out of the wall",
                "crack_segments": [list(s) for s in CRACK_SEGMENTS],
                "marker": {
                    "id": MARKER_ID,
                    "size_mm": MARKER_SIZE_MM,
                    "center_mm": list(MARKER_CENTER_MM),
                },
                "chessboard": {"square_mm": CHESS_SQUARE_MM, "origin_mm": list(CHESS_ORIGIN_MM)},
                "joint_y_mm": list(JOINT_Y_MM),
            },
            "images": images,
        },
    )
    focals = sorted({s.focal_mm for s in used})
    return CloseupAdditions(
        cameras=tuple(closeup_camera(f) for f in focals),
        markers=(
            Marker(
                id=MARKER_ID, size_m=MARKER_SIZE_MM / 1000.0, side="fine-crack panel", stable=False
            ),
        ),
        cracks=(
            Crack(
                id=CRACK_ID,
                name="Hairline crack on the fine-crack panel",
                kind="hairline",
                width_limit_mm=0.3,
            ),
        ),
        crack_names={"it": {CRACK_ID: "Lesione capillare sul pannello delle fessure sottili"}},
    )
