"""The records of what `fortezza reconstruct` writes: `reports/reconstruct.json`'s
body and model/'s JSON sidecars, each read back here (the one place their format is
defined; `reconstruct.pipeline` writes them, `reconstruct.import_model` writes the
report of an imported model, and the exports read `model/transform.json`)."""

from __future__ import annotations

import dataclasses
import inspect
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from fortezza.site import SiteFolder
from reconstruct.images import GpsFix, PhotoInfo

_T = TypeVar("_T")


@dataclass(frozen=True, kw_only=True)
class ReconstructReport:
    """The body of `reports/reconstruct.json` (after the header of `SiteFolder.write_report`)."""

    epoch: str
    images_total: int
    images_readable: int
    images_registered: int
    images_skipped: list[dict[str, str]]
    """[{"name", "reason"}] of the files that could not be read."""
    images_unregistered: list[str]
    working_size_px: int
    matching: str
    mapper: str
    n_models: int
    intrinsics_source: list[str]
    mean_reprojection_px: float | None
    """Full-size pixels, model/sparse."""
    points: int
    dense_method: str
    voxel_m: float
    mesh_faces_full: int
    mesh_faces: int
    texture_px: list[int]
    """[width, height]."""
    texture_charts: int
    textured_fraction: float
    scale_source: str
    scale_error_pct: float | None
    scale_markers: list[int]
    notes: list[str]
    ran: list[str]
    """Sub-steps redone by the run that wrote the report."""
    seconds: dict[str, float]
    matching_reason: str | None = None
    """Why that matching was chosen (photo count, GPS); None for an imported model or
    one matched before the reason was recorded."""
    pairs_verified: int | None = None
    """Image pairs with a verified two-view geometry."""
    groups_bridged: int | None = None
    """Groups of photos the pairing left apart and the step bridged (0: none)."""

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ReconstructReport | None:
        """The report read back; None when it lacks a field (written by an older version)."""
        fields = dataclasses.fields(cls)
        required = [f.name for f in fields if f.default is dataclasses.MISSING]
        if any(n not in data for n in required):
            return None
        return cls(**{f.name: data[f.name] for f in fields if f.name in data})


# --- what the sub-steps write beside their outputs, read back by the next ones -------


@dataclass(frozen=True, kw_only=True)
class PhotoSet:
    """model/work/images.json: the readable photos of the epoch and those skipped."""

    photos: tuple[PhotoInfo, ...]
    skipped: tuple[tuple[str, str], ...]
    """(name, reason) of the files that could not be read."""

    def to_json(self) -> dict[str, Any]:
        return {
            "photos": [dataclasses.asdict(p) for p in self.photos],
            "skipped": [{"name": n, "reason": r} for n, r in self.skipped],
        }

    @classmethod
    def load(cls, path: Path) -> PhotoSet:
        data = json.loads(path.read_text())
        photos = []
        for p in data["photos"]:
            gps = GpsFix(**p.pop("gps")) if p.get("gps") else None
            p.pop("gps", None)
            photos.append(PhotoInfo(**p, gps=gps))
        return cls(
            photos=tuple(photos), skipped=tuple((s["name"], s["reason"]) for s in data["skipped"])
        )


@dataclass(frozen=True, kw_only=True)
class SfmInfo:
    """model/work/sfm.json."""

    matching: str
    n_models: int
    unregistered: list[str]
    seconds: dict[str, float]
    mean_reprojection_px_work: float
    matching_reason: str | None = None
    """None in a sidecar written before it was recorded (the model is the same)."""
    pairs_verified: int | None = None
    groups_bridged: int | None = None


@dataclass(frozen=True, kw_only=True)
class ScaleInfo:
    """The fields of model/transform.json the report needs (the Sim3 itself is
    `scale.SiteTransform.to_json`)."""

    source: str
    scale_error_pct: float | None
    markers: list[dict[str, Any]]
    notes: list[str]
    mean_reprojection_px: float | None


@dataclass(frozen=True, kw_only=True)
class DenseInfo:
    """model/dense/dense.json."""

    voxel_m: float
    n_pairs: int
    n_depth_px: int
    method: str
    raw_faces: int
    fused_points: int | None = None
    """Points fused from the depth maps (patchmatch)."""
    holes: list[str] | None = None
    """Photos left without depth, with the reason (patchmatch)."""


@dataclass(frozen=True, kw_only=True)
class TextureInfo:
    """model/work/texture.json."""

    n_charts: int
    texture_px: list[int]
    """[width, height]."""
    textured_fraction: float
    faces: int


def load_sidecar(record: Callable[..., _T], path: Path) -> _T:
    """The `record` dataclass from the JSON sidecar at `path` (its fields by name)."""
    data = json.loads(path.read_text())
    return record(**{name: data.get(name) for name in inspect.signature(record).parameters})


def load_scale_info(site: SiteFolder) -> ScaleInfo:
    """What `model/transform.json` says of the model's frame (for other steps: the
    exports ask whether the frame is tied to the site's origin)."""
    return load_sidecar(ScaleInfo, site.model_dir / "transform.json")
