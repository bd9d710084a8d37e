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
from collections.abc import Callable, Hashable
from dataclasses import dataclass, replace
from typing import Literal, cast

import cv2
import numpy as np

from fortezza.errors import UserError
from reconstruct.edges import EDGE_OFFSET_FLOOR_PX
from reconstruct.refine import (
    CLIPPED_FRACTION,
    MAX_CELL_PX,
    MIN_CELL_PX,
    MarkerDetection,
    border_samples,
    refine_detections,
)
from reconstruct.tone import (
    CONTRAST_BOUND,
    GAMMAS,
    SRGB,
    Response,
    between_photos_se,
    linear_lut,
    robust_mean,
    thinning_to_shift,
)

__all__ = [
    "CLIPPED_FRACTION",
    "MarkerDetection",
    "MarkerPatches",
    "ResponseEstimate",
    "aruco_dictionary",
    "detect_markers",
    "estimate_response",
    "refine_detections",
    "refit",
]

logger = logging.getLogger(__name__)

Refine = Literal["edges", "subpix", "none"]


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """`cv2.aruco.Dictionary` from its predefined name, e.g. "DICT_4X4_50"."""
    code = getattr(cv2.aruco, name, None)
    if not name.startswith("DICT_") or not isinstance(code, int):
        known = ", ".join(sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_")))
        raise UserError(f"unknown ArUco dictionary {name!r}; use one of: {known}")
    return cv2.aruco.getPredefinedDictionary(code)


def _to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        if image.shape[2] == 4:
            return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim != 2:
        raise ValueError(f"detect_markers: expected (H, W) or (H, W, 3), got {image.shape}")
    return image


def _linear(gray: np.ndarray | MarkerPatches, response: Response = SRGB) -> np.ndarray:
    """Encoded uint8 → linear light in [0, 1] (float32) through the inverse response.
    MarkerPatches stay patches (they index like the image they stand in for)."""
    if isinstance(gray, MarkerPatches):
        return cast(np.ndarray, gray.mapped(linear_lut(response)))
    if gray.dtype == np.uint8:
        return linear_lut(response)[gray]
    return gray.astype(np.float32)


def refit(
    gray: np.ndarray | MarkerPatches,
    dets: list[MarkerDetection],
    dictionary: cv2.aruco.Dictionary,
    camera_matrix: np.ndarray | None,
    dist_coeffs: np.ndarray | None,
    response: Response,
    edge_floor_px: float = EDGE_OFFSET_FLOOR_PX,
) -> list[MarkerDetection]:
    """Edge-fit detections again (from OpenCV's corners) through another response."""
    lin = _linear(gray, response)
    out = refine_detections(lin, dets, dictionary, camera_matrix, dist_coeffs, edge_floor_px)
    return [replace(o, response=response) for o in out]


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
    response: Response | float | Literal["estimate"] = SRGB,
    contrast: float | None = None,
) -> list[MarkerDetection]:
    """Detect ArUco markers; corners of the black square's outer boundary.

    image: (H, W) uint8 grey or (H, W, 3) BGR. dictionary: OpenCV predefined name.
    refine: "edges" (fitted edge lines, unbiased — default), "subpix" (OpenCV
    CORNER_REFINE_SUBPIX, biased small, kept as the study baseline) or "none".
    camera_matrix / dist_coeffs (OpenCV convention): when given, the edges are fitted
    as straight lines in undistorted pixel coordinates, so lens distortion does not
    bend them; the corners are returned in the original (distorted) image.
    linearize: decode uint8 intensities through `response` and fit in linear light.
    response: the camera's response (`reconstruct.tone.Response`; a number is a
    contrast term on sRGB), e.g. one measured on a whole epoch by
    `estimate_response`, or "estimate" to measure it on this image's
    well-resolved markers (sRGB when they cannot tell). contrast: shorthand for
    `response=SRGB.with_contrast(contrast)`.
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
    if contrast is not None:
        response = SRGB.with_contrast(contrast)
    if isinstance(response, str):
        resp = estimate_response(
            [(gray, out, camera_matrix, dist_coeffs)], d, edge_floor_px=edge_floor_px
        ).response
    elif isinstance(response, Response):
        resp = response
    else:
        resp = SRGB.with_contrast(float(response))
    return refit(gray, out, d, camera_matrix, dist_coeffs, resp, edge_floor_px)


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
        """The same patches through a lookup table (e.g. `reconstruct.tone.linear_lut`)."""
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


WALK_MARKERS = 40
"""Markers the search of the base curve refits at each step (the largest chosen)."""

View = tuple[np.ndarray, list[MarkerDetection], np.ndarray | None, np.ndarray | None]
"""(grey uint8 image or MarkerPatches, its detections, camera matrix, distortion)."""


@dataclass(frozen=True, kw_only=True)
class ResponseEstimate:
    """A camera response measured (or checked) on the markers of a set of photos."""

    response: Response
    """The response to fit the edges with."""
    measured: bool
    """False when the markers could not tell (too few border runs): `response` is
    then the given one, or sRGB."""
    n_samples: int
    """White runs along marker borders that measured it."""
    edge_shift_px: float
    """Mean edge shift into the black the markers show with `response`, px (~0 when
    it is right; the misfit of a given response)."""
    edge_shift_se_px: float
    """Standard error of `edge_shift_px`, inflated by √χ² when the runs scatter
    more than their fits say."""
    shift_px_srgb: float | None = None
    """Mean edge shift with plain sRGB, px (None when not evaluated)."""
    contrast_sigma: float = float("inf")
    """σ of the contrast term (inf when it was not measured)."""
    shift_per_contrast_px: float = 0.0
    """How far the edges move per unit of contrast on these photos, px."""
    at_bound: bool = False
    """The contrast term ended on ±CONTRAST_BOUND: no curve of the family fits."""
    tried: tuple[tuple[str, float, float], ...] = ()
    """(response, mean edge shift px, its σ) of every curve evaluated."""
    edge_shift_se_photos_px: float = float("inf")
    """σ of `edge_shift_px` as a property of the camera rather than of these photos
    (`tone.between_photos_se`: the photos' own spread of shifts counted): what two
    epochs' shifts with one curve may differ by (the picture-style check, the
    changes' σ). inf when not measured."""
    photo_spread_px: float = 0.0
    """Photo-to-photo spread of the shift beyond the runs' own σ, px (a curve that
    does not have the camera's shape leaves a shift that follows each photo's
    exposure and blur)."""
    edge_shift_se_mix_px: float = 0.0
    """The part of `edge_shift_se_photos_px` the photos' own shifts make (not the
    runs' measurement noise): what moves the map's corners too."""

    @property
    def fits(self) -> bool:
        """The markers are consistent with `response` (shift within 3 σ, or under
        0.005 px, i.e. 0.03 % of a 33 px square)."""
        return abs(self.edge_shift_px) <= max(3.0 * self.edge_shift_se_px, 0.005)

    @property
    def edge_shift_sigma_px(self) -> float | None:
        """σ of the edge shift this response may still leave, px: the contrast's σ
        through its slope, the misfit left over and the measurement's own error,
        doubled for curves outside the family (None when not measured)."""
        if not self.measured:
            return None
        c = (
            self.contrast_sigma * self.shift_per_contrast_px
            if np.isfinite(self.contrast_sigma)
            else 0.0
        )
        return 2.0 * float(np.sqrt(c**2 + self.edge_shift_px**2 + self.edge_shift_se_px**2))


def estimate_response(
    views: list[View],
    dictionary: cv2.aruco.Dictionary,
    *,
    edge_floor_px: float,
    given: Response | None = None,
    max_markers: int = 200,
    min_samples: int = 6,
) -> ResponseEstimate:
    """The response for which the borders of the best-resolved markers are one cell
    wide (photos of one camera and picture style).

    With `given` (declared by the user, or kept from the reference epoch) the markers
    only check it: the mean edge shift it leaves and whether that is significant.
    Otherwise the base curve is searched (sRGB, then power laws towards the side
    where the shift shrinks: `tone.GAMMAS`, with the exponent interpolated where the
    shift changes sign), then the contrast term by Gauss–Newton from the best base
    (each run's slope by a step of 0.1).
    """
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
    chosen.sort(key=lambda vd: -cv2.contourArea(vd[1].corners_px.astype(np.float32)))
    chosen = chosen[:max_markers]
    f = thinning_to_shift(nb)

    def shifts(resp: Response, n_markers: int | None) -> dict[Hashable, tuple[float, float]]:
        """Edge shift δ (px) and its variance, per white run, through `resp` (on the
        `n_markers` largest chosen markers, None: all)."""
        out: dict[Hashable, tuple[float, float]] = {}
        for v, (gray, _, K, dist) in enumerate(views):
            mine = [d for w, d in chosen[:n_markers] if w == v]
            if not mine:
                continue
            lin = _linear(gray, resp)
            # detections already fitted through this response (a first pass) are reused
            done = all(d.side_lines is not None and d.response == resp for d in mine)
            fits = (
                mine if done else refine_detections(lin, mine, dictionary, K, dist, edge_floor_px)
            )
            for j, d in enumerate(fits):
                for r, smp in enumerate(border_samples(lin, d, dictionary, K, dist)):
                    out[(v, j, r)] = (smp.thin_px * f, smp.var_px2 * f * f)
        return out

    if not chosen:
        start = given or SRGB
        return ResponseEstimate(
            response=start,
            measured=False,
            n_samples=0,
            edge_shift_px=0.0,
            edge_shift_se_px=float("inf"),
            shift_px_srgb=0.0 if start == SRGB else None,
        )
    return search_response(shifts, given=given, min_samples=min_samples, n_walk=WALK_MARKERS)


ShiftFn = Callable[[Response, "int | None"], dict[Hashable, tuple[float, float]]]
"""(response, how many of the best samples' sources to use, None: all) → per sample,
the edge shift into the black it leaves (px) and its variance."""


def search_response(
    shifts_fn: ShiftFn,
    *,
    given: Response | None = None,
    min_samples: int = 6,
    n_walk: int | None = None,
) -> ResponseEstimate:
    """The response of the family (`tone.GAMMAS`/sRGB × contrast) that leaves no mean
    edge shift, searched as `estimate_response` says, on any source of edge shifts
    (marker borders, a calibration board's squares). `n_walk`: sources used while
    walking the base curves (None: all)."""
    cache: dict[tuple[Response, int | None], dict[Hashable, tuple[float, float]]] = {}

    def shifts(resp: Response, n: int | None = None) -> dict[Hashable, tuple[float, float]]:
        if (resp, n) not in cache:
            cache[(resp, n)] = shifts_fn(resp, n)
        return cache[(resp, n)]

    tried: list[tuple[str, float, float]] = []

    def mean(resp: Response, n_markers: int | None = None) -> tuple[float, float, int]:
        vals = list(shifts(resp, n_markers).values())
        m, s, chi2 = robust_mean(vals)
        s *= float(np.sqrt(max(chi2, 1.0)))
        tried.append((resp.label, m, s))
        return m, s, len(vals)

    start = given or SRGB
    m0, s0, n0 = mean(start)
    base = ResponseEstimate(
        response=start,
        measured=n0 >= min_samples,
        n_samples=n0,
        edge_shift_px=m0 if n0 >= min_samples else 0.0,
        edge_shift_se_px=s0 if n0 >= min_samples else float("inf"),
        shift_px_srgb=m0 if start == SRGB else None,
    )
    if given is not None or n0 < min_samples:
        if not base.measured:
            return replace(base, tried=tuple(tried))
        se, tau, mix = between_photos_se(shifts(start))
        return replace(
            base,
            tried=tuple(tried),
            edge_shift_se_photos_px=se,
            photo_spread_px=tau,
            edge_shift_se_mix_px=mix,
        )

    def contrast_fit(best: Response) -> tuple[Response, float, float, int, float, float, bool]:
        """The contrast term on `best` by Gauss–Newton, slope by a step of 0.1 (not when
        the base leaves no significant shift): (response, shift, its σ, runs, σ(c),
        slope, at the bound)."""
        c0, sigma, slope, hit = 0.0, float("inf"), 0.0, False
        mb, sb, _ = mean(best)
        at0 = shifts(best)
        # on sRGB always (the former one-parameter estimate, unchanged); on a power-law
        # base only when it leaves a significant shift
        for _ in range(5 if best == SRGB or (abs(mb) > 2.0 * sb and abs(mb) > 0.004) else 0):
            h = 0.1 if c0 < 0.5 else -0.1
            at1 = shifts(best.with_contrast(c0 + h))
            keys = [k for k in at0 if k in at1]
            if len(keys) < min_samples:
                break
            d0 = np.array([at0[k][0] for k in keys])
            sl = (np.array([at1[k][0] for k in keys]) - d0) / h
            w = 1.0 / np.maximum([at0[k][1] for k in keys], 1e-8)
            ok = np.abs(d0 - np.median(d0)) < 4.0 / np.sqrt(w) + 0.05  # shadows, damaged prints
            d0, sl, w = d0[ok], sl[ok], w[ok]
            info = float(np.sum(w * sl * sl))
            if info <= 0:
                break
            slope = abs(float(np.sum(w * sl) / np.sum(w)))
            step = float(np.clip(-np.sum(w * sl * d0) / info, -0.3, 0.3))  # slope varies with c
            c_new = float(np.clip(c0 + step, -CONTRAST_BOUND, CONTRAST_BOUND))
            resid = d0 + sl * (c_new - c0)
            chi2 = float(np.sum(w * resid**2) / max(len(d0) - 1, 1))
            sigma = float(np.sqrt(max(chi2, 1.0) / info))
            hit = abs(c_new) >= CONTRAST_BOUND
            done = abs(c_new - c0) < 0.3 * sigma
            c0 = c_new
            at0 = shifts(best.with_contrast(c0))
            if done or hit:
                break
        final = best.with_contrast(c0) if np.isfinite(sigma) else best
        m, s, n = mean(final)
        if abs(m) > abs(mb):
            final, m, s = best, mb, sb  # the contrast term made it worse: keep the base
        return final, m, s, n, sigma, slope, hit

    # 1. sRGB with a picture-style contrast (what cameras write): kept when it fits
    fit = contrast_fit(SRGB)
    if fit[6] or abs(fit[1]) > max(3.0 * fit[2], 0.005):
        # 2. else the power-law base where the shift changes sign (walked from γ = 2.2
        # towards where |shift| falls, the exponent interpolated; on a subset of the
        # markers: sign and size of the shift only), with its own contrast term
        at = {SRGB: mean(SRGB, n_walk)[:2]}
        best = SRGB
        ladder = [Response(gamma=g) for g in GAMMAS]
        i = int(np.argmin([abs(g - 2.2) for g in GAMMAS]))
        at[ladder[i]] = mean(ladder[i], n_walk)[:2]
        for direction in (-1, 1):
            j = i + direction
            if not 0 <= j < len(ladder):
                continue
            at[ladder[j]] = mean(ladder[j], n_walk)[:2]
            if abs(at[ladder[j]][0]) >= abs(at[ladder[i]][0]) and np.sign(
                at[ladder[j]][0]
            ) == np.sign(at[ladder[i]][0]):
                continue  # worse this way
            while np.sign(at[ladder[j]][0]) == np.sign(at[ladder[i]][0]):
                if not 0 <= j + direction < len(ladder):
                    break
                i, j = j, j + direction
                at[ladder[j]] = mean(ladder[j], n_walk)[:2]
            break
        pw = min((r for r in at if r.gamma), key=lambda r: abs(at[r][0]))
        # a sign change between two power laws: interpolate the exponent
        for r in at:
            if (
                r.gamma
                and pw.gamma
                and r != pw
                and np.sign(at[r][0]) != np.sign(at[pw][0])
                and abs(GAMMAS.index(r.gamma) - GAMMAS.index(pw.gamma)) == 1
            ):
                ma, mb = at[pw][0], at[r][0]
                g = pw.gamma + (r.gamma - pw.gamma) * ma / (ma - mb)
                ri = Response(gamma=round(float(g), 3))
                at[ri] = mean(ri, n_walk)[:2]
                if abs(at[ri][0]) < abs(at[pw][0]):
                    pw = ri
                break
        if abs(at[pw][0]) < abs(at[SRGB][0]):
            best = pw

        if best != SRGB:
            other = contrast_fit(best)
            if abs(other[1]) < abs(fit[1]):
                fit = other
    final, m, s, n, sigma, slope, hit = fit
    se_photos, tau, mix = between_photos_se(shifts(final))
    return ResponseEstimate(
        response=final,
        measured=True,
        n_samples=n,
        edge_shift_px=m,
        edge_shift_se_px=s,
        shift_px_srgb=m0,
        contrast_sigma=sigma if final.contrast else float("inf"),
        shift_per_contrast_px=slope,
        at_bound=hit and final.contrast != 0.0,
        tried=tuple(tried),
        edge_shift_se_photos_px=se_photos,
        photo_spread_px=tau,
        edge_shift_se_mix_px=mix,
    )
