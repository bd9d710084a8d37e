"""Which pixels are crack: a multi-scale ridge filter with hysteresis, and the
Otsu baseline of Kye et al. (2021).

Masonry and concrete are full of dark things that are not cracks: mortar joints,
their shadow lines, stains, pits, texture. The method here:

1. *Local darkness*: ``c = 1 − I / B`` with ``B`` the local background (a grey
   closing, which fills dark features narrower than the closing, then smoothed),
   so a crack is judged against the surface right beside it, not against the
   photo's mean: stains and shading drop out.
2. *Ridge filter*: Sato's multi-scale tubeness of ``c`` (bright ridges of ``c`` =
   dark lines of the photo) over σ = 1–4 px; blobs and step edges (marker cards,
   joint borders) respond much less than lines.
3. *Hysteresis*: pixels above ``low`` connected to pixels above ``high``, and
   darker than a threshold against their background (half the image's 99.5th
   percentile of darkness, within 0.12–0.35: low on plain concrete, higher on
   masonry full of dark joints).
4. *Shape*: components shorter than ``min_length_px`` go; so do long *straight*
   ones (RMS distance to their own line under ``straight_rms_px``): the shadow line
   along a mortar joint is ruler-straight, a crack meanders.

`crack_path` then turns the main component's skeleton into one ordered polyline
(the longest path through the skeleton, which prunes its spurs and branches).

One parameter set (`SegmentParams()`) serves the close-ups and both real datasets;
`bench/cracks.py` measures it on masonry_cracks and crackforest against
`otsu_baseline`.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np
from skimage.filters import apply_hysteresis_threshold, sato
from skimage.morphology import skeletonize

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SegmentParams:
    """Parameters of `segment_cracks` (one set for every surface)."""

    sigmas_px: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0)
    """Scales of the ridge filter, pixels (cracks up to ~4σ wide respond)."""
    background_px: int = 15
    """Diameter of the grey closing that estimates the local background, pixels
    (must exceed the widest crack)."""
    background_blur_px: float = 3.0
    """σ of the smoothing of the closing; small, so that the border of a large dark
    area (a marker's black square) is its own background and not a line."""
    high: float = 0.08
    """Ridge strength that seeds a crack (in units of local darkness)."""
    low: float = 0.04
    """Ridge strength to which a seeded crack extends."""
    contrast_rel: float = 0.5
    """Least darkness 1 − I/B of a crack pixel, as a fraction of the image's 99.5th
    percentile of darkness (a faint crack on plain concrete counts; on masonry,
    where joints and shadows are dark, the bar rises)..."""
    two_sided: float = 0.5
    """Least darkness against the unsmoothed closing, as a fraction of the crack
    threshold (rejects the inner borders of large dark areas)."""
    contrast_min: float = 0.12
    """... but never below this darkness ..."""
    contrast_max: float = 0.35
    """... nor above this one."""
    min_length_px: int = 30
    """Shortest component kept (bounding-box side), pixels."""
    straight_rms_px: float = 1.2
    """Components longer than `straight_min_px` whose pixels lie within this RMS of
    a straight line are taken as joint shadow lines and dropped."""
    straight_min_px: float = 40.0
    """Length from which the straightness test applies, pixels."""
    extend_contrast: float = 0.2
    """A kept crack extends along strong ridge pixels (above `high`) down to this darkness,
    so that its faint, narrow stretches stay joined to it."""


@dataclass(frozen=True, kw_only=True)
class Segmentation:
    """Crack pixels of one image (at the resolution it was given)."""

    mask: np.ndarray
    """(H, W) bool, crack pixels."""
    darkness: np.ndarray
    """(H, W) float32, 1 − I/B."""
    ridge: np.ndarray
    """(H, W) float32, the ridge filter's response."""
    n_dropped_straight: int = 0
    """Components dropped as straight lines (mortar-joint shadows)."""


def to_gray01(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 in [0, 1] from uint8 gray or BGR."""
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return g.astype(np.float32) / (255.0 if g.dtype == np.uint8 else 1.0)


def darkness(gray01: np.ndarray, background_px: int, blur_px: float = 1.0) -> np.ndarray:
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (background_px, background_px))
    bg = cv2.morphologyEx(gray01, cv2.MORPH_CLOSE, k)
    if blur_px > 0:
        bg = cv2.GaussianBlur(bg, (0, 0), blur_px)
    return np.clip(1.0 - gray01 / np.maximum(bg, 1e-3), 0.0, 1.0).astype(np.float32)


def _line_rms(ys: np.ndarray, xs: np.ndarray) -> tuple[float, float]:
    pts = np.column_stack([xs, ys]).astype(float)
    pts -= pts.mean(axis=0)
    ev = np.linalg.eigvalsh(pts.T @ pts / len(pts))
    return float(np.sqrt(max(ev[0], 0.0))), float(np.sqrt(max(ev[1], 0.0)) * np.sqrt(12.0))


def segment_cracks(
    image: np.ndarray,
    params: SegmentParams | None = None,
    *,
    exclude: np.ndarray | None = None,
) -> Segmentation:
    """Crack pixels of `image` (uint8 gray/BGR or float gray in [0, 1]).

    exclude: optional (H, W) bool, pixels never taken as crack (the marker).
    """
    p = params or SegmentParams()
    g = to_gray01(image)
    c = darkness(g, p.background_px, p.background_blur_px)
    r = sato(c, sigmas=list(p.sigmas_px), black_ridges=False).astype(np.float32)
    valid = c if exclude is None else c[~exclude]
    thr = float(
        np.clip(p.contrast_rel * np.percentile(valid, 99.5), p.contrast_min, p.contrast_max)
    )
    # A crack is darker than the surface on *both* sides: against the unsmoothed
    # closing, the inner border of a large dark area (a marker's square, a shadow)
    # is not dark at all, while a crack stays as dark as against the smoothed one.
    sharp = darkness(g, p.background_px, 0.0)
    m = apply_hysteresis_threshold(r, p.low, p.high) & (c > thr) & (sharp > p.two_sided * thr)
    if exclude is not None:
        m &= ~exclude
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    dropped = 0
    for i in range(1, n):
        x, y, w, h = stats[i, :4]
        if max(w, h) < p.min_length_px:
            continue
        sk = skeletonize(lab[y : y + h, x : x + w] == i)
        ys, xs = np.nonzero(sk)
        rms, length = _line_rms(ys, xs)
        if length >= p.straight_min_px and rms < p.straight_rms_px:
            dropped += 1
            continue
        keep[i] = True
    mask = keep[lab]
    if p.extend_contrast < thr and mask.any():
        ext = (r > p.high) & (c > p.extend_contrast) & (sharp > p.two_sided * p.extend_contrast)
        if exclude is not None:
            ext &= ~exclude
        n2, lab2 = cv2.connectedComponents((ext | mask).astype(np.uint8), connectivity=8)
        hit = np.zeros(n2, bool)
        hit[np.unique(lab2[mask])] = True
        hit[0] = False
        mask = hit[lab2]
    return Segmentation(mask=mask, darkness=c, ridge=r, n_dropped_straight=dropped)


def mask_from_probability(
    prob: np.ndarray, high: float, low: float, min_length_px: int
) -> np.ndarray:
    """Hysteresis (`low` connected to `high`) and removal of components whose
    bounding box is shorter than `min_length_px` on both sides: (H, W) bool."""
    m = apply_hysteresis_threshold(prob, min(low, high), high)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = np.maximum(stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT]) >= (
        min_length_px
    )
    return np.asarray(keep[lab], bool)


def otsu_baseline(image: np.ndarray, *, median_px: int = 5, min_area_px: int = 30) -> np.ndarray:
    """Kye et al. (2021): median filter, Otsu threshold (dark class), area filter.

    Returns (H, W) bool crack pixels.
    """
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if g.dtype != np.uint8:
        g = np.clip(g * 255.0, 0, 255).astype(np.uint8)
    g = cv2.medianBlur(g, median_px)
    _, b = cv2.threshold(g, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(b, connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area_px
    return keep[lab]


# --- skeleton → ordered path -----------------------------------------------------------

_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def _bfs_far(
    start: tuple[int, int], pix: set[tuple[int, int]]
) -> tuple[tuple[int, int], dict[tuple[int, int], tuple[int, int] | None]]:
    prev: dict[tuple[int, int], tuple[int, int] | None] = {start: None}
    q = deque([start])
    last = start
    while q:
        cur = q.popleft()
        last = cur
        for dy, dx in _NEIGHBOURS:
            nb = (cur[0] + dy, cur[1] + dx)
            if nb in pix and nb not in prev:
                prev[nb] = cur
                q.append(nb)
    return last, prev


def longest_path(skeleton: np.ndarray) -> np.ndarray:
    """Ordered (N, 2) (x, y) pixels of the longest path through a connected skeleton
    (two breadth-first searches); its spurs and side branches are pruned away."""
    ys, xs = np.nonzero(skeleton)
    if len(xs) == 0:
        return np.zeros((0, 2))
    pix = set(zip(ys.tolist(), xs.tolist(), strict=True))
    a, _ = _bfs_far((int(ys[0]), int(xs[0])), pix)
    b, prev = _bfs_far(a, pix)
    path = []
    cur: tuple[int, int] | None = b
    while cur is not None:
        path.append((cur[1], cur[0]))
        cur = prev[cur]
    return np.array(path, float)


def crack_paths(mask: np.ndarray, *, min_length_px: float) -> list[np.ndarray]:
    """Ordered centre lines, (N, 2) (x, y) px, of the mask's components, longest first."""
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    paths = []
    for i in range(1, n):
        comp = lab == i
        ys, xs = np.nonzero(comp)
        y0, x0 = ys.min(), xs.min()
        sk = skeletonize(comp[y0 : ys.max() + 1, x0 : xs.max() + 1])
        path = longest_path(sk)
        if len(path) >= min_length_px:
            paths.append(path + [x0, y0])
    paths.sort(key=len, reverse=True)
    return paths
