"""Width profile of a crack in one close-up: marker → plane, crack → sub-pixel widths.

1. `reference.find_reference`: the marker's sub-pixel corners give the homography
   of the wall plane (pixels → mm), its blur σ, its size in pixels and obliquity.
2. `segment.segment_cracks` at a working resolution (≤ `work_max_px` per side):
   crack pixels, the marker (and its card) excluded; the main component's
   skeleton becomes an ordered, smoothed centre line in full-resolution pixels.
3. Stations every `step_mm` along it: an intensity profile across the crack
   (linear light, full resolution, averaged over a few parallel lines) goes to
   `profile.bar_width`. First free fits; where the crack is resolved they give
   its floor (the gap's intensity) and the blur; then every station is refitted
   with that floor, which is what measures widths below 2–3 px.
4. Pixels → millimetres through the homography's local Jacobian J: a width of
   w px across an image direction t is ``w · |det J| / ‖J t‖`` mm on the wall.

Raises `UserError` (never a made-up number) for: no marker, marker too small or too
oblique, saturated photo, no crack found.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

from fortezza.errors import UserError
from overlays.cracks.profile import BarWidth, bar_width
from overlays.cracks.reference import MarkerReference, find_reference
from overlays.cracks.segment import SegmentParams, crack_paths, segment_cracks
from overlays.cracks.single import crack_width, load_calibration

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class MeasureParams:
    """Options of `measure_photo`."""

    step_mm: float = 0.25
    """Spacing of the width stations along the crack, mm on the wall."""
    work_max_px: int = 1400
    """Longest side of the image the crack is segmented on (widths are measured at
    full resolution)."""
    min_crack_mm: float = 5.0
    """Shortest crack measured, mm along it (all its pieces together)."""
    min_piece_mm: float = 2.0
    """Shortest piece of crack kept, mm on the wall."""
    tangent_px: float = 8.0
    """Half-chord over which the crack's local direction is taken, pixels."""
    average_px: int = 5
    """Parallel profiles averaged at each station (spread along the crack)."""
    saturated_fraction: float = 0.02
    """Fraction of clipped pixels around the crack beyond which the photo is rejected."""
    local_background_px: float | None = 3.0
    """Each station is fitted again with the background right beside the crack's edges
    (this many pixels beyond 3σ of each edge, `bar_width`): a stain or a swell of the
    texture around the crack would otherwise be read as width and blur. None: the
    background of the whole profile."""
    max_blur_px: float = 3.0
    """Blur σ at the marker's edges (or, without an ArUco marker, fitted across the
    crack) beyond which the photo is refused as out of focus, pixels."""
    segment: SegmentParams = field(default_factory=SegmentParams)
    """Crack segmentation parameters."""
    segment_method: str = "classical"
    """"classical" (the ridge method, validated on the close-ups' widths), "learned"
    (`learned.segment_learned`, better on real masonry; classical when the model file
    is absent) or "auto" (learned when the model file is present)."""


@dataclass(frozen=True, kw_only=True)
class Station:
    """One width measurement along the crack."""

    s_mm: float
    """Distance along the crack from its first end, mm on the wall."""
    width_mm: float
    sigma_mm: float
    x_px: float
    y_px: float
    width_px: float
    """Width across the crack in the image, pixels."""
    gsd_mm_per_px: float
    """Local ground sample distance sqrt(|det J|)."""


@dataclass(frozen=True, kw_only=True)
class PhotoMeasurement:
    """Result of `measure_photo` (status "ok"; failures raise)."""

    reference: MarkerReference
    stations: tuple[Station, ...]
    path_px: tuple[np.ndarray, ...]
    """Smoothed centre line, (N, 2) full-resolution pixels per piece of the crack."""
    mask_work: np.ndarray
    """Crack mask at the working resolution."""
    work_scale: float
    """Full-resolution pixels per working pixel."""
    floor: float
    """Intensity of the crack's gap: linear light from resolved stations, or the
    8-bit median of the single-profile fits."""
    floor_from: str
    """"resolved stations", or "calibrated contrast (...)" where no station was
    resolved and each was measured by `single.crack_width`."""
    blur_px: float
    gsd_mm_per_px: float
    """GSD at the crack (median over stations)."""

    @property
    def widths_mm(self) -> np.ndarray:
        return np.array([s.width_mm for s in self.stations])

    def max_station(self) -> Station:
        """Station of the maximum of the width profile smoothed over 5 stations
        (a single noisy station does not make the maximum)."""
        w = self.widths_mm
        k = min(5, len(w))
        sm = np.array([np.median(w[max(0, i - k // 2) : i + k // 2 + 1]) for i in range(len(w))])
        return self.stations[int(np.argmax(sm))]


_V = np.arange(256, dtype=np.float64) / 255.0
_SRGB_TO_LINEAR = np.where(_V <= 0.04045, _V / 12.92, ((_V + 0.055) / 1.055) ** 2.4).astype(
    np.float32
)


def srgb_to_linear(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 linear light (mean of the linearised channels) from uint8."""
    if image.ndim == 2:
        return _SRGB_TO_LINEAR[image]
    out = _SRGB_TO_LINEAR[image[..., 0]]
    for k in range(1, image.shape[2]):
        out += _SRGB_TO_LINEAR[image[..., k]]
    out /= image.shape[2]
    return out


def _grown_quad(corners_px: np.ndarray, factor: float) -> np.ndarray:
    c = corners_px.mean(axis=0)
    return c + factor * (corners_px - c)


def _marker_exclusion(
    image: np.ndarray, ref: MarkerReference, shape: tuple[int, int], scale: float, dictionary: str
) -> np.ndarray:
    """Working-resolution mask of the reference marker with its card (the square
    grown by 40 %) and of any 3×3 chessboard in view (its inner square grown to the
    board and card): their edges are not cracks."""
    from overlays.cracks.reference import find_chessboard

    quads = []
    if ref.kind == "aruco":
        quads.append(_grown_quad(ref.corners_px, 1.4))
        board = find_chessboard(image, square_mm=1.0)
        if board is not None:
            quads.append(_grown_quad(board.corners_px, 3.8))
    else:
        from reconstruct.detect import detect_markers

        quads.append(_grown_quad(ref.corners_px, 3.8))
        quads += [
            _grown_quad(d.corners_px, 1.4) for d in detect_markers(image, dictionary, refine="none")
        ]
    m = np.zeros(shape, np.uint8)
    for q in quads:
        cv2.fillConvexPoly(m, np.round(q / scale).astype(np.int32), 1)
    return m.astype(bool)


def _smooth_path(path: np.ndarray, sigma: float) -> np.ndarray:
    return np.column_stack(
        [
            gaussian_filter1d(path[:, 0], sigma, mode="nearest"),
            gaussian_filter1d(path[:, 1], sigma, mode="nearest"),
        ]
    )


def _join_paths(paths: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """Order the pieces of a crack end to end: start from the piece with an end
    farthest along the cracks' main direction, then take the nearest piece each time,
    oriented so that it starts near where the previous one ended."""
    pts = np.vstack(paths)
    axis = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)[2][0]
    left = list(range(len(paths)))
    i0 = int(np.argmin([min(q[0] @ axis, q[-1] @ axis) for q in paths]))
    q = paths[i0] if paths[i0][0] @ axis <= paths[i0][-1] @ axis else paths[i0][::-1]
    out = [q]
    left.remove(i0)
    while left:
        end = out[-1][-1]
        d = [
            (min(np.linalg.norm(paths[i][0] - end), np.linalg.norm(paths[i][-1] - end)), i)
            for i in left
        ]
        _, i = min(d)
        q = paths[i]
        out.append(q if np.linalg.norm(q[0] - end) <= np.linalg.norm(q[-1] - end) else q[::-1])
        left.remove(i)
    return tuple(out)


def _profiles(
    lin: np.ndarray,
    centers: np.ndarray,
    normals: np.ndarray,
    tangents: np.ndarray,
    half_len: np.ndarray,
    n_avg: int,
) -> list[np.ndarray]:
    out = []
    for c, n, t, hl in zip(centers, normals, tangents, half_len, strict=True):
        k = np.arange(-int(hl), int(hl) + 1, dtype=np.float32)
        offs = np.linspace(-(n_avg - 1) / 2, (n_avg - 1) / 2, n_avg, dtype=np.float32)
        xs = c[0] + k[None, :] * n[0] + offs[:, None] * t[0]
        ys = c[1] + k[None, :] * n[1] + offs[:, None] * t[1]
        v = cv2.remap(
            lin,
            xs.astype(np.float32),
            ys.astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=np.nan,
        )
        out.append(v.mean(axis=0))
    return out


def measure_photo(
    image: np.ndarray,
    *,
    marker_size_mm: float,
    chessboard: bool = False,
    dictionary: str = "DICT_4X4_50",
    marker_id: int | None = None,
    params: MeasureParams | None = None,
) -> PhotoMeasurement:
    """Width profile of the main crack in a close-up (BGR or gray uint8)."""
    p = params or MeasureParams()
    if image is None or image.size == 0:
        raise UserError("the photo could not be read (empty or not an image)")
    ref = find_reference(
        image,
        marker_size_mm=marker_size_mm,
        chessboard=chessboard,
        dictionary=dictionary,
        marker_id=marker_id,
    )
    if ref.blur_px is not None and ref.blur_px > p.max_blur_px:
        raise UserError(_out_of_focus(ref.blur_px, "at the marker's edges"))
    gray8 = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    seg_mask, scale, path = _find_crack(image, gray8, ref, p, dictionary)
    _check_saturation(image, gray8, path, p)
    st = _stations(ref, path, p)
    # Profile half-length from the segmentation's local width.
    dist = cv2.distanceTransform(seg_mask.astype(np.uint8), cv2.DIST_L2, 3)
    iy = np.clip(
        np.round((st.centers[:, 1] - (scale - 1) / 2) / scale).astype(int), 0, dist.shape[0] - 1
    )
    ix = np.clip(
        np.round((st.centers[:, 0] - (scale - 1) / 2) / scale).astype(int), 0, dist.shape[1] - 1
    )
    half_len = np.clip(2.5 * 2.0 * dist[iy, ix] * scale + 8.0, 8.0, 200.0)
    lin = srgb_to_linear(image)
    profiles = _profiles(lin, st.centers, st.normals, st.tangents, half_len, p.average_px)
    fits, floor, floor_from, blur = _fit_profiles(profiles, gray8, st, half_len, p)
    stations = []
    for i, r in fits:
        c_img = st.centers[i] + (r.center_px - int(half_len[i])) * st.normals[i]
        j = ref.jacobian(c_img[None])[0]
        det = abs(np.linalg.det(j))
        along = np.linalg.norm(j @ st.tangents[i])
        mm_per_px = det / max(along, 1e-12)
        stations.append(
            Station(
                s_mm=float(st.s_mm[i]),
                width_mm=float(r.width_px * mm_per_px),
                sigma_mm=float(r.sigma_px * mm_per_px),
                x_px=float(c_img[0]),
                y_px=float(c_img[1]),
                width_px=float(r.width_px),
                gsd_mm_per_px=float(np.sqrt(det)),
            )
        )
    if len(stations) < 3:
        raise UserError(
            "the crack was found but its width could not be fitted (too faint or too noisy)"
        )
    return PhotoMeasurement(
        reference=ref,
        stations=tuple(stations),
        path_px=path,
        mask_work=seg_mask,
        work_scale=scale,
        floor=floor,
        floor_from=floor_from,
        blur_px=float(blur) if blur is not None else float("nan"),
        gsd_mm_per_px=float(np.median([s.gsd_mm_per_px for s in stations])),
    )


def _out_of_focus(blur_px: float, where: str) -> str:
    return (
        f"the close-up is out of focus (blur σ {blur_px:.1f} px {where}): widths would be "
        "guesses; refocus on the crack and retake it"
    )


def _find_crack(
    image: np.ndarray, gray8: np.ndarray, ref: MarkerReference, p: MeasureParams, dictionary: str
) -> tuple[np.ndarray, float, tuple[np.ndarray, ...]]:
    """(crack mask at the working resolution, full px per working px, the ordered
    smoothed centre line in full-resolution pixels)."""
    scale = 1.0
    work = gray8
    while max(work.shape) > p.work_max_px:
        work = cv2.pyrDown(work)
        scale *= 2.0
    excl = _marker_exclusion(image, ref, work.shape, scale, dictionary)
    gsd0 = float(ref.gsd_mm_per_px(ref.corners_px.mean(axis=0, keepdims=True))[0])
    # The scale is known: pieces of crack are kept from `min_piece_mm` on the wall
    # (a far photo's crack may break where it is narrowest).
    piece_px = p.min_piece_mm / (gsd0 * scale)
    seg_params = dataclasses.replace(
        p.segment, min_length_px=int(np.clip(piece_px, 8, p.segment.min_length_px))
    )
    if p.segment_method == "classical":
        seg = segment_cracks(work, seg_params, exclude=excl)
    else:
        from overlays.cracks.learned import LearnedParams, segment_auto

        lp = LearnedParams(classical=seg_params, min_length_px=seg_params.min_length_px)
        seg = segment_auto(work, method=p.segment_method, params=lp, exclude=excl)
    paths = crack_paths(seg.mask, min_length_px=max(piece_px, 8.0))
    if not paths:
        raise UserError(
            "no crack found beside the marker (nothing line-like and dark enough, at least "
            f"{p.min_crack_mm:g} mm long): check focus and framing"
        )
    path = _join_paths([_smooth_path(q * scale + (scale - 1) / 2.0, sigma=3.0) for q in paths])
    return seg.mask, scale, path


def _check_saturation(
    image: np.ndarray, gray8: np.ndarray, path: tuple[np.ndarray, ...], p: MeasureParams
) -> None:
    """Clipped pixels around the crack make the area deficit meaningless: refuse."""
    band = np.zeros_like(gray8, np.uint8)
    for q in path:
        cv2.polylines(band, [np.round(q).astype(np.int32)], False, 1, thickness=15)
    clipped = (image >= 254).any(axis=2) if image.ndim == 3 else image >= 254
    if np.count_nonzero(clipped & (band > 0)) > p.saturated_fraction * np.count_nonzero(band):
        raise UserError(
            "the photo is saturated around the crack (clipped highlights): retake it with "
            "less exposure"
        )


@dataclass(frozen=True, kw_only=True)
class _Stations:
    centers: np.ndarray
    """(N, 2) full-resolution pixels."""
    tangents: np.ndarray
    """(N, 2) unit directions along the crack."""
    normals: np.ndarray
    s_mm: np.ndarray
    """(N,) distance along the crack, mm on the wall."""


def _stations(ref: MarkerReference, path: tuple[np.ndarray, ...], p: MeasureParams) -> _Stations:
    """Stations every `step_mm` on the wall, along each piece of the crack in turn."""
    centers_l, tang_l, st_l = [], [], []
    s_off = 0.0
    for q in path:
        jac = ref.jacobian(q)
        seg_mm = np.einsum("nij,nj->ni", jac[:-1], np.diff(q, axis=0))
        s_mm = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg_mm, axis=1))])
        st = np.arange(0.5 * p.step_mm, s_mm[-1], p.step_mm)
        if st.size < 2:
            continue
        c = np.column_stack([np.interp(st, s_mm, q[:, 0]), np.interp(st, s_mm, q[:, 1])])
        # Direction over a chord of ±tangent_px: the skeleton's staircase would
        # tilt a local tangent by tens of degrees, and a profile cut obliquely
        # across the crack reads it wider.
        s_px = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])
        sp = np.interp(st, s_mm, s_px)
        lo = np.column_stack([np.interp(sp - p.tangent_px, s_px, q[:, k]) for k in range(2)])
        hi = np.column_stack([np.interp(sp + p.tangent_px, s_px, q[:, k]) for k in range(2)])
        t = hi - lo
        centers_l.append(c)
        tang_l.append(t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9))
        st_l.append(st + s_off)
        s_off += s_mm[-1]
    if s_off < p.min_crack_mm or not centers_l:
        raise UserError(f"the crack found is only {s_off:.1f} mm long: nothing to measure")
    tang = np.vstack(tang_l)
    return _Stations(
        centers=np.vstack(centers_l),
        tangents=tang,
        normals=np.column_stack([-tang[:, 1], tang[:, 0]]),
        s_mm=np.concatenate(st_l),
    )


def _fit_profiles(
    profiles: list[np.ndarray],
    gray8: np.ndarray,
    st: _Stations,
    half_len: np.ndarray,
    p: MeasureParams,
) -> tuple[list[tuple[int, BarWidth]], float, str, float | None]:
    """Widths at the stations: ([(station index, fit)], floor, floor_from, blur σ).

    Pass 1 fits each linear-light profile freely (depth and blur). The marker's
    edge blur is not used: the profile's σ also holds the interpolation and the
    pixel's area, and a σ too small would be paid for by a wider bar. Where ≥ 5
    stations are resolved they give the floor and the blur, and pass 2 refits every
    station with them. Where none is, each station is measured on its own by the
    single-profile model calibrated on real profiles (`single.crack_width`, on the
    8-bit values), and the record says so.
    """
    local = p.local_background_px
    first = [
        bar_width(pr, local_background_px=local) if np.all(np.isfinite(pr)) else None
        for pr in profiles
    ]
    resolved = [
        f for f in first if f is not None and f.ok and f.width_px > max(3.0, 2.5 * f.blur_px)
    ]
    if len(resolved) >= 5:
        floors = np.array([f.floor for f in resolved])
        floor = float(np.median(floors))
        floor_sigma = float(1.4826 * np.median(np.abs(floors - floor)) / np.sqrt(len(floors)))
        blur = float(np.median([f.blur_px for f in resolved]))
        if blur > p.max_blur_px:
            raise UserError(_out_of_focus(blur, "across the crack"))
        kw = {"blur_sigma_px": blur, "floor": floor, "floor_sigma": floor_sigma}
        fits = [
            (i, bar_width(pr, local_background_px=local, **kw))
            for i, pr in enumerate(profiles)
            if first[i] is not None
        ]
        return [(i, r) for i, r in fits if r.ok], floor, "resolved stations", blur
    logger.info(
        "no resolved station along the crack: widths from the calibrated single-profile model"
    )
    cal = load_calibration()
    gray_profiles = _profiles(
        gray8.astype(np.float32), st.centers, st.normals, st.tangents, half_len, p.average_px
    )
    fits = [
        (i, crack_width(pr, calibration=cal))
        for i, pr in enumerate(gray_profiles)
        if np.all(np.isfinite(pr))
    ]
    fits = [(i, r) for i, r in fits if r.ok]
    if not fits:
        raise UserError(
            "no width could be fitted along the crack (no dark line across the profiles)"
        )
    floor = float(np.median([r.floor for _, r in fits]))
    blur = float(np.median([r.blur_px for _, r in fits]))
    if blur > p.max_blur_px:
        raise UserError(_out_of_focus(blur, "across the crack"))
    return fits, floor, "calibrated contrast (single-profile model, 8-bit values)", blur


def draw_overlay(image: np.ndarray, m: PhotoMeasurement, *, limit_mm: float | None) -> np.ndarray:
    """The photo with the measured crack drawn on it: stations coloured by width
    (green under the limit, red over), the marker outlined, the maximum labelled."""
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    thick = max(1, int(round(max(out.shape[:2]) / 800)))
    cv2.polylines(
        out, [np.round(m.reference.corners_px).astype(np.int32)], True, (255, 160, 0), thick
    )
    for s in m.stations:
        over = limit_mm is not None and s.width_mm > limit_mm
        cv2.circle(
            out,
            (int(round(s.x_px)), int(round(s.y_px))),
            thick + 1,
            (0, 0, 255) if over else (0, 200, 0),
            -1,
        )
    mx = m.max_station()
    pt = (int(round(mx.x_px)), int(round(mx.y_px)))
    cv2.circle(out, pt, 6 * thick, (0, 0, 255), thick)
    cv2.putText(
        out,
        f"max {mx.width_mm:.3f} mm",
        (pt[0] + 8 * thick, pt[1]),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5 * thick,
        (0, 0, 255),
        thick,
        cv2.LINE_AA,
    )
    return out
