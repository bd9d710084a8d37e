"""ArUco detection with bias-free sub-pixel corners (shared by scale and monitoring).

OpenCV finds the markers and decodes their ids; its corner refinements are biased
(SUBPIX / CONTOUR / none return the square 0.4–2.4 % too small, APRILTAG shifts
every corner by +0.5 px). `refine="edges"` (the default) replaces them: each of the
four sides is fitted, directly on the pixels of a band around it, with the model of
a blurred straight step edge

    I(p) = A + B · Φ((n·p − d) / σ)

(Φ the normal CDF, n the outward unit normal, d the line offset, σ the blur), the
corner neighbourhoods excluded, and the corners are the intersections of adjacent
lines (the fitting itself: `reconstruct/edges.py`). A symmetric point-spread
function (pixel area + lens blur) leaves the fitted line exactly on the edge,
whatever the marker's size in pixels, so the size bias is gone. Intensities are linearised from sRGB first (`linearize=True`), because a tone
curve applied after the blur makes the edge profile asymmetric.

Pixel convention (hard, whole project): OpenCV's — the centre of the top-left pixel
is (0, 0). Corners are in ArUco order TL, TR, BR, BL of the black square's outer
boundary as seen facing the marker.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np

from fortezza.errors import UserError
from reconstruct.edges import (
    EDGE_OFFSET_FLOOR_PX,
    corner_blocks,
    corners_cov,
    distort_px,
    fit_edge_line,
    intersect,
    undistort_px,
)
from reconstruct.tone import MarkerPatches, linear_lut

logger = logging.getLogger(__name__)

Refine = Literal["edges", "subpix", "none"]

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
    contrast: float = 0.0
    """Tone-curve contrast term the edges were fitted with (`reconstruct.tone`)."""
    clipped: float = 0.0
    """Largest fraction, over the four sides, of the white-side pixels that are
    clipped (overexposed); over CLIPPED_FRACTION the corners are corrected by the
    border width (`reconstruct.tone.correct_clipped`)."""
    clip_shift_px: float | None = None
    """Edge shift into the black measured on the border of a clipped marker and
    removed from its corners, pixels (None: not clipped, or too small to measure —
    then noted in `notes` and the corners are biased small)."""


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """`cv2.aruco.Dictionary` from its predefined name, e.g. "DICT_4X4_50"."""
    code = getattr(cv2.aruco, name, None)
    if not name.startswith("DICT_") or not isinstance(code, int):
        known = ", ".join(sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_")))
        raise UserError(f"unknown ArUco dictionary {name!r}; use one of: {known}")
    return cv2.aruco.getPredefinedDictionary(code)


def _marker_bits(dictionary: cv2.aruco.Dictionary) -> int:
    return int(dictionary.markerSize)


def _to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        if image.shape[2] == 4:
            return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim != 2:
        raise ValueError(f"detect_markers: expected (H, W) or (H, W, 3), got {image.shape}")
    return image


def _linear(gray: np.ndarray, contrast: float = 0.0) -> np.ndarray:
    """sRGB-encoded uint8 → linear light in [0, 1] (float32), after undoing a
    picture-style contrast term (`reconstruct.tone.linear_lut`)."""
    if isinstance(gray, MarkerPatches):
        return gray.mapped(linear_lut(contrast))
    if gray.dtype == np.uint8:
        return linear_lut(contrast)[gray]
    return gray.astype(np.float32)


def _detector(dictionary: cv2.aruco.Dictionary, refine: Refine) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = (
        cv2.aruco.CORNER_REFINE_SUBPIX if refine == "subpix" else cv2.aruco.CORNER_REFINE_NONE
    )
    return cv2.aruco.ArucoDetector(dictionary, params)


def detect_markers(
    image: np.ndarray,
    dictionary: str,
    *,
    refine: Refine = "edges",
    camera_matrix: np.ndarray | None = None,
    dist_coeffs: np.ndarray | None = None,
    linearize: bool = True,
    edge_floor_px: float = EDGE_OFFSET_FLOOR_PX,
    contrast: float | Literal["estimate"] = 0.0,
) -> list[MarkerDetection]:
    """Detect ArUco markers; corners of the black square's outer boundary.

    image: (H, W) uint8 grey or (H, W, 3) BGR. dictionary: OpenCV predefined name.
    refine: "edges" (fitted edge lines, unbiased — default), "subpix" (OpenCV
    CORNER_REFINE_SUBPIX, biased small, kept as the study baseline) or "none".
    camera_matrix / dist_coeffs (OpenCV convention): when given, the edges are fitted
    as straight lines in undistorted pixel coordinates, so lens distortion does not
    bend them; the corners are returned in the original (distorted) image.
    linearize: treat uint8 intensities as sRGB and fit in linear light.
    contrast: the camera's tone-curve contrast term (`reconstruct.tone`): a number
    (0 = plain sRGB, e.g. one measured on a whole epoch by
    `reconstruct.tone.estimate_contrast`), or "estimate" to measure it on this
    image's well-resolved markers (kept at 0 when they cannot tell).
    edge_floor_px: σ floor of each edge's offset in the corner covariance (JPEG
    errors; 0 for lossless images, to get the pixel-noise covariance alone).

    Several detections may share an id (a duplicated marker); callers decide.
    """
    d = aruco_dictionary(dictionary)
    gray = _to_gray(image)
    if gray.dtype != np.uint8:
        gray8 = cv2.normalize(gray, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    else:
        gray8 = gray
    corners, ids, _ = _detector(d, refine).detectMarkers(gray8)
    if ids is None:
        return []
    out: list[MarkerDetection] = []
    c0s = [np.asarray(c, dtype=np.float64).reshape(4, 2) for c in corners]
    if refine != "edges":
        return [
            MarkerDetection(id=int(i), corners_px=c0)
            for c0, i in zip(c0s, ids.ravel(), strict=True)
        ]
    out = [
        MarkerDetection(id=int(i), corners_px=c0, corners0_px=c0)
        for c0, i in zip(c0s, ids.ravel(), strict=True)
    ]
    if not linearize or gray.dtype != np.uint8:
        lin = gray.astype(np.float32) / (255.0 if gray.dtype == np.uint8 else 1.0)
        return refine_detections(lin, out, d, camera_matrix, dist_coeffs, edge_floor_px)
    if contrast == "estimate":
        from reconstruct.tone import estimate_contrast

        contrast = estimate_contrast(
            [(gray, out, camera_matrix, dist_coeffs)], d, edge_floor_px=edge_floor_px
        ).contrast
    lin = _linear(gray, float(contrast))
    out = refine_detections(lin, out, d, camera_matrix, dist_coeffs, edge_floor_px)
    return [replace(o, contrast=float(contrast)) for o in out]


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
    from reconstruct.tone import correct_clipped

    bits = _marker_bits(dictionary)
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
    if np.max(np.linalg.norm(und - und0, axis=1)) > max(2.0, 0.3 * cell_px):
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
