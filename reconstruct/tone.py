"""The camera's tone curve, measured on the markers themselves (for `detect.py`).

Edges are located in linear light: a symmetric blur leaves a step edge exactly at
the midpoint of its two plateaus there, and nowhere else. JPEGs are sRGB-encoded,
but a camera's picture style adds its own contrast curve on top, and any error in
the inverse curve moves every black/white edge into the black by a fraction of the
blur: the black square looks small (0.1 % at 25 px on the sample site, i.e. +0.7 mm
on a 0.5 m pair distance at 9 m). A single edge cannot tell a tone curve from a
shift (any shift of a blurred edge is a monotone remapping of its intensities), but
the marker's geometry can: the black border is exactly one cell of the (bits + 2)
grid wide, and where a white bit touches it the border's inner edge is measured as
well. A tone error moves the outer edge inwards and the inner edge outwards, so the
border looks thin by twice the shift while the cell grid, taken from the outer
corners, hardly changes.

The inverse curve is sRGB⁻¹ after a contrast term
`v − c · v (1 − v) (2 v − 1)` (v the encoded value in 0–1): the lowest-order
deviation that keeps black, mid-grey and white, i.e. the "contrast" setting of a
picture style. `estimate_contrast` finds the c for which the border widths of the
best-resolved markers are right; c = 0 is plain sRGB.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from reconstruct.detect import MarkerDetection

logger = logging.getLogger(__name__)

MIN_CELL_PX = 5.5
"""Markers whose cells are smaller than this are not used to measure the curve (too
few pixels between a bit's corners)."""
MAX_CELL_PX = 16.0
"""…nor those whose cells are larger: their edge band (0.4 cell, at most 4 px) is so
wide against the blur that the fit hardly moves with the tone curve (no
information about it, only cost)."""
CONTRAST_BOUND = 0.9
"""|c| searched; beyond it the curve is not a picture style but a wrong camera."""

_LUTS: dict[float, np.ndarray] = {}


def linear_lut(contrast: float = 0.0) -> np.ndarray:
    """(256,) float32: encoded uint8 → linear light in [0, 1] (sRGB⁻¹ after undoing
    the contrast term with coefficient `contrast`)."""
    key = round(float(contrast), 6)
    lut = _LUTS.get(key)
    if lut is None:
        v = np.arange(256, dtype=np.float64) / 255.0
        if key:
            # invert s + c s(1-s)(2s-1) = v on a fine grid (monotone for |c| < 1)
            s = np.linspace(0.0, 1.0, 20001)
            fwd = s + key * s * (1 - s) * (2 * s - 1)
            v = np.interp(v, fwd, s)
        lut = np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)
        _LUTS[key] = lut
    return lut


def _bit_matrix(dictionary: cv2.aruco.Dictionary, marker_id: int) -> np.ndarray | None:
    if marker_id >= len(dictionary.bytesList):
        return None
    b = int(dictionary.markerSize)
    return cv2.aruco.Dictionary.getBitsFromByteList(
        dictionary.bytesList[marker_id : marker_id + 1], b
    )


@dataclass(frozen=True, kw_only=True)
class BorderSample:
    """One white run along the inner edge of a marker's black border."""

    thin_px: float
    """How much thinner the border looks than one cell, px (λ: positive when the
    black shrinks)."""
    var_px2: float
    """Variance of `thin_px` from the two edge fits, px²."""


def border_samples(
    lin: np.ndarray,
    det: MarkerDetection,
    dictionary: cv2.aruco.Dictionary,
    K: np.ndarray | None,
    dist: np.ndarray | None,
) -> list[BorderSample]:
    """Measure the border width of one edge-refined detection (`lin`: the image in
    the linear light the detection was fitted in). Empty when the marker is too
    small or has no white bit along the border."""
    from reconstruct.edges import fit_edge_line, undistort_px

    if not det.refined or det.side_lines is None or det.side_blur_px is None:
        return []
    bits = _bit_matrix(dictionary, det.id)
    if bits is None:
        return []
    nb = bits.shape[0]
    und = undistort_px(det.corners_px, K, dist)
    side_px = float(np.mean(np.linalg.norm(und - np.roll(und, -1, 0), axis=1)))
    cell_px = side_px / (nb + 2)
    if cell_px < MIN_CELL_PX:
        return []
    hw = float(np.clip(0.4 * cell_px, 1.2, 4.0))
    g = nb + 2
    H = cv2.getPerspectiveTransform(
        np.array([[0, 0], [g, 0], [g, g], [0, g]], np.float32), und.astype(np.float32)
    )

    def to_img(uv: np.ndarray) -> np.ndarray:
        p = np.c_[uv, np.ones(len(uv))] @ H.T
        return p[:, :2] / p[:, 2:]

    # inner border line of side k (from corner k to k+1), and the bits along it
    lo, hi = 1.0, float(nb + 1)
    ends = [((lo, lo), (hi, lo)), ((hi, lo), (hi, hi)), ((hi, hi), (lo, hi)), ((lo, hi), (lo, lo))]
    runs_bits = [bits[0, :], bits[:, -1], bits[-1, ::-1], bits[::-1, 0]]
    out: list[BorderSample] = []
    for k in range(4):
        n_out = det.side_lines[k, :2]
        sig = float(np.hypot(det.side_blur_px[k], np.sqrt(1 / 12)))
        P0, P1 = np.array(ends[k], float)
        a, b = to_img(np.array([P0, P1]))
        t = (b - a) / np.linalg.norm(b - a)
        margin = 2.5 * sig + 0.7  # clear of the perpendicular bit edges
        white = runs_bits[k]
        j = 0
        while j < nb:
            if not white[j]:
                j += 1
                continue
            j1 = j
            while j1 + 1 < nb and white[j1 + 1]:
                j1 += 1
            pa, pb = to_img(np.array([P0 + (P1 - P0) * j / nb, P0 + (P1 - P0) * (j1 + 1) / nb]))
            s0, s1 = (pa - a) @ t + margin, (pb - a) @ t - margin
            j = j1 + 1
            if s1 - s0 < 1.0:
                continue
            dark = 0.5 * (pa + pb) + n_out * cell_px  # the border lies outwards
            res = fit_edge_line(
                lin, a, b, dark, hw, K, dist, fixed_blur=float(det.side_blur_px[k]),
                intervals=[(s0, s1)],
            )  # fmt: skip
            if isinstance(res, str):
                continue
            line_in, cov_in, _, rms, p0, _ = res
            if rms > 0.25:
                continue
            # predicted inner line (image of the grid line) through the fitted centroid
            q = p0 - (line_in[:2] @ p0 - line_in[2]) * line_in[:2]
            n_pred = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
            if n_pred @ n_out < 0:
                n_pred = -n_pred
            lam = float(n_pred @ (q - a))
            th = float(np.arctan2(line_in[1], line_in[0]))
            jd = np.array([-(np.array([-np.sin(th), np.cos(th)]) @ q), 1.0])
            var = float(jd @ cov_in @ jd) + float(det.side_cov_d_px2[k])
            out.append(BorderSample(thin_px=lam, var_px2=var))
    return out


def shift_per_blur(samples: list[BorderSample], nb: int) -> tuple[float, float]:
    """Weighted mean edge shift into the black, per unit of λ, with its σ: the
    thinning λ = 2 δ (nb + 1) / (nb + 2) for an edge shift δ (the grid, taken from
    the shrunk outer corners, shrinks by 2 δ / (nb + 2) too)."""
    if not samples:
        return 0.0, float("inf")
    lam = np.array([s.thin_px for s in samples])
    w = 1.0 / np.array([max(s.var_px2, 1e-8) for s in samples])
    med = float(np.median(lam))
    keep = np.abs(lam - med) < 4.0 * np.sqrt(1.0 / w) + 0.05
    lam, w = lam[keep], w[keep]
    f = (nb + 2) / (2.0 * (nb + 1))
    return float(np.sum(w * lam) / np.sum(w)) * f, float(np.sqrt(1.0 / np.sum(w))) * f


def correct_clipped(
    lin: np.ndarray,
    det: MarkerDetection,
    dictionary: cv2.aruco.Dictionary,
    K: np.ndarray | None,
    dist: np.ndarray | None,
    *,
    min_samples: int = 2,
) -> MarkerDetection:
    """The corners of an overexposed marker, freed of the clipping bias.

    A clipped white flattens the top of every black/white edge profile, so each fitted
    edge moves into the black by some δ that depends on the blur's shape and on how far
    the white overshoots the clip, not on anything a single edge can tell. But all
    the marker's edges are the same black-to-clipped-white step, so the black border
    looks thin by 2δ, exactly as for a tone-curve error: δ is measured on the border
    (`border_samples`), the four sides are moved out by it and the corners are
    intersected again, with δ's variance added to their covariance (a common size
    error). On exact renders this leaves ≤ 0.09 % of size at 40 px and ≤ 0.02 % from
    60 px, at 1.3–2.2× overexposure, where the plain fit is 0.16–2.2 % small. Markers
    whose cells are too small for the border to be measured (< MIN_CELL_PX) are
    returned as they are, with a note.
    """
    from reconstruct.edges import corner_blocks, corners_from_lines, distort_px

    samples = border_samples(lin, det, dictionary, K, dist)
    if len(samples) < min_samples or det.side_lines is None:
        why = "white clipped (overexposed) and the border too small to correct the corners"
        return replace(det, notes=(*det.notes, why))
    delta, sigma = shift_per_blur(samples, int(dictionary.markerSize))
    lines = det.side_lines.copy()
    lines[:, 2] += delta  # n outward: the sides move out of the black by δ
    q = np.concatenate([[np.arctan2(ln[1], ln[0]), ln[2]] for ln in lines])
    und = corners_from_lines(q)
    # ∂corners/∂δ: the corners of the four sides moved out together by one pixel
    q1 = q.copy()
    q1[1::2] += 1.0
    j = (corners_from_lines(q1) - und).ravel()
    cov8 = det.corners_cov8_px2 + sigma**2 * np.outer(j, j)
    return replace(
        det,
        corners_px=distort_px(und, K, dist),
        corners_cov8_px2=cov8,
        corners_cov_px2=corner_blocks(cov8),
        side_lines=lines,
        side_cov_d_px2=det.side_cov_d_px2 + sigma**2,
        clip_shift_px=float(delta),
    )


@dataclass(frozen=True, kw_only=True)
class ContrastEstimate:
    """The tone-curve contrast term measured on a set of photos of one camera."""

    contrast: float
    """c of `linear_lut` (0 when the markers could not tell)."""
    sigma: float
    """Standard error of c (inf when not measured)."""
    n_samples: int
    """White runs along marker borders that measured it."""
    shift_px_srgb: float
    """Mean edge shift into the black with plain sRGB (c = 0), pixels."""
    residual_shift_px: float = 0.0
    """Mean edge shift left with `contrast`, pixels: ~0 when the camera's curve is
    in the family; a strong tone curve of another shape leaves some (c is then the
    member that leaves the least)."""
    shift_per_contrast_px: float = 0.0
    """How far the edges move per unit of c on these photos, px (the weighted mean
    slope the Gauss–Newton used: it grows with the blur in pixels)."""

    @property
    def edge_shift_sigma_px(self) -> float | None:
        """σ of the edge shift this curve may still leave, px: c's own σ through the
        slope, with the shift left over, doubled for curves outside the family (None
        when the curve was not measured)."""
        if not np.isfinite(self.sigma) or self.shift_per_contrast_px == 0.0:
            return None
        return 2.0 * float(
            np.hypot(self.sigma * self.shift_per_contrast_px, self.residual_shift_px)
        )


def estimate_contrast(
    views: list[tuple[np.ndarray, list[MarkerDetection], np.ndarray | None, np.ndarray | None]],
    dictionary: cv2.aruco.Dictionary,
    *,
    edge_floor_px: float,
    max_markers: int = 200,
    min_samples: int = 6,
    max_sigma: float = 0.05,
) -> ContrastEstimate:
    """c for which the borders of the best-resolved markers are one cell wide.

    views: (grey uint8 image, its detections (OpenCV corners at least), camera
    matrix, distortion) of photos taken with the same tone curve. Gauss–Newton
    on c from c = 0 (each run's slope by a step of 0.1), a few iterations.
    """
    from reconstruct.detect import CLIPPED_FRACTION, _linear, refine_detections

    nb = int(dictionary.markerSize)
    chosen: list[tuple[int, MarkerDetection]] = []
    for v, (_, dets, _, _) in enumerate(views):
        for d in dets:
            if d.clipped > CLIPPED_FRACTION:
                continue  # its border measures the clipping, not the curve
            c = d.corners0_px if d.corners0_px is not None else d.corners_px
            side = float(np.mean(np.linalg.norm(c - np.roll(c, -1, 0), axis=1)))
            if MIN_CELL_PX <= side / (nb + 2) <= MAX_CELL_PX:
                chosen.append((v, d))
    if not chosen:
        return ContrastEstimate(contrast=0.0, sigma=float("inf"), n_samples=0, shift_px_srgb=0.0)
    chosen.sort(key=lambda vd: -cv2.contourArea(vd[1].corners_px.astype(np.float32)))
    chosen = chosen[:max_markers]

    f = (nb + 2) / (2.0 * (nb + 1))  # border thinning λ → edge shift δ

    def shifts(c: float) -> dict[tuple, tuple[float, float]]:
        """Edge shift δ (px) and its variance, per white run, at contrast c."""
        out: dict[tuple, tuple[float, float]] = {}
        for v, (gray, _, K, dist) in enumerate(views):
            mine = [d for w, d in chosen if w == v]
            if not mine:
                continue
            lin = _linear(gray, c)
            # detections already fitted at this c (the caller's first pass) are reused
            done = all(d.side_lines is not None and d.contrast == c for d in mine)
            fits = (
                mine if done else refine_detections(lin, mine, dictionary, K, dist, edge_floor_px)
            )
            for j, d in enumerate(fits):
                for r, smp in enumerate(border_samples(lin, d, dictionary, K, dist)):
                    out[(v, j, r)] = (smp.thin_px * f, smp.var_px2 * f * f)
        return out

    # δ_i(c) ≈ δ_i(c0) + s_i (c − c0), s_i from a step of 0.1; c* minimises Σ δ_i² / var_i
    c0 = 0.0
    at0 = shifts(c0)
    shift0, sig0 = _robust_mean(list(at0.values()))
    est = ContrastEstimate(
        contrast=0.0,
        sigma=float("inf"),
        n_samples=len(at0),
        shift_px_srgb=shift0,
        residual_shift_px=shift0,
    )
    if len(at0) < min_samples:
        return est
    history = [(abs(shift0), 0.0, shift0)]
    for _ in range(5):
        at1 = shifts(c0 + 0.1 if c0 < 0.5 else c0 - 0.1)
        keys = [k for k in at0 if k in at1]
        d0 = np.array([at0[k][0] for k in keys])
        sl = (np.array([at1[k][0] for k in keys]) - d0) / (0.1 if c0 < 0.5 else -0.1)
        w = 1.0 / np.maximum([at0[k][1] for k in keys], 1e-8)
        # drop outliers (a shadow across a border, a damaged print)
        med = np.median(d0)
        ok = np.abs(d0 - med) < 4.0 / np.sqrt(w) + 0.05
        d0, sl, w = d0[ok], sl[ok], w[ok]
        info = float(np.sum(w * sl * sl))
        if len(d0) < min_samples or info <= 0:
            return est
        slope = abs(float(np.sum(w * sl) / np.sum(w)))
        step = float(np.clip(-np.sum(w * sl * d0) / info, -0.3, 0.3))  # slope varies with c
        c_new = float(np.clip(c0 + step, -CONTRAST_BOUND, CONTRAST_BOUND))
        sigma = float(1.0 / np.sqrt(info))
        if abs(c_new - c0) < 0.3 * sigma:
            c0 = c_new
            break
        c0 = c_new
        at0 = shifts(c0)
        m, _ = _robust_mean(list(at0.values()))
        history.append((abs(m), c0, m))
    if sigma < max_sigma:
        return replace(
            est,
            contrast=c0,
            sigma=sigma,
            residual_shift_px=history[-1][2],
            shift_per_contrast_px=slope,
        )
    if abs(shift0) > 4.0 * sig0:
        # sRGB is clearly wrong but no member of the family nulls the shift (a strong
        # curve of another shape): keep the member that leaves the least
        _, c_best, m_best = min(history)
        logger.debug("tone curve outside the family: c=%.3f leaves %.4f px", c_best, m_best)
        return replace(
            est,
            contrast=c_best,
            sigma=sigma,
            residual_shift_px=m_best,
            shift_per_contrast_px=slope,
        )
    logger.debug("tone contrast not measurable (c=%.3f ± %.3f)", c0, sigma)
    return replace(est, sigma=sigma)


def _robust_mean(vals: list[tuple[float, float]]) -> tuple[float, float]:
    """Weighted mean of (value, variance) pairs without outliers, and its σ."""
    if not vals:
        return 0.0, float("inf")
    d = np.array([v[0] for v in vals])
    w = 1.0 / np.maximum([v[1] for v in vals], 1e-8)
    ok = np.abs(d - np.median(d)) < 4.0 / np.sqrt(w) + 0.05
    return float(np.sum(w[ok] * d[ok]) / np.sum(w[ok])), float(1 / np.sqrt(np.sum(w[ok])))


class MarkerPatches:
    """The pixels around each detected marker of one photo, standing in for the whole
    image where only the markers are fitted again (an epoch's photos are kept this
    way between the tone-curve estimate and the refit, not whole: 24 MP × 100 photos
    would be 2.4 GB). Indexing `[ys, xs]` with absolute pixel coordinates reads the
    one patch that holds them all; `shape` is the whole image's."""

    def __init__(
        self, gray: np.ndarray, dets: list[MarkerDetection], *, grow: float = 0.5, pad_px: int = 12
    ) -> None:
        self.shape = gray.shape
        self.dtype = gray.dtype
        h, w = gray.shape
        self.patches: list[tuple[int, int, np.ndarray]] = []
        for d in dets:
            c = d.corners0_px if d.corners0_px is not None else d.corners_px
            lo, hi = c.min(0), c.max(0)
            g = grow * float(np.max(hi - lo)) + pad_px
            x0, y0 = np.maximum(np.floor(lo - g).astype(int), 0)
            x1, y1 = np.minimum(np.ceil(hi + g).astype(int), [w - 1, h - 1])
            self.patches.append((int(x0), int(y0), gray[y0 : y1 + 1, x0 : x1 + 1].copy()))

    def mapped(self, lut: np.ndarray) -> MarkerPatches:
        """The same patches through a lookup table (e.g. `linear_lut`)."""
        out = object.__new__(MarkerPatches)
        out.shape, out.dtype = self.shape, lut.dtype
        out.patches = [(x0, y0, lut[p]) for x0, y0, p in self.patches]
        return out

    def __getitem__(self, idx: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        ys, xs = (np.asarray(i) for i in idx)
        for x0, y0, p in self.patches:
            if (
                xs.min() >= x0
                and ys.min() >= y0
                and xs.max() < x0 + p.shape[1]
                and ys.max() < y0 + p.shape[0]
            ):
                return p[ys - y0, xs - x0]
        raise IndexError("pixels outside every marker patch")
