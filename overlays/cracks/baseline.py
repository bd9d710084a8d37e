"""Kye et al. (2021), faithfully: the method Fortezza's crack widths are compared with.

Their pipeline (one close-up, a 3×3 chessboard of 20 mm squares beside the crack):

1. gray image;
2. region of interest around the marker (chosen by the operator; here: the box
   around the chessboard's inner corners, grown by half a board);
3. Harris corners in that region (`cv2.cornerHarris`, response > 1 % of its
   maximum, one corner per blob at the blob's centroid); the four inner corners;
4. GSD = square side (mm) / mean distance between adjacent inner corners (px);
5. on the crack's region of interest (chosen by the operator): median filter,
   Otsu threshold (the dark class is crack), area filter (small blobs removed);
6. width = number of crack pixels across the crack × GSD (here: the median over
   the lines across the crack of the count of crack pixels on each line).

No sub-pixel step anywhere: the width is a whole number of pixels per line, which
is why their error grows quickly below 3–6 pixels across the crack.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from overlays.cracks.reference import _square_quadruple, x_corner_candidates
from overlays.cracks.segment import otsu_baseline

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class KyeResult:
    ok: bool
    reason: str = ""
    gsd_mm_per_px: float = float("nan")
    width_px: float = float("nan")
    width_mm: float = float("nan")


def kye_gsd(gray: np.ndarray, *, square_mm: float = 20.0) -> float | None:
    """GSD (mm/px) from the chessboard's Harris corners, or None if not found."""
    small, scale = gray, 1.0
    while max(small.shape) > 2000:
        small = cv2.pyrDown(small)
        scale *= 2.0
    quad = _square_quadruple(x_corner_candidates(small))
    if quad is None:
        return None
    quad = quad * scale
    side = float(np.mean(np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)))
    x0, y0 = np.floor(quad.min(axis=0) - side).astype(int)
    x1, y1 = np.ceil(quad.max(axis=0) + side).astype(int)
    x0, y0 = max(x0, 0), max(y0, 0)
    roi = gray[y0:y1, x0:x1].astype(np.float32)
    resp = cv2.cornerHarris(roi, 2, 3, 0.04)
    blobs = (resp > 0.01 * resp.max()).astype(np.uint8)
    n, _, _, cents = cv2.connectedComponentsWithStats(blobs)
    cents = cents[1:] + [x0, y0]
    if len(cents) < 4:
        return None
    # The Harris corner nearest to each inner corner.
    corners = np.array([cents[np.argmin(np.linalg.norm(cents - q, axis=1))] for q in quad])
    if len({tuple(c) for c in corners.round(3)}) < 4:
        return None
    d = np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)
    return float(square_mm / d.mean())


def kye_width(
    image: np.ndarray,
    crack_roi_px: tuple[int, int, int, int],
    *,
    square_mm: float = 20.0,
    gsd_mm_per_px: float | None = None,
) -> KyeResult:
    """Kye et al.'s width of the crack inside `crack_roi_px` = (x0, y0, x1, y1).

    gsd_mm_per_px: reuse a GSD already found in the same photo (step 2–4).
    """
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    gsd = gsd_mm_per_px if gsd_mm_per_px is not None else kye_gsd(gray, square_mm=square_mm)
    if gsd is None:
        return KyeResult(ok=False, reason="chessboard corners not found")
    x0, y0, x1, y1 = (int(v) for v in crack_roi_px)
    x0, y0 = max(x0, 0), max(y0, 0)
    roi = gray[y0:y1, x0:x1]
    if roi.size == 0:
        return KyeResult(ok=False, reason="empty crack region", gsd_mm_per_px=gsd)
    mask = otsu_baseline(roi)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return KyeResult(
            ok=False, reason="no crack pixels after the area filter", gsd_mm_per_px=gsd
        )
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    crack = lab == biggest
    ys, xs = np.nonzero(crack)
    # Lines across the crack: rows for a crack running up-down, columns otherwise.
    vertical = np.ptp(ys) >= np.ptp(xs)
    counts = crack.sum(axis=1) if vertical else crack.sum(axis=0)
    counts = counts[counts > 0]
    width_px = float(np.median(counts))
    return KyeResult(ok=True, gsd_mm_per_px=gsd, width_px=width_px, width_mm=width_px * gsd)
