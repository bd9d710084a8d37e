"""`markers/<epoch>.json`: the marker map and crack measures of one epoch.

The one owner of the file: `EpochMarkers` is its typed record, `write_epoch` writes
it and `read_epoch` / `load_epoch` / `load_all` read it back; every consumer
(monitoring, missions, viewer, evaluation, benches) goes through them. The format
(docs/site-folder.md, "markers/"): geometry in the site frame in metres (`*_m`),
measures in millimetres (`*_mm`), rotations in degrees; `null` for what could not
be computed; `format_version` FORMAT_VERSION, bumped whenever the content changes
meaning (a file of another version is refused with a message saying what to do).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from fortezza.formats import FORMAT_KEY, FormatError, read_versioned_json
from fortezza.io import atomic_write_json
from fortezza.site import SiteFolder, is_epoch_name
from overlays.markers.register import marker_corners

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
"""Version of markers/<epoch>.json this code writes and reads."""

REMEDY = "fortezza markers SITE --force"

Status = Literal["ok", "n.a."]
RelativeTo = Literal["stable block", "reference marker"]


@dataclass(frozen=True, kw_only=True)
class MarkerPose:
    """A marker located in the site frame (from a marker map or surveyed corners)."""

    id: int
    center_site_m: np.ndarray
    """(3,) metres, site frame."""
    normal_site: np.ndarray
    """(3,) unit vector: the marker's z axis (outward normal of the wall), site frame."""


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
    reproj_px: float | None
    """RMS corner reprojection error, px."""

    @classmethod
    def from_pose(
        cls,
        *,
        id: int,
        size_m: float,
        T_site_marker: np.ndarray,
        center_cov_mm2: np.ndarray,
        n_images: int,
        reproj_px: float | None,
    ) -> MarkerEntry:
        """The entry of a marker of side `size_m` at pose `T_site_marker` (corners and
        centre follow from them)."""
        T = np.asarray(T_site_marker, dtype=float)
        return cls(
            id=id,
            size_m=size_m,
            corners_site_m=marker_corners(T, size_m),
            center_site_m=T[:3, 3],
            T_site_marker=T,
            center_cov_mm2=np.asarray(center_cov_mm2, dtype=float),
            n_images=n_images,
            reproj_px=reproj_px,
        )

    @property
    def pose(self) -> MarkerPose:
        n = self.T_site_marker[:3, 2]
        norm = float(np.linalg.norm(n))
        return MarkerPose(
            id=self.id,
            center_site_m=self.center_site_m,
            normal_site=n / (norm if norm > 0 else 1.0),
        )


@dataclass(frozen=True, kw_only=True)
class ByDistance:
    distance_m: float
    """Median camera-to-pair distance of the group of photos, metres."""
    n_images: int
    distance_mm: float | None
    distance_sigma_mm: float | None


@dataclass(frozen=True, kw_only=True)
class CrackFrameAxes:
    """The crack frame a pair's displacement is decomposed in: unit vectors, site frame."""

    opening: np.ndarray
    sliding: np.ndarray
    normal: np.ndarray


Vec3 = tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class PairEntry:
    id: str
    crack: str
    markers: tuple[int, int]
    """(reference, moving)."""
    distance_mm: float | None
    distance_sigma_mm: float | None
    delta_distance_mm: float | None
    delta_distance_sigma_mm: float | None
    opening_mm: float | None
    sliding_mm: float | None
    out_of_plane_mm: float | None
    displacement_sigma_mm: Vec3 | None
    rotation_deg: Vec3 | None
    """Change of relative rotation vs the reference epoch, about the crack frame's
    (opening, sliding, normal) axes."""
    rotation_sigma_deg: Vec3 | None
    by_distance: tuple[ByDistance, ...] = ()
    relative_to: RelativeTo | None = None
    """What the displacement is relative to (None when the pair is not measured)."""
    crack_frame: CrackFrameAxes | None = None
    pose_cov: np.ndarray | None = None
    """(12, 12) joint covariance of the two marker poses ([δrot, t] each, site axes)."""
    scale_change_sigma: float | None = None
    """σ of the relative scale change between this epoch's map and the reference's
    that the camera's response leaves (a common edge shift), carried in the σ of
    Δdistance and the displacement (`measures._with_scale`); None at the reference
    epoch or where it was not measured."""
    reason: str | None = None
    """Why the measures are null, if they are."""

    @classmethod
    def unmeasured(cls, *, id: str, crack: str, markers: tuple[int, int], reason: str) -> PairEntry:
        """A pair whose measures are all null, for `reason`."""
        return cls(
            id=id,
            crack=crack,
            markers=markers,
            distance_mm=None,
            distance_sigma_mm=None,
            delta_distance_mm=None,
            delta_distance_sigma_mm=None,
            opening_mm=None,
            sliding_mm=None,
            out_of_plane_mm=None,
            displacement_sigma_mm=None,
            rotation_deg=None,
            rotation_sigma_deg=None,
            reason=reason,
        )


@dataclass(frozen=True, kw_only=True)
class RegistrationEntry:
    """How the epoch's map was put into the site frame (`register.py`)."""

    source: str
    """"surveyed markers", "model/sparse", "stable markers", "consensus", "none"."""
    markers: tuple[Any, ...]
    """Markers (or cameras, for model/sparse) the fit used."""
    residual_mm: float | None
    scale_ratio: float | None
    T_site_map: np.ndarray
    """(4, 4)."""


@dataclass(frozen=True, kw_only=True)
class PoseCovariance:
    """Joint pose covariance of every mapped marker, used by later epochs."""

    ids: tuple[int, ...]
    cov: np.ndarray
    """(6M, 6M): [δrot rad in the marker frame, t m in site axes] per marker of `ids`."""


@dataclass(frozen=True, kw_only=True)
class EpochMarkers:
    """The content of one markers/<epoch>.json."""

    epoch: str
    status: Status
    reason: str | None
    n_images: int
    n_images_used: int
    markers: tuple[MarkerEntry, ...] = ()
    pairs: tuple[PairEntry, ...] = ()
    unknown_ids: tuple[int, ...] = ()
    single_view_ids: tuple[int, ...] = ()
    warnings: tuple[str, ...] = ()
    registration: RegistrationEntry | None = None
    """None when the epoch is n.a."""
    sigma0: float | None = None
    """Bundle-adjustment variance factor (ok epochs)."""
    gauge_marker: int | None = None
    camera_sources: tuple[str, ...] = ()
    pose_cov_all: PoseCovariance | None = None
    sfm_triangulation: dict[str, Any] | None = None
    """Reference epoch only: the cross-check of `sfm_map.compare_maps` (docs/site-folder.md)."""
    tone: dict[str, dict[str, Any]] | None = None
    """Per camera: the tone curve the edges were fitted with (`reconstruct.tone`), as
    written (`tone_entries`: NaN is null)."""
    seconds: float | None = None

    def pair(self, pair_id: str) -> PairEntry | None:
        return next((p for p in self.pairs if p.id == pair_id), None)

    def marker(self, marker_id: int) -> MarkerEntry | None:
        return next((m for m in self.markers if m.id == marker_id), None)

    @property
    def poses(self) -> dict[int, MarkerPose]:
        """Centre and outward normal of every mapped marker, by id."""
        return {m.id: m.pose for m in self.markers}

    @classmethod
    def not_available(
        cls,
        epoch: str,
        reason: str,
        *,
        n_images: int = 0,
        unknown_ids: Sequence[int] = (),
        single_view_ids: Sequence[int] = (),
        warnings: Sequence[str] = (),
    ) -> EpochMarkers:
        """An "n.a." epoch: nothing could be measured, `reason` says why."""
        return cls(
            epoch=epoch,
            status="n.a.",
            reason=reason,
            n_images=n_images,
            n_images_used=0,
            unknown_ids=tuple(unknown_ids),
            single_view_ids=tuple(single_view_ids),
            warnings=tuple(warnings),
        )


# --- writing ----------------------------------------------------------------------------


def tone_entries(tone: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The per-camera tone terms of `observe_epoch` as the file holds them: NaN/inf,
    which JSON has not, become None (not measured)."""

    def clean(v: Any) -> Any:
        return None if isinstance(v, float) and not math.isfinite(v) else v

    return {cam: {k: clean(v) for k, v in t.items()} for cam, t in tone.items()}


def _marker_json(m: MarkerEntry) -> dict[str, Any]:
    return {
        "id": m.id,
        "size_m": m.size_m,
        "corners_site_m": m.corners_site_m,
        "center_site_m": m.center_site_m,
        "T_site_marker": m.T_site_marker,
        "center_cov_mm2": m.center_cov_mm2,
        "n_images": m.n_images,
        "reproj_px": m.reproj_px,
    }


def _pair_json(p: PairEntry) -> dict[str, Any]:
    out: dict[str, Any] = {"id": p.id, "crack": p.crack, "markers": list(p.markers)}
    if p.relative_to is not None:
        out["relative_to"] = p.relative_to
    out |= {
        "distance_mm": p.distance_mm,
        "distance_sigma_mm": p.distance_sigma_mm,
        "delta_distance_mm": p.delta_distance_mm,
        "delta_distance_sigma_mm": p.delta_distance_sigma_mm,
        "opening_mm": p.opening_mm,
        "sliding_mm": p.sliding_mm,
        "out_of_plane_mm": p.out_of_plane_mm,
        "displacement_sigma_mm": p.displacement_sigma_mm,
        "rotation_deg": p.rotation_deg,
        "rotation_sigma_deg": p.rotation_sigma_deg,
    }
    if p.crack_frame is not None:
        f = p.crack_frame
        out["crack_frame"] = {"opening": f.opening, "sliding": f.sliding, "normal": f.normal}
    out["by_distance"] = [
        {
            "distance_m": b.distance_m,
            "n_images": b.n_images,
            "distance_mm": b.distance_mm,
            "distance_sigma_mm": b.distance_sigma_mm,
        }
        for b in p.by_distance
    ]
    if p.pose_cov is not None:
        out["pose_cov"] = p.pose_cov
    if p.scale_change_sigma is not None:
        out["scale_change_sigma"] = p.scale_change_sigma
    out["reason"] = p.reason
    return out


def epoch_json(e: EpochMarkers) -> dict[str, Any]:
    """The JSON object of markers/<epoch>.json (numpy arrays left to `dumps_json`)."""
    reg = e.registration
    out: dict[str, Any] = {
        FORMAT_KEY: FORMAT_VERSION,
        "epoch": e.epoch,
        "status": e.status,
        "reason": e.reason,
        "n_images": e.n_images,
        "n_images_used": e.n_images_used,
        "markers": [_marker_json(m) for m in e.markers],
        "pairs": [_pair_json(p) for p in e.pairs],
        "unknown_ids": list(e.unknown_ids),
        "single_view_ids": list(e.single_view_ids),
        "warnings": list(e.warnings),
        "registration": {}
        if reg is None
        else {
            "source": reg.source,
            "markers": list(reg.markers),
            "residual_mm": reg.residual_mm,
            "scale_ratio": reg.scale_ratio,
            "T_site_map": reg.T_site_map,
        },
    }
    if e.status == "ok":
        out |= {
            "sigma0": e.sigma0,
            "gauge_marker": e.gauge_marker,
            "camera_sources": list(e.camera_sources),
        }
        if e.pose_cov_all is not None:
            out["pose_cov_all"] = {"ids": list(e.pose_cov_all.ids), "cov": e.pose_cov_all.cov}
    if e.sfm_triangulation is not None:
        out["sfm_triangulation"] = e.sfm_triangulation
    if e.tone is not None:
        out["tone"] = e.tone
    if e.seconds is not None:
        out["seconds"] = e.seconds
    return out


def epoch_path(site: SiteFolder, epoch: str) -> Path:
    return site.markers_dir / f"{epoch}.json"


def write_epoch(site: SiteFolder, e: EpochMarkers) -> Path:
    """Write markers/<epoch>.json atomically; returns its path."""
    path = epoch_path(site, e.epoch)
    atomic_write_json(path, epoch_json(e))
    return path


# --- reading ----------------------------------------------------------------------------


def _f(v: Any) -> float | None:
    return None if v is None else float(v)


def _vec3(v: Any) -> Vec3 | None:
    if v is None:
        return None
    x, y, z = (float(c) for c in v)
    return (x, y, z)


def _arr(v: Any, shape: tuple[int, ...]) -> np.ndarray:
    return np.asarray(v, dtype=float).reshape(shape)


def _marker(m: dict[str, Any]) -> MarkerEntry:
    return MarkerEntry(
        id=int(m["id"]),
        size_m=float(m["size_m"]),
        corners_site_m=_arr(m["corners_site_m"], (4, 3)),
        center_site_m=_arr(m["center_site_m"], (3,)),
        T_site_marker=_arr(m["T_site_marker"], (4, 4)),
        center_cov_mm2=_arr(m["center_cov_mm2"], (3, 3)),
        n_images=int(m["n_images"]),
        reproj_px=_f(m.get("reproj_px")),
    )


def _relative_to(v: Any) -> RelativeTo | None:
    if v is None or v in ("stable block", "reference marker"):
        return v
    raise ValueError(f"relative_to {v!r}")


def _pair(p: dict[str, Any]) -> PairEntry:
    frame = p.get("crack_frame")
    cov = p.get("pose_cov")
    return PairEntry(
        id=str(p["id"]),
        crack=str(p["crack"]),
        markers=(int(p["markers"][0]), int(p["markers"][1])),
        distance_mm=_f(p.get("distance_mm")),
        distance_sigma_mm=_f(p.get("distance_sigma_mm")),
        delta_distance_mm=_f(p.get("delta_distance_mm")),
        delta_distance_sigma_mm=_f(p.get("delta_distance_sigma_mm")),
        opening_mm=_f(p.get("opening_mm")),
        sliding_mm=_f(p.get("sliding_mm")),
        out_of_plane_mm=_f(p.get("out_of_plane_mm")),
        displacement_sigma_mm=_vec3(p.get("displacement_sigma_mm")),
        rotation_deg=_vec3(p.get("rotation_deg")),
        rotation_sigma_deg=_vec3(p.get("rotation_sigma_deg")),
        by_distance=tuple(
            ByDistance(
                distance_m=float(b["distance_m"]),
                n_images=int(b["n_images"]),
                distance_mm=_f(b.get("distance_mm")),
                distance_sigma_mm=_f(b.get("distance_sigma_mm")),
            )
            for b in p.get("by_distance") or []
        ),
        relative_to=_relative_to(p.get("relative_to")),
        crack_frame=None
        if frame is None
        else CrackFrameAxes(
            opening=_arr(frame["opening"], (3,)),
            sliding=_arr(frame["sliding"], (3,)),
            normal=_arr(frame["normal"], (3,)),
        ),
        pose_cov=None if cov is None else _arr(cov, (12, 12)),
        scale_change_sigma=_f(p.get("scale_change_sigma")),
        reason=p.get("reason"),
    )


def _registration(r: dict[str, Any]) -> RegistrationEntry | None:
    if not r:
        return None
    return RegistrationEntry(
        source=str(r["source"]),
        markers=tuple(r.get("markers") or ()),
        residual_mm=_f(r.get("residual_mm")),
        scale_ratio=_f(r.get("scale_ratio")),
        T_site_map=_arr(r["T_site_map"], (4, 4)),
    )


def parse_epoch(data: dict[str, Any]) -> EpochMarkers:
    """EpochMarkers from the file's JSON object (KeyError/TypeError/ValueError if malformed)."""
    status = data["status"]
    if status not in ("ok", "n.a."):
        raise ValueError(f"status {status!r}")
    allc = data.get("pose_cov_all")
    ids = tuple(int(i) for i in (allc or {}).get("ids", []))
    return EpochMarkers(
        epoch=str(data["epoch"]),
        status=status,
        reason=data.get("reason"),
        n_images=int(data.get("n_images", 0)),
        n_images_used=int(data.get("n_images_used", 0)),
        markers=tuple(_marker(m) for m in data.get("markers") or []),
        pairs=tuple(_pair(p) for p in data.get("pairs") or []),
        unknown_ids=tuple(int(i) for i in data.get("unknown_ids") or []),
        single_view_ids=tuple(int(i) for i in data.get("single_view_ids") or []),
        warnings=tuple(str(w) for w in data.get("warnings") or []),
        registration=_registration(data.get("registration") or {}),
        sigma0=_f(data.get("sigma0")),
        gauge_marker=None if data.get("gauge_marker") is None else int(data["gauge_marker"]),
        camera_sources=tuple(str(s) for s in data.get("camera_sources") or []),
        pose_cov_all=None
        if not allc or allc.get("cov") is None
        else PoseCovariance(ids=ids, cov=_arr(allc["cov"], (6 * len(ids), 6 * len(ids)))),
        sfm_triangulation=data.get("sfm_triangulation"),
        tone=data.get("tone"),
        seconds=_f(data.get("seconds")),
    )


def read_epoch(path: Path) -> EpochMarkers:
    """The record in `path`.

    Raises:
        FileNotFoundError: no such file.
        FormatError: unreadable, malformed, or of another format version.
    """
    data = read_versioned_json(
        path, version=FORMAT_VERSION, what="the marker map of one epoch", remedy=REMEDY
    )
    try:
        return parse_epoch(data)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise FormatError(f"{path}: malformed marker map ({type(e).__name__}: {e})") from None


def load_epoch(site: SiteFolder, epoch: str) -> EpochMarkers | None:
    """The epoch's markers, None when `fortezza markers` has not written it; a file
    that cannot be read gives an "n.a." epoch whose reason says why (and a warning)."""
    path = epoch_path(site, epoch)
    try:
        return read_epoch(path)
    except FileNotFoundError:
        return None
    except FormatError as e:
        logger.warning("%s", e)
        return EpochMarkers.not_available(epoch, str(e))


def epoch_files(site: SiteFolder) -> list[Path]:
    """The markers/<YYYY-MM-DD>.json files of the site, oldest first."""
    if not site.markers_dir.is_dir():
        return []
    return [p for p in sorted(site.markers_dir.glob("*.json")) if is_epoch_name(p.stem)]


def load_all(site: SiteFolder, *, warnings: list[str] | None = None) -> list[EpochMarkers]:
    """Every markers/<epoch>.json of the site, oldest first.

    warnings: when given, a file that cannot be read is left out and its message
    appended here (the monitor: one damaged epoch does not stop the others, nor
    is it stored as measured); without it such a file gives an "n.a." epoch.
    """
    out = []
    for path in epoch_files(site):
        if warnings is None:
            e = load_epoch(site, path.stem)
            if e is not None:
                out.append(e)
            continue
        try:
            out.append(read_epoch(path))
        except FormatError as err:
            logger.warning("%s; skipped", err)
            warnings.append(f"{err}; skipped")
    return out
