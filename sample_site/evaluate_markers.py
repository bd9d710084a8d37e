"""Accuracy of `fortezza markers` against the sample site's ground truth.

`evaluate(site)` reads `ground_truth/` (the only markers code that may) and the
step's `markers/<epoch>.json`, and returns the figures of issue #5: pair-distance
errors by camera distance, change-of-opening RMSE, rotation errors and the coverage
of the reported 95 % intervals. `evaluate_against(site, truth)` does the same from
explicit true poses (used by the benchmark on other scenes).

The true measures are computed with the same definitions as the step
(`overlays.markers.measures.true_measure`) from the true marker poses, so the
comparison is of numbers, not of conventions.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from typing import Any

import numpy as np

from fortezza.site import SiteFolder
from overlays.markers.io import EpochMarkers, load_all
from overlays.markers.measures import crack_frame, true_measure

logger = logging.getLogger(__name__)

Z95 = 1.959964
NOMINAL_DISTANCES_M = (3.0, 6.5, 9.0)


def _as_T(v: Any) -> np.ndarray:
    return np.asarray(v, float).reshape(4, 4)


def load_truth(site: SiteFolder) -> dict[str, dict[int, np.ndarray]]:
    """True T_site_marker per epoch and marker id, from ground_truth/markers.json."""
    path = site.ground_truth_dir / "markers.json"
    data = json.loads(path.read_text(encoding="utf-8"))
    epochs = data.get("epochs", data)
    out: dict[str, dict[int, np.ndarray]] = {}
    items: Iterable[tuple[Any, Any]] = (
        epochs.items() if isinstance(epochs, dict) else ((e["epoch"], e) for e in epochs)
    )
    for epoch, body in items:
        markers = body.get("markers", body) if isinstance(body, dict) else body
        pairs: Iterable[tuple[Any, Any]]
        if isinstance(markers, dict):
            pairs = markers.items()
        else:
            pairs = ((m["id"], m) for m in markers)
        out[str(epoch)] = {
            int(mid): _as_T(m["T_site_marker"] if isinstance(m, dict) else m) for mid, m in pairs
        }
    return out


def _nominal(distance_m: float) -> float:
    return min(NOMINAL_DISTANCES_M, key=lambda d: abs(d - distance_m))


def evaluate(site: SiteFolder) -> dict[str, Any]:
    """Accuracy figures of the markers step on a sample site (see module doc)."""
    return evaluate_against(site, load_truth(site))


def evaluate_against(
    site: SiteFolder,
    truth: dict[str, dict[int, np.ndarray]],
    epochs: list[EpochMarkers] | None = None,
) -> dict[str, Any]:
    cfg = site.load_config()
    epochs = epochs if epochs is not None else load_all(site)
    ref_epoch = site.reference_epoch(cfg)
    polylines = {c.id: c.polyline for c in cfg.cracks}
    rows: list[dict[str, Any]] = []
    z_all: list[float] = []
    z_parts: dict[str, list[float]] = {"distance": [], "by_distance": [], "changes": []}
    for e in epochs:
        if e.status != "ok" or e.epoch not in truth or ref_epoch not in truth:
            continue
        t_e, t_0 = truth[e.epoch], truth[ref_epoch]
        for p in e.pairs:
            a, b = p.markers
            if p.distance_mm is None or a not in t_e or b not in t_e:
                continue
            frame = crack_frame(t_0[a], t_0[b], polylines.get(p.crack, ()))
            tm = true_measure(t_e[a], t_e[b], t_0[a], t_0[b], frame)
            row: dict[str, Any] = {
                "epoch": e.epoch,
                "pair": p.id,
                "true_distance_mm": float(tm[0]),
                "distance_error_mm": p.distance_mm - tm[0],
                "distance_z": (p.distance_mm - tm[0]) / max(p.distance_sigma_mm or 0, 1e-9),
            }
            z_all.append(row["distance_z"])
            z_parts["distance"].append(row["distance_z"])
            if (
                e.epoch != ref_epoch
                and p.opening_mm is not None
                and p.displacement_sigma_mm is not None
            ):
                got = np.array([p.delta_distance_mm, p.opening_mm, p.sliding_mm, p.out_of_plane_mm])
                sig = np.array([p.delta_distance_sigma_mm, *p.displacement_sigma_mm])
                err = got - tm[1:5]
                rot_err = np.array(p.rotation_deg) - tm[5:8]
                rot_sig = np.array(p.rotation_sigma_deg)
                row |= {
                    "true_opening_mm": float(tm[2]),
                    "delta_distance_error_mm": float(err[0]),
                    "opening_error_mm": float(err[1]),
                    "sliding_error_mm": float(err[2]),
                    "out_of_plane_error_mm": float(err[3]),
                    "rotation_error_deg": rot_err.tolist(),
                }
                zc = list(err / np.maximum(sig, 1e-9)) + list(rot_err / np.maximum(rot_sig, 1e-9))
                z_all += zc
                z_parts["changes"] += zc
            row["by_distance"] = [
                {
                    "distance_m": bd.distance_m,
                    "nominal_m": _nominal(bd.distance_m),
                    "n_images": bd.n_images,
                    "error_mm": bd.distance_mm - tm[0],
                    "z": (bd.distance_mm - tm[0]) / max(bd.distance_sigma_mm or 0, 1e-9),
                }
                for bd in p.by_distance
                if bd.distance_mm is not None
            ]
            z_all += [g["z"] for g in row["by_distance"]]
            z_parts["by_distance"] += [g["z"] for g in row["by_distance"]]
            rows.append(row)
    out = summarize(rows, z_all)
    out["coverage_95_by_kind"] = {
        k: (float(np.mean(np.abs(v) < Z95)) if v else None) for k, v in z_parts.items()
    }
    return out


def summarize(rows: list[dict[str, Any]], z_all: list[float]) -> dict[str, Any]:
    def med_abs(v: list[float]) -> float | None:
        return float(np.median(np.abs(v))) if v else None

    def rmse(v: list[float]) -> float | None:
        return float(np.sqrt(np.mean(np.square(v)))) if v else None

    by_dist: dict[str, Any] = {}
    for nom in NOMINAL_DISTANCES_M:
        errs = [g["error_mm"] for r in rows for g in r["by_distance"] if g["nominal_m"] == nom]
        zs = [g["z"] for r in rows for g in r["by_distance"] if g["nominal_m"] == nom]
        by_dist[f"{nom:g}m"] = {
            "n": len(errs),
            "median_abs_error_mm": med_abs(errs),
            "mean_error_mm": float(np.mean(errs)) if errs else None,
            "coverage_95": float(np.mean(np.abs(zs) < Z95)) if zs else None,
        }
    dist_err = [r["distance_error_mm"] for r in rows]
    op = [r["opening_error_mm"] for r in rows if "opening_error_mm" in r]
    dd = [r["delta_distance_error_mm"] for r in rows if "delta_distance_error_mm" in r]
    rot = [np.abs(r["rotation_error_deg"]) for r in rows if "rotation_error_deg" in r]
    rot_flat = np.concatenate(rot).tolist() if rot else []
    z = np.abs(np.asarray(z_all, float))
    return {
        "n_pair_epochs": len(rows),
        "distance_all_photos": {
            "median_abs_error_mm": med_abs(dist_err),
            "max_abs_error_mm": float(np.max(np.abs(dist_err))) if dist_err else None,
        },
        "distance_by_camera_distance": by_dist,
        "delta_distance_rmse_mm": rmse(dd),
        "opening_change_rmse_mm": rmse(op),
        "sliding_change_rmse_mm": rmse(
            [r["sliding_error_mm"] for r in rows if "sliding_error_mm" in r]
        ),
        "out_of_plane_change_rmse_mm": rmse(
            [r["out_of_plane_error_mm"] for r in rows if "out_of_plane_error_mm" in r]
        ),
        "rotation_error_deg": {
            "median": float(np.median(rot_flat)) if rot_flat else None,
            "max": float(np.max(rot_flat)) if rot_flat else None,
            "about_normal_max": float(max(r[2] for r in rot)) if rot else None,
        },
        "coverage_95": float(np.mean(z < Z95)) if len(z) else None,
        "n_intervals": int(len(z)),
        "rows": rows,
    }


def detector_size_bias(
    site: SiteFolder, epoch: str, *, contrast: float, dictionary: str = "DICT_4X4_50"
) -> list[dict[str, Any]]:
    """Relative size error of the edge-fitted squares against the true corners
    projected with the true cameras (ground_truth/cameras.json, markers.json), per
    photo group and marker size: [{"group", "size_m", "side_px", "n",
    "size_bias", "size_bias_se"}] (size_bias = detected / true perimeter − 1)."""
    import cv2

    from reconstruct.detect import detect_markers

    cams = json.loads((site.ground_truth_dir / "cameras.json").read_text(encoding="utf-8"))
    truth = json.loads((site.ground_truth_dir / "markers.json").read_text(encoding="utf-8"))
    truth = truth.get("epochs", truth)[epoch]
    acc: dict[tuple[str, float], list[tuple[float, float]]] = {}
    for im in cams["images"]:
        if im["epoch"] != epoch:
            continue
        img = cv2.imread(str(site.root / im["path"]), cv2.IMREAD_GRAYSCALE)
        if img is None:
            continue
        K, dist = np.array(im["K"]), np.array(im["dist_opencv"], float)
        T = np.linalg.inv(np.array(im["T_site_camera"]))
        dets = detect_markers(img, dictionary, camera_matrix=K, dist_coeffs=dist, contrast=contrast)
        ids = [d.id for d in dets]
        for d in dets:
            t = truth.get(str(d.id))
            if t is None or not d.refined or ids.count(d.id) > 1:
                continue  # an id twice in a photo: the pipeline drops both too
            X = np.asarray(t["corners_site_m"]) @ T[:3, :3].T + T[:3, 3]
            p, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, dist)
            p = p.reshape(4, 2)
            per = lambda q: float(np.linalg.norm(q - np.roll(q, -1, 0), axis=1).sum())  # noqa: E731
            acc.setdefault((im["group"], float(t["size_m"])), []).append(
                (per(d.corners_px) / per(p) - 1, per(p) / 4)
            )
    rows = []
    for (group, size), v in sorted(acc.items()):
        b = np.array([x[0] for x in v])
        rows.append(
            {
                "group": group,
                "size_m": size,
                "side_px": float(np.median([x[1] for x in v])),
                "n": len(v),
                "size_bias": float(b.mean()),
                "size_bias_se": float(b.std(ddof=1) / np.sqrt(len(b))) if len(b) > 1 else None,
            }
        )
    return rows
