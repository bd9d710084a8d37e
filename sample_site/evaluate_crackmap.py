"""The façade crack map (`cracks/map.json`) against the through crack's true centre line
(`ground_truth/scene.json`, ``crack_C1``: its centre on the wall every 2 cm of height,
site frame, and its gap width; the generator's crack path runs 0.3 m above the wall's
top, where there is no wall to see it on: the truth stops at the wall's height).

- **recall**: the share of the true centre line's length within `TOLERANCE_M` of a
  mapped polyline (3D distance; where the crack crosses the cordon, the truth runs on
  the wall behind it and the photos see it on the cordon's face, 0.12 m in front: that
  stretch counts as missed, and the map's points there as false);
- **false crack length**: the mapped length farther than `TOLERANCE_M` from the true
  centre line, per 10 m² of the wall the map covers (`CrackMap.covered_wall_m2`: the
  wall seen by at least two photos);
- **width**: the map's width over the true gap width at the nearest true point, median
  and quartiles, where the map is on the crack.

This is the only module that reads the through crack's ground truth for the map.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fortezza.errors import UserError
from fortezza.io import read_json
from fortezza.site import SiteFolder
from overlays.cracks.crackmap import CrackMap, load_map

TOLERANCE_M = 0.02
"""A true point is found, a mapped point is on the crack, within this distance, metres
(≈ 3 pixel footprints of the survey photos, 7 mm at 10 m)."""


def through_crack(site: SiteFolder) -> tuple[np.ndarray, np.ndarray]:
    """((N, 3) true centre line, site frame, metres; (N,) gap width, mm)."""
    path = site.ground_truth_dir / "scene.json"
    if not path.is_file():
        raise UserError(f"{path}: no scene truth in this sample site")
    scene = read_json(path)
    c = scene["crack_C1"]
    centre = np.asarray(c["centre_site_m"], float)
    gap = np.asarray(c["gap_width_mm"], float)
    on_wall = centre[:, 2] <= float(scene["wall"]["height_m"]) + 1e-6
    return centre[on_wall], gap[on_wall]


def resample(line: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(points every `step_m` along the polyline, the length each stands for)."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(np.ceil(s[-1] / step_m)) + 1)
    t = np.linspace(0.0, s[-1], n)
    pts = np.column_stack([np.interp(t, s, line[:, k]) for k in range(3)])
    return pts, np.full(n, s[-1] / n)


def distance_to_polylines(p: np.ndarray, lines: list[np.ndarray]) -> np.ndarray:
    """(N,) distance of each point to the nearest segment of any polyline."""
    best = np.full(len(p), np.inf)
    for line in lines:
        if len(line) < 2:
            continue
        a, ab = line[:-1], np.diff(line, axis=0)
        for i in range(0, len(p), 2000):
            q = p[i : i + 2000, None, :] - a[None]
            t = np.einsum("nkj,kj->nk", q, ab) / np.maximum((ab * ab).sum(1), 1e-12)
            d = np.linalg.norm(q - t.clip(0, 1)[..., None] * ab[None], axis=2).min(axis=1)
            best[i : i + 2000] = np.minimum(best[i : i + 2000], d)
    return best


def score(
    cmap: CrackMap, truth: np.ndarray, gap_mm: np.ndarray, *, tol_m: float = TOLERANCE_M
) -> dict[str, Any]:
    """Headline figures of a map against a true centre line (see the module docstring)."""
    lines = [c.points_site_m for c in cmap.cracks]
    tp, tw = resample(truth, 0.005)
    found = distance_to_polylines(tp, lines) <= tol_m if lines else np.zeros(len(tp), bool)
    true_len = float(tw.sum())
    false_m = 0.0
    ratios: list[np.ndarray] = []
    for c in cmap.cracks:
        p = c.points_site_m
        if len(p) < 2:
            continue
        mid = 0.5 * (p[1:] + p[:-1])
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        off = distance_to_polylines(mid, [truth]) > tol_m
        false_m += float(seg[off].sum())
        d = np.linalg.norm(p[:, None, :] - truth[None], axis=2)
        near = d.min(axis=1) <= tol_m
        ratios.append(c.width_mm[near] / gap_mm[d.argmin(axis=1)[near]])
    r = np.concatenate(ratios) if ratios else np.zeros(0)
    area = cmap.covered_wall_m2
    return {
        "recall_through_crack": float(found.mean()) if len(found) else float("nan"),
        "false_m_per_10m2": 10.0 * false_m / area if area > 0 else float("nan"),
        "through_crack_m": true_len,
        "found_m": float(tw[found].sum()),
        "mapped_m": cmap.length_m,
        "false_m": false_m,
        "covered_wall_m2": area,
        "n_polylines": len(cmap.cracks),
        "width_ratio_median": float(np.median(r)) if len(r) else float("nan"),
        "width_ratio_q25": float(np.percentile(r, 25)) if len(r) else float("nan"),
        "width_ratio_q75": float(np.percentile(r, 75)) if len(r) else float("nan"),
        "tolerance_m": tol_m,
        "n_photos": len(cmap.photos),
        "n_skipped": len(cmap.skipped),
        "segmentation": cmap.segmentation,
    }


def evaluate(site: SiteFolder) -> dict[str, Any]:
    """Score `cracks/map.json` against the through crack (see the module docstring)."""
    cmap = load_map(site)
    if cmap is None:
        raise UserError("no crack map (cracks/map.json): run `fortezza cracks map SITE` first")
    truth, gap = through_crack(site)
    return score(cmap, truth, gap)
