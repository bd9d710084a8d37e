"""From scene radiance to a camera JPEG: exposure, vignetting, lens blur, sensor
noise, tone curve, JPEG compression and EXIF (make/model, focal length, time, GPS).

`ideal=True` keeps the exposure and the lens distortion (geometry) but skips
vignetting, blur, noise and JPEG: a lossless PNG for debugging detectors.
"""

from __future__ import annotations

import datetime as dt
import io
import math
from pathlib import Path

import cv2
import numpy as np
import piexif
from PIL import Image

from fortezza.io import atomic_write_bytes
from sample_site.camera import FOCAL_MM, SENSOR_H_MM, SENSOR_W_MM, Shot

MAKE, MODEL = "Canon", "Canon EOS M"
LENS = "EF-M18-55mm f/3.5-5.6 IS STM"
JPEG_QUALITY = 92


def develop(
    radiance: np.ndarray, shot: Shot, *, exposure_bias_ev: float, ideal: bool
) -> np.ndarray:
    """(H, W, 3) linear RGB radiance → (H, W, 3) uint8 RGB, as the camera would."""
    h, w = radiance.shape[:2]
    # Centre-weighted average metering to 18 % grey, plus the photographer's bias.
    lum = radiance[::8, ::8].astype(np.float32) @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    yy, xx = np.mgrid[0:h:8, 0:w:8]
    wgt = np.exp(-(((xx - w / 2) / (0.35 * w)) ** 2 + ((yy - h / 2) / (0.35 * h)) ** 2))
    mean = float(np.sum(lum * wgt) / np.sum(wgt))
    gain = np.float32(0.18 / max(mean, 1e-6) * 2.0**exposure_bias_ev)
    if ideal:
        img = radiance.astype(np.float32) * gain
    else:
        # Natural vignetting of the lens at f/8 (~0.6 EV in the corners), with the gain.
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        vig = cv2.resize(
            (gain / (1.0 + 0.5 * r2) ** 2).astype(np.float32),
            (w, h),
            interpolation=cv2.INTER_LINEAR,
        )
        img = radiance.astype(np.float32) * vig[..., None]
        # Defocus + diffraction + anti-aliasing filter: a Gaussian PSF.
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=shot.blur_sigma_px, sigmaY=shot.blur_sigma_px)
        # Shot noise (Poisson ~ Gaussian) and read noise, in electrons at this ISO.
        full_well = np.float32(26000.0 * 100.0 / shot.iso)
        rng = np.random.default_rng(shot.seed)
        e = np.clip(img, 0, 1.5, out=img)
        e *= full_well
        sigma = e + np.float32(9.0)
        np.sqrt(sigma, out=sigma)
        noise = rng.standard_normal(e.shape, np.float32)
        noise *= sigma
        noise += e
        noise *= np.float32(1.0 / full_well)
        img = noise
    return _tone_curve(img)


_TONE_STEPS = 65535


def _tone_lut() -> np.ndarray:
    """uint8 output for linear values 0 .. 1 in 1/65535 steps: the sRGB transfer with
    a gentle S-curve (the camera's picture style)."""
    x = np.arange(_TONE_STEPS + 1, dtype=np.float64) / _TONE_STEPS
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    srgb = srgb + 0.08 * srgb * (1 - srgb) * (2 * srgb - 1)
    return (np.clip(srgb, 0, 1) * 255.0 + 0.5).astype(np.uint8)


_TONE = _tone_lut()


def _tone_curve(img: np.ndarray) -> np.ndarray:
    """Linear (H, W, 3) float32 (clipped to 0..1) → uint8 camera values."""
    q = np.clip(img, 0.0, 1.0, out=img)
    q *= np.float32(_TONE_STEPS)
    q += np.float32(0.5)
    return _TONE[q.astype(np.uint16)]


def _rational(x: float, den: int = 10000) -> tuple[int, int]:
    return (int(round(x * den)), den)


def _dms(deg: float) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
    deg = abs(deg)
    d = int(deg)
    m = int((deg - d) * 60)
    s = (deg - d - m / 60) * 3600
    return ((d, 1), (m, 1), _rational(s, 10000))


def exif_bytes(shot: Shot, *, gps: tuple[float, float, float], exposure_s: float) -> bytes:
    """EXIF of a Canon EOS M photo: time (UTC), focal length, sensor size, GPS."""
    w, h = shot.intrinsics.width, shot.intrinsics.height
    t = shot.time.astimezone(dt.UTC)
    stamp = t.strftime("%Y:%m:%d %H:%M:%S").encode()
    lat, lon, alt = gps
    zeroth = {
        piexif.ImageIFD.Make: MAKE.encode(),
        piexif.ImageIFD.Model: MODEL.encode(),
        piexif.ImageIFD.Software: b"fortezza sample-site",
        piexif.ImageIFD.DateTime: stamp,
        piexif.ImageIFD.Orientation: 1,
    }
    exif = {
        piexif.ExifIFD.DateTimeOriginal: stamp,
        piexif.ExifIFD.DateTimeDigitized: stamp,
        piexif.ExifIFD.OffsetTimeOriginal: b"+00:00",
        piexif.ExifIFD.FocalLength: _rational(FOCAL_MM, 100),
        piexif.ExifIFD.FocalLengthIn35mmFilm: int(
            round(FOCAL_MM * 43.27 / math.hypot(SENSOR_W_MM, SENSOR_H_MM))
        ),
        piexif.ExifIFD.FNumber: (8, 1),
        piexif.ExifIFD.ExposureTime: (1, int(round(1 / exposure_s))),
        piexif.ExifIFD.ISOSpeedRatings: shot.iso,
        piexif.ExifIFD.PixelXDimension: w,
        piexif.ExifIFD.PixelYDimension: h,
        piexif.ExifIFD.FocalPlaneXResolution: _rational(w / SENSOR_W_MM, 1000),
        piexif.ExifIFD.FocalPlaneYResolution: _rational(h / SENSOR_H_MM, 1000),
        piexif.ExifIFD.FocalPlaneResolutionUnit: 4,  # millimetres
        piexif.ExifIFD.LensModel: LENS.encode(),
        piexif.ExifIFD.BodySerialNumber: b"043071002431",
    }
    gps_ifd = {
        piexif.GPSIFD.GPSVersionID: (2, 3, 0, 0),
        piexif.GPSIFD.GPSLatitudeRef: b"N" if lat >= 0 else b"S",
        piexif.GPSIFD.GPSLatitude: _dms(lat),
        piexif.GPSIFD.GPSLongitudeRef: b"E" if lon >= 0 else b"W",
        piexif.GPSIFD.GPSLongitude: _dms(lon),
        piexif.GPSIFD.GPSAltitudeRef: 0 if alt >= 0 else 1,
        piexif.GPSIFD.GPSAltitude: _rational(abs(alt), 100),
        piexif.GPSIFD.GPSMapDatum: b"WGS-84",
        piexif.GPSIFD.GPSDateStamp: t.strftime("%Y:%m:%d").encode(),
        piexif.GPSIFD.GPSTimeStamp: ((t.hour, 1), (t.minute, 1), (t.second, 1)),
    }
    return piexif.dump({"0th": zeroth, "Exif": exif, "GPS": gps_ifd, "1st": {}, "thumbnail": None})


def encode_photo(rgb: np.ndarray, exif: bytes, *, ideal: bool) -> bytes:
    """JPEG (quality 92, 4:2:0) with EXIF, or PNG with EXIF when ideal."""
    im = Image.fromarray(rgb, "RGB")
    buf = io.BytesIO()
    if ideal:
        im.save(buf, format="PNG", exif=exif)
    else:
        im.save(buf, format="JPEG", quality=JPEG_QUALITY, subsampling=2, exif=exif)
    return buf.getvalue()


def photo_path(epoch_dir: Path, shot: Shot, *, ideal: bool) -> Path:
    p = epoch_dir / shot.name
    return p.with_suffix(".png") if ideal else p


def contact_sheet(path: Path, views: list[tuple[np.ndarray, str]], width: int = 1800) -> None:
    """A grid of labelled views (PNG), e.g. reports/sample_site.png."""
    if not views:
        return
    cols = 2
    tile_w = width // cols
    tiles = []
    for rgb, label in views[:4]:
        h = int(round(rgb.shape[0] * tile_w / rgb.shape[1]))
        t = cv2.resize(rgb, (tile_w, h), interpolation=cv2.INTER_AREA)
        cv2.rectangle(t, (0, 0), (tile_w, 34), (0, 0, 0), -1)
        cv2.putText(
            t, label, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 1, cv2.LINE_AA
        )
        tiles.append(t)
    h = min(t.shape[0] for t in tiles)
    tiles = [t[:h] for t in tiles]
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + cols]) for i in range(0, len(tiles), cols)]
    sheet = np.vstack(rows)
    ok, buf = cv2.imencode(".png", sheet[..., ::-1])
    atomic_write_bytes(path, buf.tobytes())
