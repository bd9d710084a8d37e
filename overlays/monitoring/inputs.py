"""Readers of the other steps' outputs that the monitor loads: marker maps and crack widths.

The formats are the contracts of docs/site-folder.md (``markers/<epoch>.json``,
``cracks/<epoch>/<photo stem>.json``). They are read as plain JSON so that the
monitor keeps working whatever the producing step's in-memory classes look like;
a file that is not valid JSON, or lacks the fields the monitor needs, is
skipped with a warning naming the file (appended to `warnings` when given), as the
markers step's own loader does: one damaged epoch does not stop the monitoring of
the others.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fortezza.errors import UserError
from fortezza.site import SiteFolder, is_epoch_name

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class MarkerPose:
    """One mapped marker of an epoch (site frame, metres)."""

    id: int
    center_site_m: np.ndarray
    """(3,) float, metres, site frame."""
    normal_site: np.ndarray
    """(3,) unit vector: the marker's z axis (outward normal of the wall), site frame."""
    center_cov_mm2: np.ndarray | None = None
    """(3, 3) covariance of the centre, mm²."""


@dataclass(frozen=True, kw_only=True)
class EpochMarkers:
    """The content of one ``markers/<epoch>.json`` that the monitor uses."""

    epoch: str
    status: str
    path: Path
    markers: dict[int, MarkerPose] = field(default_factory=dict)
    pairs: list[dict[str, Any]] = field(default_factory=list)
    """Raw pair records (distance_mm, opening_mm, rotation_deg, ... see the contract)."""


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise UserError(f"{path}: not valid JSON (line {e.lineno}): {e.msg}") from None
    except UnicodeDecodeError:
        raise UserError(f"{path}: not a UTF-8 text file") from None


def _marker_pose(path: Path, m: dict[str, Any]) -> MarkerPose | None:
    try:
        mid = int(m["id"])
        if m.get("T_site_marker") is not None:
            T = np.asarray(m["T_site_marker"], dtype=float).reshape(4, 4)
            center = T[:3, 3] if m.get("center_site_m") is None else np.asarray(m["center_site_m"])
            normal = T[:3, 2]
        elif m.get("corners_site_m") is not None:
            c = np.asarray(m["corners_site_m"], dtype=float).reshape(4, 3)
            center = c.mean(axis=0)
            normal = np.cross(c[1] - c[0], c[0] - c[3])
        else:
            return None
        n = float(np.linalg.norm(normal))
        cov = m.get("center_cov_mm2")
        return MarkerPose(
            id=mid,
            center_site_m=np.asarray(center, dtype=float),
            normal_site=np.asarray(normal, dtype=float) / (n if n > 0 else 1.0),
            center_cov_mm2=None if cov is None else np.asarray(cov, dtype=float).reshape(3, 3),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{path}: malformed marker record {m.get('id', '?')}: {e}") from None


def _skip(e: UserError, warnings: list[str] | None) -> None:
    logger.warning("%s; skipped", e)
    if warnings is not None:
        warnings.append(f"{e}; skipped")


def load_marker_epochs(
    site: SiteFolder, *, warnings: list[str] | None = None
) -> list[EpochMarkers]:
    """Every ``markers/<epoch>.json``, oldest first (files not named by a date are
    skipped; unreadable ones too, with a warning)."""
    out = []
    if not site.markers_dir.is_dir():
        return out
    for path in sorted(site.markers_dir.glob("*.json")):
        if not is_epoch_name(path.stem):
            continue
        try:
            out.append(_epoch_markers(path))
        except UserError as e:
            _skip(e, warnings)
    return out


def _epoch_markers(path: Path) -> EpochMarkers:
    data = _read(path)
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a JSON object (a marker map of one epoch)")
    markers = {}
    for m in data.get("markers") or []:
        pose = _marker_pose(path, m)
        if pose is not None:
            markers[pose.id] = pose
    pairs = data.get("pairs") or []
    if not isinstance(pairs, list):
        raise UserError(f"{path}: 'pairs' should be a list")
    return EpochMarkers(
        epoch=str(data.get("epoch") or path.stem),
        status=str(data.get("status") or "ok"),
        path=path,
        markers=markers,
        pairs=[p for p in pairs if isinstance(p, dict) and "id" in p],
    )


def load_crack_measurements(
    site: SiteFolder, *, warnings: list[str] | None = None
) -> list[dict[str, Any]]:
    """Every ``cracks/<epoch>/*.json`` record (one close-up each), oldest epoch first.

    Each record gets ``"_path"`` (the file) added; records without ``crack`` are
    skipped with a warning.
    """
    out = []
    if not site.cracks_dir.is_dir():
        return out
    for d in sorted(p for p in site.cracks_dir.iterdir() if p.is_dir() and is_epoch_name(p.name)):
        for path in sorted(d.glob("*.json")):
            try:
                data = _read(path)
                if not isinstance(data, dict):
                    raise UserError(f"{path}: expected a JSON object (one close-up's widths)")
            except UserError as e:
                _skip(e, warnings)
                continue
            if not data.get("crack"):
                logger.warning("%s: no 'crack' id, skipped", path)
                continue
            data.setdefault("epoch", d.name)
            data["_path"] = path
            out.append(data)
    return out
