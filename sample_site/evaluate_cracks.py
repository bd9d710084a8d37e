"""Fine-crack widths against the sample site's truth (`ground_truth/closeups.json`).

For every close-up and every segment of the hairline crack whose true width is one
of the study's (0.127, 0.227, 0.308 mm; the others are reported too) the estimate
is the median of the width stations inside the segment's core (its middle, away
from width steps), compared with the true width; the Kye et al. (2021) baseline is
run on the same photo in the same run (chessboard GSD from Harris corners; median
filter, Otsu, area filter, whole-pixel count across the crack inside the segment's
region, as an operator would select it). Headline figures:

- worst error where ≥ 3 px span the crack, and where 1.5–3 px do (ours, baseline;
  fronto-parallel close-ups, and ours on the oblique ones);
- effective distance per focal length and width: the farthest distance up to which
  every close-up is within 10 % (ours, baseline) and their ratio.

This is the only module that reads the close-ups' ground truth.
"""

from __future__ import annotations

import json
import logging
from typing import Any

import cv2
import numpy as np

from fortezza.errors import UserError
from fortezza.site import SiteFolder
from overlays.cracks.io import CrackMeasurement, load_record, record_path

logger = logging.getLogger(__name__)

STUDY_WIDTHS_MM = (0.127, 0.227, 0.308)


def segment_estimate(
    seg: dict[str, Any], stations_xy: np.ndarray, widths_mm: np.ndarray
) -> tuple[float, int]:
    """(median width of the stations in the segment's core, count); NaN if none."""
    if len(stations_xy) == 0:
        return float("nan"), 0
    cl = np.asarray(seg["centerline_px"], float)
    t = np.linspace(0, len(cl) - 1, 200)
    dense = np.column_stack([np.interp(t, np.arange(len(cl)), cl[:, k]) for k in range(2)])
    d = np.linalg.norm(stations_xy[:, None, :] - dense[None], axis=2)
    nearest = d.argmin(axis=1)
    dist = d.min(axis=1)
    sel = (dist < 0.5 * seg["width_px"] + 3.0) & (nearest > 2) & (nearest < len(dense) - 3)
    if not sel.any():
        return float("nan"), 0
    return float(np.median(widths_mm[sel])), int(sel.sum())


def baseline_roi(seg: dict[str, Any]) -> tuple[int, int, int, int]:
    """The crack region an operator would draw around a segment (its core, with a
    margin of 3 widths or 10 px across)."""
    cl = np.asarray(seg["centerline_px"], float)
    m = max(10.0, 3.0 * seg["width_px"])
    return (
        int(np.floor(cl[:, 0].min() - m)),
        int(np.floor(cl[:, 1].min())),
        int(np.ceil(cl[:, 0].max() + m)),
        int(np.ceil(cl[:, 1].max())),
    )


def score_image(
    image: np.ndarray, truth: dict[str, Any], record: CrackMeasurement | None
) -> list[dict[str, Any]]:
    """One row per crack segment: truth, our estimate, the baseline's, errors (%)."""
    from overlays.cracks.baseline import kye_gsd, kye_width

    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    gsd_kye = kye_gsd(gray, square_mm=truth["chessboard"]["square_mm"])
    ok = record is not None and record.status == "ok"
    prof = record.width_profile if record is not None and ok else ()
    xy = np.array([[p.x_px, p.y_px] for p in prof]).reshape(-1, 2)
    w = np.array([p.width_mm for p in prof])
    rows = []
    for seg in truth["segments"]:
        est, n = segment_estimate(seg, xy, w) if ok else (float("nan"), 0)
        kye = kye_width(gray, baseline_roi(seg), gsd_mm_per_px=gsd_kye)
        true = seg["width_mm"]
        rows.append(
            {
                "focal_mm": truth["focal_mm"],
                "distance_m": truth["distance_m"],
                "tilt_deg": truth["tilt_deg"],
                "width_mm": true,
                "gsd_mm_per_px": seg["gsd_mm_per_px"],
                "width_px": seg["width_px"],
                "estimate_mm": est,
                "n_stations": n,
                "error_pct": 100.0 * (est / true - 1.0) if np.isfinite(est) else float("nan"),
                "gsd_ours_mm_per_px": record.gsd_mm_per_px if record is not None and ok else None,
                "baseline_gsd_mm_per_px": kye.gsd_mm_per_px,
                "baseline_px": kye.width_px,
                "baseline_mm": kye.width_mm,
                "baseline_error_pct": 100.0 * (kye.width_mm / true - 1.0)
                if kye.ok
                else float("nan"),
                "status": record.status if record is not None else "missing",
            }
        )
    return rows


def _worst(rows: list[dict[str, Any]], key: str, lo_px: float, hi_px: float) -> float:
    """Largest |error| among the rows with lo ≤ pixels < hi that have an estimate."""
    vals = [abs(r[key]) for r in rows if lo_px <= r["width_px"] < hi_px and np.isfinite(r[key])]
    return float(max(vals)) if vals else float("nan")


def _missed(rows: list[dict[str, Any]], key: str, lo_px: float) -> int:
    """Rows with at least lo pixels across the crack and no estimate."""
    return sum(1 for r in rows if r["width_px"] >= lo_px and not np.isfinite(r[key]))


def effective_distances(
    rows: list[dict[str, Any]], key: str, tol_pct: float = 10.0
) -> dict[str, float]:
    """{"f50/0.308": farthest distance up to which every shot is within tol}, fronto shots."""
    out: dict[str, float] = {}
    fronto = [r for r in rows if r["tilt_deg"] == 0]
    for f in sorted({r["focal_mm"] for r in fronto}):
        for wmm in STUDY_WIDTHS_MM:
            rs = sorted(
                (r for r in fronto if r["focal_mm"] == f and r["width_mm"] == wmm),
                key=lambda r: r["distance_m"],
            )
            best = float("nan")
            for r in rs:
                if not (np.isfinite(r[key]) and abs(r[key]) <= tol_pct):
                    break
                best = r["distance_m"]
            out[f"f{f:g}/{wmm:g}"] = best
    return out


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Headline figures of a list of `score_image` rows."""
    study = [r for r in rows if r["width_mm"] in STUDY_WIDTHS_MM]
    ours = effective_distances(study, "error_pct")
    base = effective_distances(study, "baseline_error_pct")
    ratios = [
        ours[k] / base[k]
        for k in ours
        if np.isfinite(ours[k]) and np.isfinite(base[k]) and base[k] > 0
    ]
    return {
        "worst_error_pct_ge_3px": _worst(rows, "error_pct", 3.0, np.inf),
        "worst_error_pct_1p5_to_3px": _worst(rows, "error_pct", 1.5, 3.0),
        "baseline_worst_error_pct_ge_3px": _worst(rows, "baseline_error_pct", 3.0, np.inf),
        "baseline_worst_error_pct_1p5_to_3px": _worst(rows, "baseline_error_pct", 1.5, 3.0),
        "n_missed_ge_1p5px": _missed(rows, "error_pct", 1.5),
        "baseline_n_missed_ge_1p5px": _missed(rows, "baseline_error_pct", 1.5),
        "effective_distance_m": ours,
        "baseline_effective_distance_m": base,
        "min_effective_distance_ratio": float(min(ratios)) if ratios else float("nan"),
    }


def evaluate(site: SiteFolder) -> dict[str, Any]:
    """Score `cracks/` against `ground_truth/closeups.json` (see the module docstring)."""
    gt_path = site.ground_truth_dir / "closeups.json"
    if not gt_path.is_file():
        raise UserError("no close-ups in this sample site (ground_truth/closeups.json is absent)")
    gt = json.loads(gt_path.read_text(encoding="utf-8"))
    rows: list[dict[str, Any]] = []
    n_failed = 0
    for rel, truth in gt["images"].items():
        photo = site.root / rel
        record = load_record(record_path(site, truth["epoch"], photo))
        if record is None or record.status != "ok":
            n_failed += 1
        image = cv2.imread(str(photo), cv2.IMREAD_COLOR)
        if image is None:
            raise UserError(f"{photo}: close-up missing or unreadable")
        for r in score_image(image, truth, record):
            rows.append({"photo": rel, **r})
    fronto = [r for r in rows if r["tilt_deg"] == 0]
    oblique = [r for r in rows if r["tilt_deg"] != 0]
    return {
        **summarise(fronto),
        # Oblique close-ups: ours only (the baseline assumes a fronto-parallel photo).
        "oblique_worst_error_pct_ge_3px": _worst(oblique, "error_pct", 3.0, np.inf),
        "oblique_worst_error_pct_1p5_to_3px": _worst(oblique, "error_pct", 1.5, 3.0),
        "oblique_n_missed_ge_1p5px": _missed(oblique, "error_pct", 1.5),
        "n_images": len(gt["images"]),
        "n_not_measured": n_failed,
        "rows": rows,
    }
