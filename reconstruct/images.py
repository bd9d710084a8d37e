"""Step 1: read and check the reference photos, EXIF focal and GPS, working copies.

Every file under ``photos/<epoch>/`` that looks like an image is decoded; one that
does not decode (corrupt, empty, not an image) is reported by name and skipped.
The photos are turned upright (EXIF orientation) and written, downscaled to the
*working resolution*, under ``model/work/images/`` with the same relative names,
which is what SfM and dense stereo read.

Why a working resolution: SIFT + matching cost grows with the pixel count while
the pose accuracy of SfM barely improves past ~1500 px on the long side for
photos taken a few metres from a wall; the table of registered photos, reprojection
error and time against COLMAP's defaults at full resolution, per working size, is in
docs/bench/reconstruct.md (`python -m bench.reconstruct`). The full-resolution
geometry is restored afterwards: ``model/sparse`` holds cameras at the photos' own
size.
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from fortezza.config import Camera, SiteConfig
from fortezza.progress import track

logger = logging.getLogger(__name__)

_EXIF_IFD = 0x8769
_GPS_IFD = 0x8825
_FOCAL = 0x920A
_FOCAL_35MM = 0xA405
_FPX_RES, _FP_UNIT = 0xA20E, 0xA210  # FocalPlaneXResolution, FocalPlaneResolutionUnit
_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}
_MAKE, _MODEL = 0x010F, 0x0110


@dataclass(frozen=True, kw_only=True)
class ImagesConfig:
    """How the photos are read and downscaled."""

    max_size_px: int = 1600
    """Longest side of the working images, pixels; larger photos are downscaled
    by the smallest factor that fits (INTER_AREA). 0 keeps full resolution."""
    jpeg_quality: int = 95
    """Quality of the working JPEG copies."""
    num_threads: int = 2
    """Decoding threads (OpenCV/PIL release the GIL)."""


@dataclass(frozen=True, kw_only=True)
class GpsFix:
    """A GNSS position from EXIF, WGS84."""

    lat_deg: float
    lon_deg: float
    alt_m: float | None


@dataclass(frozen=True, kw_only=True)
class PhotoInfo:
    """One readable photo of the epoch."""

    name: str
    """Path relative to photos/<epoch>/ (POSIX separators); also its COLMAP name."""
    width: int
    """Upright full-resolution width, pixels."""
    height: int
    make_model: str
    focal_mm: float | None
    focal_35mm: float | None
    focal_px_exif: float | None
    """Focal length in pixels of the full image from EXIF focal × focal-plane
    resolution, when both are present (the most direct EXIF route)."""
    gps: GpsFix | None
    scale: float
    """Working size / full size (≤ 1)."""

    @property
    def work_size(self) -> tuple[int, int]:
        return round(self.width * self.scale), round(self.height * self.scale)

    @property
    def work_scale_xy(self) -> tuple[float, float]:
        """The working image's scale along x and y: the resize maps the whole extent,
        and the sizes are rounded, so the two differ slightly (3456 → 1067 rows for
        5184 → 1600 columns is 0.03 % more in y than in x)."""
        w, h = self.work_size
        return w / self.width, h / self.height


@dataclass(frozen=True, kw_only=True)
class ImagesResult:
    photos: tuple[PhotoInfo, ...]
    skipped: tuple[tuple[str, str], ...] = field(default=())
    """(name, reason) of files that could not be read."""
    work_dir: Path


def _ratio(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return f if np.isfinite(f) and f > 0 else None


def _dms(v, ref: str | None) -> float | None:
    try:
        d, m, s = (float(x) for x in v)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    deg = d + m / 60 + s / 3600
    return -deg if ref in ("S", "W") else deg


def _gps(exif) -> GpsFix | None:
    g = exif.get_ifd(_GPS_IFD)
    if not g or 2 not in g or 4 not in g:
        return None
    lat, lon = _dms(g.get(2), g.get(1)), _dms(g.get(4), g.get(3))
    if lat is None or lon is None or (lat == 0 and lon == 0):
        return None
    alt = _ratio(g.get(6)) if 6 in g else None
    if alt is not None and g.get(5) in (1, b"\x01"):
        alt = -alt
    return GpsFix(lat_deg=lat, lon_deg=lon, alt_m=alt)


def working_scale(width: int, height: int, max_size_px: int) -> float:
    """Downscale factor so the long side fits `max_size_px` (1.0 when it already does)."""
    long_side = max(width, height)
    if max_size_px <= 0 or long_side <= max_size_px:
        return 1.0
    return max_size_px / long_side


def _read_one(src: Path, dst: Path, name: str, cfg: ImagesConfig) -> PhotoInfo | str:
    try:
        with Image.open(src) as im:
            im.load()
            exif = im.getexif()
            upright = ImageOps.exif_transpose(im).convert("RGB")
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as e:
        return f"not a readable image ({type(e).__name__}: {e})"
    w, h = upright.size
    if w < 64 or h < 64:
        return f"too small ({w}×{h} px)"
    sub = exif.get_ifd(_EXIF_IFD)
    make_model = " ".join(str(exif.get(t, "")).strip("\x00 ") for t in (_MAKE, _MODEL)).strip()
    focal_px = None
    fmm, res = _ratio(sub.get(_FOCAL)), _ratio(sub.get(_FPX_RES))
    if fmm and res:
        per_mm = res / _UNIT_MM.get(int(sub.get(_FP_UNIT, 2)), 25.4)
        focal_px = fmm * per_mm  # focal-plane resolution is given for this image's size
    scale = working_scale(w, h, cfg.max_size_px)
    rgb = np.asarray(upright)
    if scale < 1.0:
        size = (round(w * scale), round(h * scale))
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.tmp.jpg")
    Image.fromarray(rgb).save(tmp, format="JPEG", quality=cfg.jpeg_quality)
    tmp.replace(dst)
    return PhotoInfo(
        name=name,
        width=w,
        height=h,
        make_model=make_model,
        focal_mm=_ratio(sub.get(_FOCAL)),
        focal_35mm=_ratio(sub.get(_FOCAL_35MM)),
        focal_px_exif=focal_px,
        gps=_gps(exif),
        scale=scale,
    )


def read_photos(
    photos: list[Path],
    root: Path,
    work_dir: Path,
    cfg: ImagesConfig,
    *,
    show_progress: bool = True,
) -> ImagesResult:
    """Decode `photos` (under `root`), write upright working copies to `work_dir`.

    Working copies keep the photo's relative name (so COLMAP names are the same
    as under photos/<epoch>/), always JPEG-encoded whatever the suffix.
    """
    names = [p.relative_to(root).as_posix() for p in photos]

    def job(i: int) -> PhotoInfo | str:
        return _read_one(photos[i], work_dir / names[i], names[i], cfg)

    with ThreadPoolExecutor(max(1, cfg.num_threads)) as pool:
        results = list(
            track(
                pool.map(job, range(len(photos))),
                "reading photos",
                total=len(photos),
                show=show_progress,
            )
        )
    good, skipped = [], []
    for name, r in zip(names, results, strict=True):
        if isinstance(r, str):
            logger.warning("skipped %s: %s", name, r)
            skipped.append((name, r))
        else:
            good.append(r)
    return ImagesResult(photos=tuple(good), skipped=tuple(skipped), work_dir=work_dir)


# --- intrinsics ------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Intrinsics:
    """Starting intrinsics of one camera group at FULL resolution (OpenCV pixels)."""

    model: str
    """COLMAP camera model name."""
    params: tuple[float, ...]
    """COLMAP parameters at full resolution; principal point in COLMAP's convention."""
    fixed: bool
    """True when calibrated (site.toml): held fixed in bundle adjustment."""
    source: str
    """"site.toml calibration", "site.toml sensor", "EXIF 35 mm", "EXIF + sensor"... ."""


def _site_camera(cfg: SiteConfig, p: PhotoInfo) -> Camera | None:
    """The site.toml camera of photo `p`: same EXIF make/model and size, else same
    size, else same make/model, else the only camera."""
    same_model = [
        c for c in cfg.cameras if c.make_model and c.make_model.lower() == p.make_model.lower()
    ]
    same_size = [c for c in cfg.cameras if {c.width, c.height} == {p.width, p.height}]
    both = [c for c in same_model if c in same_size]
    for cands in (both, same_size, same_model, list(cfg.cameras) if len(cfg.cameras) == 1 else []):
        if cands:
            return cands[0]
    return None


def initial_intrinsics(cfg: SiteConfig, p: PhotoInfo) -> Intrinsics:
    """Best starting intrinsics for photo `p`: calibration, sensor size, EXIF, guess."""
    w, h = p.width, p.height
    cx, cy = w / 2, h / 2  # COLMAP convention (pixel centre of the image)
    cam = _site_camera(cfg, p)
    if cam is not None and cam.params is not None:
        params = list(cam.params)
        if (cam.width, cam.height) != (w, h):  # stored landscape, photo portrait
            if (cam.height, cam.width) == (w, h):
                logger.warning("%s: portrait photo, calibration is landscape; refining", p.name)
            else:
                sx = w / cam.width
                params = [v * sx for v in params[:4]] + params[4:]
        return Intrinsics(
            model=cam.model,
            params=tuple(params),
            fixed=(cam.width, cam.height) == (w, h),
            source="site.toml calibration",
        )
    f_px = None
    source = "guess 1.2 × long side"
    if cam is not None and cam.focal_length_mm and cam.sensor_width_mm:
        sensor_long = max(cam.sensor_width_mm, cam.sensor_height_mm or 0)
        f_px = cam.focal_length_mm / sensor_long * max(w, h)
        source = "site.toml sensor + focal"
    elif p.focal_px_exif:
        f_px = p.focal_px_exif
        source = "EXIF focal + focal-plane resolution"
    elif p.focal_35mm:
        f_px = p.focal_35mm / 36.0 * max(w, h)
        source = "EXIF 35 mm equivalent"
    elif p.focal_mm and cam is not None and cam.sensor_width_mm:
        f_px = p.focal_mm / max(cam.sensor_width_mm, cam.sensor_height_mm or 0) * max(w, h)
        source = "EXIF focal + site.toml sensor"
    if f_px is None:
        f_px = 1.2 * max(w, h)
    return Intrinsics(model="SIMPLE_RADIAL", params=(f_px, cx, cy, 0.0), fixed=False, source=source)
