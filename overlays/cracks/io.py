"""`cracks/<epoch>/<photo stem>.json`: one close-up's width profile, and its loader.

The format (docs/site-folder.md, "cracks/"): widths in millimetres on the wall,
positions in the photo's pixels (OpenCV convention); `status` "failed" records keep
the `reason` and carry no width (`null`), never a made-up number.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from fortezza.site import SiteFolder, is_epoch_name

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1


@dataclass(frozen=True, kw_only=True)
class WidthSample:
    s_mm: float
    """Distance along the crack from its first end, mm on the wall."""
    width_mm: float
    sigma_mm: float
    """One-sigma uncertainty of `width_mm`."""
    x_px: float
    y_px: float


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
    path: Path
    """The JSON file itself."""
    extra: dict[str, Any]
    """Everything else in the record (marker, floor, blur...)."""


def record_path(site: SiteFolder, epoch: str, photo: Path) -> Path:
    return site.cracks_dir / epoch / f"{photo.stem}.json"


def _parse(path: Path, data: dict[str, Any]) -> CrackMeasurement:
    prof = tuple(
        WidthSample(
            s_mm=float(p["s_mm"]),
            width_mm=float(p["width_mm"]),
            sigma_mm=float(p["sigma_mm"]),
            x_px=float(p["x_px"]),
            y_px=float(p["y_px"]),
        )
        for p in data.get("width_profile") or []
    )
    known = {
        "photo", "epoch", "crack", "status", "reason", "gsd_mm_per_px", "width_profile",
        "max_width_mm", "max_at_px", "mean_width_mm", "exceeds_limit", "limit_mm", "overlay",
    }  # fmt: skip
    at = data.get("max_at_px")
    return CrackMeasurement(
        photo=str(data.get("photo", "")),
        epoch=str(data.get("epoch") or path.parent.name),
        crack=data.get("crack"),
        status="ok" if data.get("status") == "ok" else "failed",
        reason=str(data.get("reason") or ""),
        gsd_mm_per_px=data.get("gsd_mm_per_px"),
        width_profile=prof,
        max_width_mm=data.get("max_width_mm"),
        max_at_px=(float(at[0]), float(at[1])) if at else None,
        mean_width_mm=data.get("mean_width_mm"),
        exceeds_limit=data.get("exceeds_limit"),
        limit_mm=data.get("limit_mm"),
        overlay=data.get("overlay"),
        path=path,
        extra={k: v for k, v in data.items() if k not in known},
    )


def load_record(path: Path) -> CrackMeasurement | None:
    """One record, or None (with a warning) when the file is unreadable."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        return _parse(Path(path), data)
    except (OSError, ValueError, KeyError, TypeError) as e:
        logger.warning("%s: unreadable crack record (%s), skipped", path, e)
        return None


def load_all(site: SiteFolder) -> list[CrackMeasurement]:
    """Every close-up measurement of the site, oldest epoch first, then by photo."""
    out: list[CrackMeasurement] = []
    if not site.cracks_dir.is_dir():
        return out
    for d in sorted(p for p in site.cracks_dir.iterdir() if p.is_dir() and is_epoch_name(p.name)):
        for path in sorted(d.glob("*.json")):
            rec = load_record(path)
            if rec is not None:
                out.append(rec)
    return out
