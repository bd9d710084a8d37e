"""`markers/<epoch>.json`: the marker map and crack measures of one epoch, and its loader.

The format (documented in docs/site-folder.md, "markers/"): lengths in the site
frame in metres for geometry (`*_m`), millimetres for measures (`*_mm`), degrees for
rotations; `null` for what could not be computed. Readers (monitoring, viewer) use
`load_epoch` / `load_all`, which validate and return typed objects; a file that
cannot be read is reported as an "n.a." epoch with the reason, never an exception.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from fortezza.site import SiteFolder

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1


@dataclass(frozen=True, kw_only=True)
class MarkerEntry:
    id: int
    size_m: float
    corners_site_m: np.ndarray
    """(4, 3) TL, TR, BR, BL, metres, site frame."""
    center_site_m: np.ndarray
    """(3,) metres, site frame."""
    T_site_marker: np.ndarray
    """(4, 4) marker frame → site frame."""
    center_cov_mm2: np.ndarray
    """(3, 3) covariance of the centre, mm², site frame (relative to the gauge)."""
    n_images: int
    reproj_px: float


@dataclass(frozen=True, kw_only=True)
class ByDistance:
    distance_m: float
    """Median camera-to-pair distance of the group of photos, metres."""
    n_images: int
    distance_mm: float | None
    distance_sigma_mm: float | None


@dataclass(frozen=True, kw_only=True)
class PairEntry:
    id: str
    crack: str
    markers: tuple[int, int]
    distance_mm: float | None
    distance_sigma_mm: float | None
    delta_distance_mm: float | None
    delta_distance_sigma_mm: float | None
    opening_mm: float | None
    sliding_mm: float | None
    out_of_plane_mm: float | None
    displacement_sigma_mm: tuple[float, float, float] | None
    rotation_deg: tuple[float, float, float] | None
    """Change of relative rotation vs the reference epoch, about the crack frame's
    (opening, sliding, normal) axes."""
    rotation_sigma_deg: tuple[float, float, float] | None
    by_distance: tuple[ByDistance, ...] = ()
    reason: str | None = None
    """Why the measures are null, if they are."""


@dataclass(frozen=True, kw_only=True)
class EpochMarkers:
    epoch: str
    status: Literal["ok", "n.a."]
    reason: str | None
    n_images: int
    n_images_used: int
    markers: tuple[MarkerEntry, ...] = ()
    pairs: tuple[PairEntry, ...] = ()
    unknown_ids: tuple[int, ...] = ()
    single_view_ids: tuple[int, ...] = ()
    warnings: tuple[str, ...] = ()
    registration: dict[str, Any] = field(default_factory=dict)

    def pair(self, pair_id: str) -> PairEntry | None:
        return next((p for p in self.pairs if p.id == pair_id), None)

    def marker(self, marker_id: int) -> MarkerEntry | None:
        return next((m for m in self.markers if m.id == marker_id), None)


def _tuple3(v) -> tuple[float, float, float] | None:
    return None if v is None else tuple(float(x) for x in v)  # type: ignore[return-value]


def _opt(v) -> float | None:
    return None if v is None else float(v)


def parse_epoch(data: dict[str, Any]) -> EpochMarkers:
    """EpochMarkers from the JSON object (raises KeyError/TypeError/ValueError if malformed)."""
    markers = tuple(
        MarkerEntry(
            id=int(m["id"]),
            size_m=float(m["size_m"]),
            corners_site_m=np.asarray(m["corners_site_m"], float).reshape(4, 3),
            center_site_m=np.asarray(m["center_site_m"], float).reshape(3),
            T_site_marker=np.asarray(m["T_site_marker"], float).reshape(4, 4),
            center_cov_mm2=np.asarray(m["center_cov_mm2"], float).reshape(3, 3),
            n_images=int(m["n_images"]),
            reproj_px=float(m["reproj_px"]),
        )
        for m in data.get("markers", [])
    )
    pairs = tuple(
        PairEntry(
            id=str(p["id"]),
            crack=str(p["crack"]),
            markers=(int(p["markers"][0]), int(p["markers"][1])),
            distance_mm=_opt(p.get("distance_mm")),
            distance_sigma_mm=_opt(p.get("distance_sigma_mm")),
            delta_distance_mm=_opt(p.get("delta_distance_mm")),
            delta_distance_sigma_mm=_opt(p.get("delta_distance_sigma_mm")),
            opening_mm=_opt(p.get("opening_mm")),
            sliding_mm=_opt(p.get("sliding_mm")),
            out_of_plane_mm=_opt(p.get("out_of_plane_mm")),
            displacement_sigma_mm=_tuple3(p.get("displacement_sigma_mm")),
            rotation_deg=_tuple3(p.get("rotation_deg")),
            rotation_sigma_deg=_tuple3(p.get("rotation_sigma_deg")),
            by_distance=tuple(
                ByDistance(
                    distance_m=float(b["distance_m"]),
                    n_images=int(b["n_images"]),
                    distance_mm=_opt(b.get("distance_mm")),
                    distance_sigma_mm=_opt(b.get("distance_sigma_mm")),
                )
                for b in p.get("by_distance", [])
            ),
            reason=p.get("reason"),
        )
        for p in data.get("pairs", [])
    )
    status = data["status"]
    if status not in ("ok", "n.a."):
        raise ValueError(f"status {status!r}")
    return EpochMarkers(
        epoch=str(data["epoch"]),
        status=status,
        reason=data.get("reason"),
        n_images=int(data.get("n_images", 0)),
        n_images_used=int(data.get("n_images_used", 0)),
        markers=markers,
        pairs=pairs,
        unknown_ids=tuple(int(i) for i in data.get("unknown_ids", [])),
        single_view_ids=tuple(int(i) for i in data.get("single_view_ids", [])),
        warnings=tuple(str(w) for w in data.get("warnings", [])),
        registration=dict(data.get("registration") or {}),
    )


def epoch_path(site: SiteFolder, epoch: str):
    return site.markers_dir / f"{epoch}.json"


def load_epoch(site: SiteFolder, epoch: str) -> EpochMarkers | None:
    """The epoch's markers, None when `fortezza markers` has not written it; a
    corrupt file gives an "n.a." epoch whose reason says so."""
    path = epoch_path(site, epoch)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, json.JSONDecodeError) as e:
        logger.warning("%s: unreadable (%s)", path, e)
        return EpochMarkers(
            epoch=epoch,
            status="n.a.",
            reason=f"unreadable {path.name}: {e}",
            n_images=0,
            n_images_used=0,
        )
    try:
        return parse_epoch(data)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        logger.warning("%s: malformed (%s)", path, e)
        return EpochMarkers(
            epoch=epoch,
            status="n.a.",
            reason=f"malformed {path.name}: {e}",
            n_images=0,
            n_images_used=0,
        )


def load_all(site: SiteFolder) -> list[EpochMarkers]:
    """Every markers/<epoch>.json of the site, oldest first (epochs without one are
    left out)."""
    if not site.markers_dir.is_dir():
        return []
    out = []
    for p in sorted(site.markers_dir.glob("*.json")):
        e = load_epoch(site, p.stem)
        if e is not None:
            out.append(e)
    return out
