"""The reference marker of a close-up: sub-pixel corners → homography of the wall.

A close-up holds a marker of known size glued (or held) on the wall beside the
crack: an ArUco square (found by `reconstruct.detect.detect_markers`, edge-fitted
corners) or a 3×3 chessboard of known squares (Kye et al. 2021; its four inner
X-corners found here and refined with `cv2.cornerSubPix`). Four corners at known
positions on the marker plane give the homography ``H_plane_px`` from pixels to
millimetres on that plane, so that widths are measured on the surface even in an
oblique photo (the wall is taken as planar around the marker and the crack).

Plane frame: millimetres, origin at the marker's centre, x along its top edge,
y up (the marker frame of the brief, in mm).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from fortezza.errors import UserError

logger = logging.getLogger(__name__)

MarkerKind = Literal["aruco", "chessboard"]


@dataclass(frozen=True, kw_only=True)
class MarkerReference:
    """Metric reference found in one photo."""

    kind: MarkerKind
    marker_id: int | None
    """ArUco id (None for a chessboard)."""
    corners_px: np.ndarray
    """(4, 2) float64 pixels (OpenCV convention) of the reference points."""
    corners_mm: np.ndarray
    """(4, 2) float64, the same points on the plane, mm (plane frame)."""
    H_plane_px: np.ndarray
    """(3, 3) homography: homogeneous pixels → plane mm."""
    side_px: float
    """Mean side of the reference square in pixels (its apparent size)."""
    obliquity_deg: float
    """Angle between the camera's line of sight and the wall's normal, estimated
    from the homography's anisotropy (0 = fronto-parallel)."""
    blur_px: float | None = None
    """Gaussian σ of the image blur at the marker's edges, px (ArUco only)."""

    def jacobian(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2, 2) d(plane mm)/d(pixel) at pixels `uv` (N, 2)."""
        return homography_jacobian(self.H_plane_px, uv)

    def gsd_mm_per_px(self, uv: np.ndarray) -> np.ndarray:
        """Local ground sample distance sqrt(|det J|), mm/px, at pixels `uv` (N, 2)."""
        return np.sqrt(np.abs(np.linalg.det(self.jacobian(np.atleast_2d(uv)))))


def homography_jacobian(h: np.ndarray, uv: np.ndarray) -> np.ndarray:
    uv = np.atleast_2d(np.asarray(uv, float))
    p = np.column_stack([uv, np.ones(len(uv))]) @ h.T
    w = p[:, 2]
    xy = p[:, :2] / w[:, None]
    jac = np.empty((len(uv), 2, 2))
    for i in range(2):
        for j in range(2):
            jac[:, i, j] = (h[i, j] - xy[:, i] * h[2, j]) / w
    return jac


def _obliquity_deg(h: np.ndarray, uv: np.ndarray) -> float:
    s = np.linalg.svd(homography_jacobian(h, uv)[0], compute_uv=False)
    return float(np.degrees(np.arccos(np.clip(s[1] / s[0], 0.0, 1.0))))


def _make_reference(kind, marker_id, corners_px, corners_mm, blur_px=None) -> MarkerReference:
    h, _ = cv2.findHomography(corners_px, corners_mm, 0)
    if h is None:
        raise UserError("the marker's corners are degenerate (no homography)")
    sides = np.linalg.norm(corners_px - np.roll(corners_px, -1, axis=0), axis=1)
    return MarkerReference(
        kind=kind,
        marker_id=marker_id,
        corners_px=corners_px,
        corners_mm=corners_mm,
        H_plane_px=h,
        side_px=float(sides.mean()),
        obliquity_deg=_obliquity_deg(h, corners_px.mean(axis=0)),
        blur_px=blur_px,
    )


def find_aruco(
    image: np.ndarray, *, dictionary: str, size_mm: float, marker_id: int | None = None
) -> MarkerReference | None:
    """The ArUco marker (the given id, or the largest one found), or None."""
    from reconstruct.detect import detect_markers

    dets = detect_markers(image, dictionary)
    if marker_id is not None:
        dets = [d for d in dets if d.id == marker_id]
    if not dets:
        return None
    det = max(dets, key=lambda d: cv2.contourArea(d.corners_px.astype(np.float32)))
    h = size_mm / 2
    mm = np.array([[-h, h], [h, h], [h, -h], [-h, -h]], float)
    return _make_reference("aruco", det.id, det.corners_px.astype(float), mm, det.blur_px)


# --- chessboard ----------------------------------------------------------------------


def _is_x_corner(gray: np.ndarray, pt: np.ndarray, radius: float) -> bool:
    """A chessboard X-corner: around it the intensity alternates dark/light 4 times."""
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    xs = pt[0] + radius * np.cos(ang)
    ys = pt[1] + radius * np.sin(ang)
    h, w = gray.shape
    if xs.min() < 0 or ys.min() < 0 or xs.max() > w - 1 or ys.max() > h - 1:
        return False
    vals = cv2.remap(
        gray.astype(np.float32),
        xs.astype(np.float32)[None],
        ys.astype(np.float32)[None],
        cv2.INTER_LINEAR,
    )[0]
    lo, hi = np.percentile(vals, [10, 90])
    if hi - lo < 40:
        return False
    b = vals > 0.5 * (lo + hi)
    changes = int(np.count_nonzero(b != np.roll(b, 1)))
    return changes == 4 and 0.35 < b.mean() < 0.65


def x_corner_candidates(gray: np.ndarray, *, max_points: int = 400) -> np.ndarray:
    """Harris corners of `gray` (uint8) that are chessboard X-corners, (N, 2) px."""
    pts = cv2.goodFeaturesToTrack(
        gray, maxCorners=max_points, qualityLevel=0.02, minDistance=8, useHarrisDetector=True
    )
    if pts is None:
        return np.zeros((0, 2))
    pts = pts.reshape(-1, 2).astype(float)
    out = []
    for p in pts:
        if any(_is_x_corner(gray, p, r) for r in (4.0, 8.0, 16.0)):
            out.append(p)
    return np.array(out).reshape(-1, 2)


def _square_quadruple(pts: np.ndarray) -> np.ndarray | None:
    """The 4 points of `pts` that best form a square (a 3×3 board's inner corners),
    ordered around it; None if there is none."""
    n = len(pts)
    if n < 4:
        return None
    best, best_err = None, 0.15
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    for i in range(n):
        for j in range(i + 1, n):
            # i, j as a side: the other two at ±90° of the side, same length.
            v = pts[j] - pts[i]
            perp = np.array([-v[1], v[0]])
            for sgn in (1, -1):
                k_pred, l_pred = pts[j] + sgn * perp, pts[i] + sgn * perp
                k = int(np.argmin(np.linalg.norm(pts - k_pred, axis=1)))
                m = int(np.argmin(np.linalg.norm(pts - l_pred, axis=1)))
                if len({i, j, k, m}) < 4:
                    continue
                err = (np.linalg.norm(pts[k] - k_pred) + np.linalg.norm(pts[m] - l_pred)) / max(
                    d[i, j], 1e-9
                )
                if err < best_err:
                    best, best_err = np.array([pts[i], pts[j], pts[k], pts[m]]), err
    return best


def find_chessboard(image: np.ndarray, *, square_mm: float) -> MarkerReference | None:
    """The four inner corners of a 3×3 chessboard, sub-pixel, or None."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    scale = 1.0
    small = gray
    while max(small.shape) > 2000:
        small = cv2.pyrDown(small)
        scale *= 2.0
    cand = x_corner_candidates(small)
    quad = _square_quadruple(cand)
    if quad is None:
        return None
    quad = quad * scale
    side = float(np.mean(np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)))
    win = int(np.clip(side / 6, 3, 60))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    refined = cv2.cornerSubPix(
        gray.astype(np.float32),
        quad.astype(np.float32).reshape(-1, 1, 2),
        (win, win),
        (-1, -1),
        crit,
    ).reshape(-1, 2)
    h = square_mm / 2
    mm = np.array([[-h, h], [h, h], [h, -h], [-h, -h]], float)
    return _make_reference("chessboard", None, refined.astype(float), mm)


def find_reference(
    image: np.ndarray,
    *,
    marker_size_mm: float,
    chessboard: bool = False,
    dictionary: str = "DICT_4X4_50",
    marker_id: int | None = None,
    min_side_px: float = 40.0,
    max_obliquity_deg: float = 60.0,
) -> MarkerReference:
    """The metric reference of a close-up; raises `UserError` saying what is wrong.

    marker_size_mm: the ArUco black square's side, or (chessboard) one square's side.
    """
    ref = (
        find_chessboard(image, square_mm=marker_size_mm)
        if chessboard
        else find_aruco(image, dictionary=dictionary, size_mm=marker_size_mm, marker_id=marker_id)
    )
    what = (
        "3×3 chessboard"
        if chessboard
        else f"{dictionary} marker" + (f" id {marker_id}" if marker_id is not None else "")
    )
    if ref is None:
        raise UserError(
            f"no {what} found in the photo: take the close-up with the whole marker in view, "
            "sharp and not in glare"
        )
    if ref.side_px < min_side_px:
        raise UserError(
            f"the {what} is only {ref.side_px:.0f} px wide (need ≥ {min_side_px:.0f} px for a "
            "reliable scale): move closer or use a longer lens"
        )
    if ref.obliquity_deg > max_obliquity_deg:
        raise UserError(
            f"the photo is {ref.obliquity_deg:.0f}° oblique to the wall (limit "
            f"{max_obliquity_deg:.0f}°): take it more squarely"
        )
    return ref
