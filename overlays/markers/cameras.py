"""Which intrinsics to measure a photo with.

Marker maps need calibrated intrinsics: a 0.1 % error of the focal length is a 0.1 %
error of every distance. In order of preference, for each photo:

1. the site.toml camera's `calibration` file (`fortezza calibrate`),
2. its `params` (COLMAP convention),
3. the camera refined by structure-from-motion in `model/sparse` (reference epoch),
4. the nominal focal length and sensor size (warned: not good to the millimetre).

The camera is matched by EXIF "Make Model", then by image size, then (one camera
declared) taken as the only one. A photo matching none is skipped with a message.
"""

from __future__ import annotations

import logging
from pathlib import Path

from PIL import Image, UnidentifiedImageError

from fortezza.config import Camera, SiteConfig
from fortezza.site import SiteFolder
from overlays.markers.calibrate import CameraCalibration, from_colmap, load_calibration

logger = logging.getLogger(__name__)

_MAKE, _MODEL = 0x010F, 0x0110


def exif_make_model(path: Path) -> str:
    """EXIF "Make Model" of a photo ("" when absent)."""
    try:
        with Image.open(path) as im:
            ex = im.getexif()
    except (OSError, UnidentifiedImageError):
        return ""
    make = str(ex.get(_MAKE, "")).strip("\x00 ")
    model = str(ex.get(_MODEL, "")).strip("\x00 ")
    if model.lower().startswith(make.lower()):
        return model
    return f"{make} {model}".strip()


def match_camera(cfg: SiteConfig, make_model: str, width: int, height: int) -> Camera | None:
    by_model = [
        c for c in cfg.cameras if c.make_model and c.make_model.lower() == make_model.lower()
    ]
    by_size = [c for c in cfg.cameras if {c.width, c.height} == {width, height}]
    both = [c for c in by_model if c in by_size]
    cands = both or by_model or by_size
    if not cands and len(cfg.cameras) == 1:
        cands = list(cfg.cameras)
    return cands[0] if cands else None


def camera_files(site: SiteFolder, cfg: SiteConfig) -> list[Path]:
    """The files site.toml's cameras name that exist: calibrations and response-curve
    files (a response "srgb", "linear" or "gamma 2.2" is not a file)."""
    names = [c.calibration for c in cfg.cameras if c.calibration]
    names += [c.response for c in cfg.cameras if c.response]
    return [site.root / n for n in names if (site.root / n).is_file()]


class CameraResolver:
    """Resolves (and caches) the calibration of each photo of a site."""

    def __init__(self, site: SiteFolder, cfg: SiteConfig) -> None:
        self.site = site
        self.cfg = cfg
        self._cache: dict[tuple[str, int, int], CameraCalibration | str] = {}
        self._sparse: dict[tuple[int, int], CameraCalibration] | None = None

    def _sparse_cameras(self) -> dict[tuple[int, int], CameraCalibration]:
        if self._sparse is None:
            self._sparse = {}
            d = self.site.model_dir / "sparse"
            if d.is_dir() and any(d.iterdir()):
                try:
                    import pycolmap

                    rec = pycolmap.Reconstruction(str(d))
                    for cam in rec.cameras.values():
                        key = (int(cam.width), int(cam.height))
                        self._sparse[key] = from_colmap(
                            cam.model.name,
                            list(cam.params),
                            key[0],
                            key[1],
                            "model/sparse (SfM self-calibration)",
                        )
                except Exception as e:  # a broken model must not stop marker maps
                    logger.warning("model/sparse unreadable (%s); not using its cameras", e)
        return self._sparse

    def resolve(self, path: Path, width: int, height: int) -> CameraCalibration | str:
        """Calibration for one photo of size (width, height), or why there is none."""
        mm = exif_make_model(path)
        key = (mm, width, height)
        if key not in self._cache:
            self._cache[key] = self._resolve(mm, width, height)
        return self._cache[key]

    def _resolve(self, mm: str, width: int, height: int) -> CameraCalibration | str:
        cam = match_camera(self.cfg, mm, width, height)
        if cam is None:
            names = ", ".join(c.id for c in self.cfg.cameras) or "none declared"
            return (
                f"unknown camera ({mm or 'no EXIF make/model'}, {width}×{height}); "
                f"site.toml cameras: {names} — add a [[cameras]] entry"
            )
        if {cam.width, cam.height} == {width, height} and (cam.width, cam.height) != (
            width,
            height,
        ):
            return (
                f"photo is {width}×{height} but camera {cam.id!r} is calibrated "
                f"{cam.width}×{cam.height} (rotated photo); rotate it upright as taken"
            )
        try:
            if cam.calibration:
                cal = load_calibration(self.site.root / cam.calibration)
                return cal.scaled_to(width, height)
            if cam.params is not None:
                cal = from_colmap(
                    cam.model, cam.params, cam.width, cam.height, f"site.toml camera {cam.id}"
                )
                return cal.scaled_to(width, height)
        except Exception as e:
            return str(e)
        sp = self._sparse_cameras().get((width, height))
        if sp is not None:
            return sp
        if cam.focal_length_mm and cam.sensor_width_mm:
            f = cam.focal_length_mm / cam.sensor_width_mm * cam.width
            cal = from_colmap(
                "PINHOLE",
                (f, f, cam.width / 2, cam.height / 2),
                cam.width,
                cam.height,
                f"nominal focal of camera {cam.id} (uncalibrated)",
            )
            logger.warning(
                "camera %s has no calibration: using the nominal focal length and no "
                "distortion — distances may be off by a few mm per metre; run "
                "`fortezza calibrate`",
                cam.id,
            )
            return cal.scaled_to(width, height)
        return (
            f"camera {cam.id!r} has no intrinsics (site.toml gives neither `calibration`, "
            "`params`, nor `focal_length_mm` with `sensor_width_mm`, and model/sparse has "
            "no camera of this size): run `fortezza calibrate` on ChArUco board photos, or "
            "add sensor_width_mm to the camera (`fortezza init` fills it from EXIF where it can)"
        )
