"""`cracks/<epoch>/<photo stem>.json`: one close-up's width profile.

The one owner of the file: `CrackMeasurement` is its typed record, `write_record`
writes it and `read_record` / `load_record` / `load_all` read it back; every
consumer (monitoring, viewer, evaluation) goes through them. The format
(docs/site-folder.md, "cracks/"): widths in millimetres on the wall, positions in the
photo's pixels (OpenCV convention); `status` "failed" records keep the `reason` and
carry no width (`null`), never a made-up number; `format_version` FORMAT_VERSION.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from fortezza.formats import FORMAT_KEY, FormatError, read_versioned_json
from fortezza.io import atomic_write_json
from fortezza.site import SiteFolder, is_epoch_name

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
"""Version of cracks/<epoch>/<stem>.json this code writes and reads."""

REMEDY = "fortezza cracks SITE --force"


@dataclass(frozen=True, kw_only=True)
class WidthSample:
    s_mm: float
    """Distance along the crack from its first end, mm on the wall."""
    width_mm: float
    sigma_mm: float
    """One-sigma uncertainty of `width_mm`."""
    x_px: float
    y_px: float
    width_px: float | None = None
    """Width across the crack in the photo, px."""


@dataclass(frozen=True, kw_only=True)
class ReferenceEntry:
    """The metric reference (marker or chessboard) the widths are scaled by."""

    kind: str
    """"aruco" or "chessboard"."""
    id: int | None
    corners_px: np.ndarray
    """(4, 2) px, OpenCV convention."""
    side_px: float
    obliquity_deg: float
    H_plane_px: np.ndarray
    """(3, 3) homography: homogeneous pixels → mm on the marker plane."""


@dataclass(frozen=True, kw_only=True)
class CrackMeasurement:
    """One close-up's measurement (a `cracks/<epoch>/<stem>.json` file)."""

    photo: str
    """Path of the close-up relative to the site folder."""
    epoch: str
    crack: str | None
    """Crack id in site.toml (None when the site names no hairline crack)."""
    status: Literal["ok", "failed"]
    reason: str
    gsd_mm_per_px: float | None
    width_profile: tuple[WidthSample, ...]
    max_width_mm: float | None
    max_at_px: tuple[float, float] | None
    mean_width_mm: float | None
    exceeds_limit: bool | None
    limit_mm: float | None
    overlay: str | None
    """Overlay PNG relative to the site folder."""
    max_sigma_mm: float | None = None
    """One-sigma uncertainty of `max_width_mm` (ok records)."""
    marker: ReferenceEntry | None = None
    floor: float | None = None
    """Intensity of the crack's gap used for the sub-pixel fits (linear light from
    resolved stations, else grey levels of the single-profile fits)."""
    floor_from: str | None = None
    """"resolved stations", or "calibrated contrast (...)" when no station was
    resolved (`single.crack_width` per station); "assumed" in older records."""
    blur_px: float | None = None
    crack_length_mm: float | None = None
    undistortion: str = ""
    """"undistorted (<calibration source>)" or "not undistorted: <why>" ("" in
    records written before lens undistortion)."""
    path: Path | None = None
    """The file it was read from (None for a record not read from a file)."""


def record_json(r: CrackMeasurement) -> dict[str, Any]:
    """The JSON object of the record (numpy arrays left to `dumps_json`)."""
    out: dict[str, Any] = {
        FORMAT_KEY: FORMAT_VERSION,
        "photo": r.photo,
        "epoch": r.epoch,
        "crack": r.crack,
        "status": r.status,
        "reason": r.reason,
        "gsd_mm_per_px": r.gsd_mm_per_px,
        "width_profile": [
            {
                "s_mm": s.s_mm,
                "width_mm": s.width_mm,
                "sigma_mm": s.sigma_mm,
                "x_px": s.x_px,
                "y_px": s.y_px,
                **({} if s.width_px is None else {"width_px": s.width_px}),
            }
            for s in r.width_profile
        ],
        "max_width_mm": r.max_width_mm,
    }
    if r.status == "ok":
        out["max_sigma_mm"] = r.max_sigma_mm
    out |= {
        "max_at_px": None if r.max_at_px is None else list(r.max_at_px),
        "mean_width_mm": r.mean_width_mm,
        "exceeds_limit": r.exceeds_limit,
        "limit_mm": r.limit_mm,
        "overlay": r.overlay,
        "undistortion": r.undistortion,
    }
    if r.status == "ok":
        m = r.marker
        out |= {
            "marker": None
            if m is None
            else {
                "kind": m.kind,
                "id": m.id,
                "corners_px": m.corners_px,
                "side_px": m.side_px,
                "obliquity_deg": m.obliquity_deg,
                "H_plane_px": m.H_plane_px,
            },
            "floor": r.floor,
            "floor_from": r.floor_from,
            "blur_px": r.blur_px,
            "crack_length_mm": r.crack_length_mm,
        }
    return out


def record_path(site: SiteFolder, epoch: str, photo: Path) -> Path:
    return site.cracks_dir / epoch / f"{photo.stem}.json"


def write_record(path: Path, r: CrackMeasurement) -> None:
    """Write the record atomically to `path` (`record_path` in a site)."""
    atomic_write_json(path, record_json(r))


def _f(v: Any) -> float | None:
    return None if v is None else float(v)


def _reference(m: dict[str, Any] | None) -> ReferenceEntry | None:
    if m is None:
        return None
    return ReferenceEntry(
        kind=str(m["kind"]),
        id=None if m.get("id") is None else int(m["id"]),
        corners_px=np.asarray(m["corners_px"], dtype=float).reshape(4, 2),
        side_px=float(m["side_px"]),
        obliquity_deg=float(m["obliquity_deg"]),
        H_plane_px=np.asarray(m["H_plane_px"], dtype=float).reshape(3, 3),
    )


def parse_record(data: dict[str, Any], *, path: Path | None = None) -> CrackMeasurement:
    """The record of the file's JSON object (KeyError/TypeError/ValueError if malformed)."""
    at = data.get("max_at_px")
    exceeds = data.get("exceeds_limit")
    return CrackMeasurement(
        photo=str(data["photo"]),
        epoch=str(data.get("epoch") or (path.parent.name if path else "")),
        crack=None if data.get("crack") is None else str(data["crack"]),
        status="ok" if data["status"] == "ok" else "failed",
        reason=str(data.get("reason") or ""),
        gsd_mm_per_px=_f(data.get("gsd_mm_per_px")),
        width_profile=tuple(
            WidthSample(
                s_mm=float(p["s_mm"]),
                width_mm=float(p["width_mm"]),
                sigma_mm=float(p["sigma_mm"]),
                x_px=float(p["x_px"]),
                y_px=float(p["y_px"]),
                width_px=_f(p.get("width_px")),
            )
            for p in data.get("width_profile") or []
        ),
        max_width_mm=_f(data.get("max_width_mm")),
        max_at_px=(float(at[0]), float(at[1])) if at else None,
        mean_width_mm=_f(data.get("mean_width_mm")),
        exceeds_limit=None if exceeds is None else bool(exceeds),
        limit_mm=_f(data.get("limit_mm")),
        overlay=data.get("overlay"),
        max_sigma_mm=_f(data.get("max_sigma_mm")),
        marker=_reference(data.get("marker")),
        floor=_f(data.get("floor")),
        floor_from=data.get("floor_from"),
        blur_px=_f(data.get("blur_px")),
        crack_length_mm=_f(data.get("crack_length_mm")),
        undistortion=str(data.get("undistortion") or ""),
        path=path,
    )


def read_record(path: Path) -> CrackMeasurement:
    """The record in `path`.

    Raises:
        FileNotFoundError: no such file.
        FormatError: unreadable, malformed, or of another format version.
    """
    path = Path(path)
    data = read_versioned_json(
        path, version=FORMAT_VERSION, what="one close-up's widths", remedy=REMEDY
    )
    try:
        return parse_record(data, path=path)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise FormatError(f"{path}: malformed crack record ({type(e).__name__}: {e})") from None


def load_record(path: Path) -> CrackMeasurement | None:
    """One record, or None (with a warning) when the file is missing or unreadable."""
    try:
        return read_record(path)
    except FileNotFoundError:
        return None
    except FormatError as e:
        logger.warning("%s; skipped", e)
        return None


def load_all(site: SiteFolder, *, warnings: list[str] | None = None) -> list[CrackMeasurement]:
    """Every close-up measurement of the site, oldest epoch first, then by photo.

    A file that cannot be read is left out with a warning (appended to `warnings`
    when given).
    """
    out: list[CrackMeasurement] = []
    for path in record_files(site):
        try:
            out.append(read_record(path))
        except FormatError as e:
            logger.warning("%s; skipped", e)
            if warnings is not None:
                warnings.append(f"{e}; skipped")
    return out


def record_files(site: SiteFolder) -> list[Path]:
    """The cracks/<YYYY-MM-DD>/*.json files of the site, oldest epoch first, then by name."""
    if not site.cracks_dir.is_dir():
        return []
    epochs = sorted(p for p in site.cracks_dir.iterdir() if p.is_dir() and is_epoch_name(p.name))
    return [path for d in epochs for path in sorted(d.glob("*.json"))]
