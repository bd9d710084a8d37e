"""The fine-crack panel of the sample site: its layout, the wall's texture, the
markers, and the analytic pixel coverage the close-up renderer integrates them with.

Panel frame: millimetres, x right, y up, z out of the wall; see `sample_site.closeups`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

MARKER_ID = 40
MARKER_SIZE_MM = 40.0
MARKER_CENTER_MM = (44.0, 0.0)
CHESS_SQUARE_MM = 20.0
CHESS_ORIGIN_MM = (-62.0, -30.0)  # lower-left corner of the 3×3 squares
CRACK_ID = "H1"
CRACK_X_MM = 12.0
#: (width mm, y from, y to): segments of the hairline crack, top to bottom.
CRACK_SEGMENTS: tuple[tuple[float, float, float], ...] = (
    (0.5, 30.0, 36.0),
    (0.308, 18.0, 30.0),
    (1.0, 12.0, 18.0),
    (0.227, 0.0, 12.0),
    (0.75, -6.0, 0.0),
    (0.127, -18.0, -6.0),
    (0.4, -24.0, -18.0),
    (0.308, -36.0, -24.0),
)
JOINT_Y_MM = (-50.0, -40.0)
LAYOUT_MM = (-70.0, -53.0, 72.0, 40.0)  # x0, y0, x1, y1 of what a close-up must show
NEEDED_MM = (-68.0, -38.0, 68.0, 38.0)  # markers' cards and the crack: must be in frame


# --- analytic coverage -----------------------------------------------------------------


def _box2_cdf(t: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """CDF at t of the sum of two centred uniforms of widths p and q (the projection
    of a parallelogram pixel footprint on a line)."""
    p = np.maximum(p, 1e-9)
    q = np.maximum(q, 1e-9)

    def r2(v: np.ndarray) -> np.ndarray:
        return np.square(np.maximum(v, 0.0))

    a, b = 0.5 * (p + q), 0.5 * np.abs(p - q)
    return (r2(t + a) - r2(t + b) - r2(t - b) + r2(t - a)) / (2.0 * p * q)


def _interval_cover(
    u: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray, p: np.ndarray, q: np.ndarray
) -> np.ndarray:
    """Fraction of a footprint centred at u (projected widths p, q) inside [lo, hi].

    Exact (closed form) near the interval's ends; 0 or 1 away from them, where the
    footprint lies wholly outside or inside.
    """
    e = 0.5 * (p + q)
    lo_a = np.broadcast_to(lo, u.shape)
    hi_a = np.broadcast_to(hi, u.shape)
    out = ((u - lo_a > e) & (hi_a - u > e)).astype(np.float64)
    edge = (np.abs(u - lo_a) <= e) | (np.abs(hi_a - u) <= e)
    if edge.any():
        ue, pe, qe = u[edge], np.broadcast_to(p, u.shape)[edge], np.broadcast_to(q, u.shape)[edge]
        out[edge] = _box2_cdf(hi_a[edge] - ue, pe, qe) - _box2_cdf(lo_a[edge] - ue, pe, qe)
    return out


def _rect_cover(X, Y, jac, x0, x1, y0, y1) -> np.ndarray:
    cx = _interval_cover(X, x0, x1, np.abs(jac[0]), np.abs(jac[1]))
    cy = _interval_cover(Y, y0, y1, np.abs(jac[2]), np.abs(jac[3]))
    return cx * cy


def crack_center_x(y: np.ndarray) -> np.ndarray:
    """Centre line of the crack, x (mm) as a function of y (mm), panel frame."""
    return CRACK_X_MM + 1.5 * np.sin(2 * np.pi * y / 37.0) + 0.6 * np.sin(2 * np.pi * y / 11.0 + 1)


def crack_center_dxdy(y: np.ndarray) -> np.ndarray:
    return 1.5 * 2 * np.pi / 37.0 * np.cos(2 * np.pi * y / 37.0) + 0.6 * 2 * np.pi / 11.0 * np.cos(
        2 * np.pi * y / 11.0 + 1
    )


def crack_width_mm(y: np.ndarray) -> np.ndarray:
    """True width (mm) at panel height y; 0 outside the crack, tapering over 2 mm at its ends."""
    y = np.asarray(y, dtype=np.float64)
    w = np.zeros_like(y)
    for width, y0, y1 in CRACK_SEGMENTS:
        w = np.where((y >= y0) & (y < y1), width, w)
    top, bottom = CRACK_SEGMENTS[0][2], CRACK_SEGMENTS[-1][1]
    taper = np.clip(np.minimum(top - y, y - bottom) / 2.0, 0.0, 1.0)
    return w * taper


# --- the wall's texture ----------------------------------------------------------------


class _Surface:
    """Band-limited albedo of the panel, the same in every photo (seeded by the site)."""

    def __init__(self, seed: int) -> None:
        self.seed = seed
        rng = np.random.default_rng(seed + 1000)
        x0, y0, x1, y1 = LAYOUT_MM
        self.stains = [
            (rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(8, 25), rng.uniform(0.1, 0.25))
            for _ in range(5)
        ]
        n_pits = int(0.03 * (x1 - x0) * (y1 - y0))
        self.pits = np.column_stack(
            [
                rng.uniform(x0, x1, n_pits),
                rng.uniform(y0, y1, n_pits),
                rng.uniform(0.08, 0.35, n_pits),
                rng.uniform(0.15, 0.45, n_pits),
            ]
        )
        self._lattices: dict[tuple[int, float], np.ndarray] = {}

    def _lattice(self, key: int, spacing_mm: float) -> np.ndarray:
        k = (key, spacing_mm)
        if k not in self._lattices:
            x0, y0, x1, y1 = LAYOUT_MM
            nx = int((x1 - x0) / spacing_mm) + 4
            ny = int((y1 - y0) / spacing_mm) + 4
            rng = np.random.default_rng(hash((self.seed, key, round(spacing_mm * 1e4))) % 2**32)
            self._lattices[k] = rng.standard_normal((ny, nx)).astype(np.float32)
        return self._lattices[k]

    def noise(
        self,
        X: np.ndarray,
        Y: np.ndarray,
        gsd_mm: float,
        key: int,
        *,
        coarse_mm: float,
        fine_mm: float = 0.03,
        slope: float = 0.6,
    ) -> np.ndarray:
        """Sum of value-noise octaves from `coarse_mm` down to what the pixels resolve."""
        x0, y0 = LAYOUT_MM[0], LAYOUT_MM[1]
        out = np.zeros(X.shape, np.float32)
        total = 0.0
        lam = coarse_mm
        while lam >= fine_mm:
            amp = lam**slope
            total += amp**2
            if lam > 3.0 * gsd_mm:  # finer octaves average out within a pixel
                lat = self._lattice(key, lam)
                mx = ((X - x0) / lam + 1).astype(np.float32)
                my = ((Y - y0) / lam + 1).astype(np.float32)
                out += amp * cv2.remap(lat, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
            lam /= 2.0
        return out / math.sqrt(total)

    def paint_pits(
        self,
        a: np.ndarray,
        X: np.ndarray,
        Y: np.ndarray,
        h_px: np.ndarray,
        row0: int,
        gsd_mm: float,
    ) -> None:
        """Darken small pits (discs) in place; `a` covers image rows row0… of the crop."""
        g = max(gsd_mm, 1e-6)
        p = np.column_stack([self.pits[:, :2], np.ones(len(self.pits))]) @ h_px.T
        uv = p[:, :2] / p[:, 2:3]
        for (px, py, pr, pc), (u, v) in zip(self.pits, uv, strict=True):
            rad = pr / g + 3
            c0, c1 = int(u - rad), int(u + rad) + 2
            r0, r1 = int(v - rad) - row0, int(v + rad) + 2 - row0
            c0, r0 = max(c0, 0), max(r0, 0)
            c1, r1 = min(c1, a.shape[1]), min(r1, a.shape[0])
            if c0 >= c1 or r0 >= r1:
                continue
            d = np.hypot(X[r0:r1, c0:c1] - px, Y[r0:r1, c0:c1] - py)
            a[r0:r1, c0:c1] *= 1.0 - pc * np.clip(0.5 + (pr - d) / g, 0.0, 1.0)

    def albedo(self, X: np.ndarray, Y: np.ndarray, jac: tuple, gsd_mm: float) -> np.ndarray:
        """Albedo (linear, 0–1) of stone, mortar joint, stains and pits."""
        stone = 0.42 + 0.08 * self.noise(X, Y, gsd_mm, 1, coarse_mm=16.0, slope=0.45)
        jy0, jy1 = JOINT_Y_MM
        pq = (np.abs(jac[2]), np.abs(jac[3]))
        in_joint = _interval_cover(Y, jy0, jy1, *pq)
        mortar = 0.58 + 0.07 * self.noise(X, Y, gsd_mm, 3, coarse_mm=2.0, fine_mm=0.1, slope=0.2)
        a = stone * (1 - in_joint) + mortar * in_joint
        # Thin shadow lines where the stone meets the joint: straight, dark, crack-like.
        for y_edge, w_edge in ((jy1 - 0.25, 0.4), (jy0 + 0.2, 0.3)):
            a *= 1.0 - 0.45 * _interval_cover(Y, y_edge - w_edge / 2, y_edge + w_edge / 2, *pq)
        for sx, sy, rad, depth in self.stains:
            d2 = ((X - sx) ** 2 + (Y - sy) ** 2) / rad**2
            a *= 1.0 - depth * np.exp(
                -d2 * (1.0 + 0.3 * self.noise(X, Y, gsd_mm, 4, coarse_mm=4.0))
            )
        return np.clip(a, 0.02, 1.0)


# --- markers ---------------------------------------------------------------------------


def _aruco_bits() -> np.ndarray:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    img = cv2.aruco.generateImageMarker(d, MARKER_ID, 6)
    return img < 128  # (6, 6) True = black, row 0 at the top


def _window(X: np.ndarray, Y: np.ndarray, x0: float, x1: float, y0: float, y1: float):
    """Row/column slices of the pixels whose panel coordinates fall in a box, or None."""
    inside = (x0 <= X) & (x1 >= X) & (y0 <= Y) & (y1 >= Y)
    rows = np.flatnonzero(inside.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(inside.any(axis=0))
    return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)


def _paint_grid(out, X, Y, jac, x_edges, y_edges, black_cells, margin_mm: float) -> None:
    """Paint, in place, a white card with black cells (cell (i, j): column i, row j
    counted from y_edges[0]) on `out`."""
    white, black = 0.86, 0.035
    x0, x1 = x_edges[0] - margin_mm, x_edges[-1] + margin_mm
    y0, y1 = y_edges[0] - margin_mm, y_edges[-1] + margin_mm
    win = _window(X, Y, x0 - 1, x1 + 1, y0 - 1, y1 + 1)
    if win is None:
        return
    Xw, Yw = X[win], Y[win]
    jw = tuple(j[win] for j in jac)
    pxq = (np.abs(jw[0]), np.abs(jw[1]))
    pyq = (np.abs(jw[2]), np.abs(jw[3]))
    card = _interval_cover(Xw, x0, x1, *pxq) * _interval_cover(Yw, y0, y1, *pyq)
    o = out[win] * (1 - card) + card * white
    cols = [_interval_cover(Xw, a, b, *pxq) for a, b in zip(x_edges[:-1], x_edges[1:], strict=True)]
    rows = [_interval_cover(Yw, a, b, *pyq) for a, b in zip(y_edges[:-1], y_edges[1:], strict=True)]
    for i, j in black_cells:
        o -= cols[i] * rows[j] * (white - black)
    out[win] = o


def _markers_reflectance(X, Y, jac, base: np.ndarray) -> np.ndarray:
    """Paint the white cards and black cells of both markers over `base`."""
    out = base.copy()
    cx0, cy0 = CHESS_ORIGIN_MM
    s = CHESS_SQUARE_MM
    chess = [(i, j) for i in range(3) for j in range(3) if (i + j) % 2 == 0]
    _paint_grid(
        out, X, Y, jac, [cx0 + i * s for i in range(4)], [cy0 + j * s for j in range(4)], chess, 6.0
    )
    mx, my = MARKER_CENTER_MM
    half = MARKER_SIZE_MM / 2
    cell = MARKER_SIZE_MM / 6
    bits = _aruco_bits()  # bit row 0 is the top row: grid row 5 - r counted from the bottom
    cells = [(i, 5 - r) for r in range(6) for i in range(6) if bits[r, i]]
    xe = [mx - half + i * cell for i in range(7)]
    ye = [my - half + j * cell for j in range(7)]
    _paint_grid(out, X, Y, jac, xe, ye, cells, 6.0)
    return out
