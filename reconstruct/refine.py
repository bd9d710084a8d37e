"""Edge refinement of one detected marker, and its border width (for `detect.py`).

OpenCV's corners are the start; each of the four sides is fitted to the pixels as
a blurred straight step (`reconstruct.edges.fit_edge_line`) and the corners are the
intersections of adjacent sides. The marker's geometry then checks the fit: the
black border is exactly one cell of the (bits + 2) grid wide, and where a white bit
touches it the border's inner edge is measured too (`border_samples`). Anything
that moves every edge of the marker into the black by δ — a wrong camera response
(`reconstruct.tone`), a clipped white — makes the border look thin by ~2δ while the
cell grid, taken from the outer corners, hardly changes. Clipped markers are
corrected by that δ here (`correct_clipped`); the response is measured from it over
many markers by `reconstruct.detect.estimate_response`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from reconstruct.edges import (
    EDGE_OFFSET_FLOOR_PX,
    corner_blocks,
    corners_cov,
    corners_from_lines,
    distort_px,
    fit_edge_line,
    intersect,
    undistort_px,
)
from reconstruct.tone import SRGB, Response, robust_mean, thinning_to_shift

logger = logging.getLogger(__name__)

MIN_CELL_PX = 5.5
"""Markers whose cells are smaller than this are not used to measure the curve (too
few pixels between a bit's corners)."""
MAX_CELL_PX = 16.0
"""…nor those whose cells are larger: their edge band (0.4 cell, at most 4 px) is so
wide against the blur that the fit hardly moves with the tone curve (no
information about it, only cost)."""
FAR_FROM_OPENCV_PX = 3.0
"""Fitted corners farther than this (or half a cell) from OpenCV's are a failed fit."""
CLIPPED_FRACTION = 0.5
"""A marker is clipped when more than this fraction of one side's white pixels are
(≥ `edges.CLIPPED_LINEAR`). A clipped white flattens the edge profile and moves the fitted line into the black
(on exact renders the square is 0.16–0.43 % small at 1.3× overexposure, 0.7–2.2 %
at 2.2×, for 120–40 px markers);
whites that only touch the clip level (gain 1.15) leave no bias."""


@dataclass(frozen=True, kw_only=True)
class MarkerDetection:
    """One detected square marker in one image."""

    id: int
    """Marker id in the dictionary."""
    corners_px: np.ndarray
    """(4, 2) float64, pixels, OpenCV convention (centre of top-left pixel = (0, 0)),
    ArUco order TL, TR, BR, BL."""
    corners_cov_px2: np.ndarray | None = None
    """(4, 2, 2) covariance of each corner, px², from the edge-line fits (None when
    the corners were not edge-refined)."""
    corners_cov8_px2: np.ndarray | None = None
    """(8, 8) joint covariance of the corners [x0, y0, x1, y1, ...], px²: corners that
    share a fitted side are correlated (a side's offset moves both)."""
    refined: bool = False
    """True when all four sides were edge-fitted; False means OpenCV's corners."""
    blur_px: float | None = None
    """Median fitted edge blur σ, pixels (large values flag a blurred photo)."""
    edge_rms: float | None = None
    """RMS residual of the edge fits relative to the edge contrast (0–1; a high
    value flags occlusion or a damaged marker)."""
    notes: tuple[str, ...] = field(default=())
    """Why a side could not be refined, if any."""
    corners0_px: np.ndarray | None = None
    """(4, 2) OpenCV's unrefined corners (the start of the edge fits)."""
    side_lines: np.ndarray | None = None
    """(4, 3) fitted side k (corner k → k+1) as n·p = d, n the outward unit normal,
    in undistorted pixels."""
    side_blur_px: np.ndarray | None = None
    """(4,) fitted lens blur σ of each side, pixels."""
    side_cov_d_px2: np.ndarray | None = None
    """(4,) variance of each side's offset at the centre of its fitted pixels, px²."""
    response: Response = SRGB
    """Camera response the edges were fitted with (`reconstruct.tone`)."""
    clipped: float = 0.0
    """Largest fraction, over the four sides, of the white-side pixels that are
    clipped (overexposed); over CLIPPED_FRACTION the corners are corrected by the
    border width (`correct_clipped`)."""
    clip_shift_px: float | None = None
    """Edge shift into the black measured on the border of a clipped marker and
    removed from its corners, pixels (None: not clipped, or too small to measure —
    then noted in `notes` and the corners are biased small)."""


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
    if (
        not det.refined
        or det.side_lines is None
        or det.side_blur_px is None
        or det.side_cov_d_px2 is None
    ):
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
    """Weighted mean edge shift into the black (px) from border samples, with its σ."""
    if not samples:
        return 0.0, float("inf")
    m, s, _ = robust_mean([(x.thin_px, x.var_px2) for x in samples])
    f = thinning_to_shift(nb)
    return m * f, s * f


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
    samples = border_samples(lin, det, dictionary, K, dist)
    if (
        len(samples) < min_samples
        or det.side_lines is None
        or det.corners_cov8_px2 is None
        or det.side_cov_d_px2 is None
    ):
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


def refine_detections(
    lin: np.ndarray,
    dets: list[MarkerDetection],
    dictionary: cv2.aruco.Dictionary,
    camera_matrix: np.ndarray | None,
    dist_coeffs: np.ndarray | None,
    edge_floor_px: float = EDGE_OFFSET_FLOOR_PX,
) -> list[MarkerDetection]:
    """Edge-refine detections again from OpenCV's corners (`corners0_px`), on an
    image already in linear light (float, 0–1), e.g. with another tone curve."""
    bits = int(dictionary.markerSize)
    out = []
    for det in dets:
        c0 = det.corners0_px if det.corners0_px is not None else det.corners_px
        r = _refine_edges(lin, det.id, c0, bits, camera_matrix, dist_coeffs, edge_floor_px)
        if r.refined and r.clipped > CLIPPED_FRACTION:
            r = correct_clipped(lin, r, dictionary, camera_matrix, dist_coeffs)
        out.append(r)
    return out


def _refine_edges(
    img: np.ndarray,
    marker_id: int,
    corners0: np.ndarray,
    bits: int,
    K: np.ndarray | None,
    dist: np.ndarray | None,
    floor_px: float = EDGE_OFFSET_FLOOR_PX,
) -> MarkerDetection:
    und0 = undistort_px(corners0, K, dist)
    centre = und0.mean(0)
    side_px = float(np.mean(np.linalg.norm(und0 - np.roll(und0, -1, 0), axis=1)))
    cell_px = side_px / (bits + 2)
    # The band must stay clear of the next edge inside the marker (one cell in) and of
    # whatever lies outside the white margin; 0.4 cell, at most 4 px.
    hw = float(np.clip(0.4 * cell_px, 1.2, 4.0))
    fits: list = [
        fit_edge_line(img, und0[k], und0[(k + 1) % 4], centre, hw, K, dist, floor_px=floor_px)
        for k in range(4)
    ]
    # The lens blur is the same along the four sides of a small square: a side whose
    # fitted blur stands out (its band too narrow to separate blur from position, or
    # disturbed) is fitted again with the blur of the others.
    good = [f[2] for f in fits if not isinstance(f, str)]
    if len(good) >= 2:
        b_ref = float(np.median(good))
        for k, f in enumerate(fits):
            if isinstance(f, str) or abs(f[2] - b_ref) > 0.3 * b_ref + 0.1:
                fits[k] = fit_edge_line(
                    img,
                    und0[k],
                    und0[(k + 1) % 4],
                    centre,
                    hw,
                    K,
                    dist,
                    fixed_blur=b_ref,
                    floor_px=floor_px,
                )
    lines, covs, blurs, rmss, notes, var_d, clips = [], [], [], [], [], [], []
    for k, res in enumerate(fits):
        if isinstance(res, str):
            notes.append(f"side {k}: {res}")
            continue
        line, cov, blur, rms, p0, clipped = res
        clips.append(clipped)
        lines.append(line)
        covs.append(cov)
        blurs.append(blur)
        rmss.append(rms)
        jd = np.array([-(np.array([-line[1], line[0]]) @ p0), 1.0])
        var_d.append(float(jd @ cov @ jd))
    unrefined = MarkerDetection(
        id=marker_id, corners_px=corners0, corners0_px=corners0, refined=False, notes=()
    )
    if len(lines) < 4:
        logger.debug("marker %d: edge refinement skipped (%s)", marker_id, "; ".join(notes))
        return replace(unrefined, notes=tuple(notes))
    # corner k is the intersection of side k-1 (from corner k-1 to k) and side k
    und = np.array([intersect(lines[(k - 1) % 4], lines[k]) for k in range(4)])
    # OpenCV's unrefined corners are off by up to ~2 px whatever the marker's size
    # (measured on exact renders: 2.06 px on a sharp 43 px marker, which the former
    # limit of max(2, 0.3 cell) dropped); a fit that latched onto the wrong edge is a
    # cell or more away
    if np.max(np.linalg.norm(und - und0, axis=1)) > max(FAR_FROM_OPENCV_PX, 0.5 * cell_px):
        notes.append("fitted corners far from the detected ones")
        return replace(unrefined, notes=tuple(notes))
    cov8 = corners_cov(lines, covs)
    ccov = corner_blocks(cov8)
    corners = distort_px(und, K, dist)
    return MarkerDetection(
        id=marker_id,
        corners_px=corners,
        corners_cov_px2=ccov,
        corners_cov8_px2=cov8,
        refined=True,
        blur_px=float(np.median(blurs)),
        edge_rms=float(max(rmss)),
        corners0_px=corners0,
        side_lines=np.array(lines),
        side_blur_px=np.array(blurs),
        side_cov_d_px2=np.array(var_d),
        clipped=float(max(clips)),
    )
