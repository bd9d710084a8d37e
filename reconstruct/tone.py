"""Camera responses: how a photo's encoded values relate to light (curve mathematics).

Edges are located in linear light: a symmetric blur leaves a step edge exactly at
the midpoint of its two plateaus there, and nowhere else. Any error in the inverse
response moves every black/white edge into the black (or the white) by a fraction
of the blur, and the black square looks small (or large): 0.1 % at 25 px for a
mild picture-style contrast, 1 % for a linear photo decoded as sRGB.

A response here is a base curve — sRGB, or a power law v = x^(1/γ) (γ = 1: linear
light, a linear TIFF or a RAW conversion; 1.8–2.6: the gammas cameras and
converters use) — followed by a picture-style contrast term

    v' = v + c · v (1 − v) (2 v − 1)

(the lowest-order deviation that keeps black, mid-grey and white), or a curve read
from a file. The detector only ever needs its inverse, as a lookup table of the
256 encoded values (`linear_lut`). How a response is measured on the markers'
borders: `reconstruct.detect.estimate_response`.
"""

from __future__ import annotations

import re
from collections.abc import Hashable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fortezza.errors import UserError

CONTRAST_BOUND = 0.9
"""|c| of the contrast term; beyond it the curve is no longer monotone enough to be
a picture style (and the base curve is the wrong one)."""
GAMMAS = (1.0, 1.4, 1.8, 2.2, 2.6, 3.0)
"""Power-law bases tried, with sRGB, when a response is measured."""


@dataclass(frozen=True, kw_only=True)
class Response:
    """The inverse of a camera's tone curve."""

    gamma: float | None = None
    """Power-law base v = x^(1/γ); None for sRGB."""
    contrast: float = 0.0
    """Picture-style contrast term c applied after the base."""
    table: tuple[float, ...] | None = None
    """A measured curve instead: linear light (0–1) of each encoded value 0–255."""
    name: str = ""
    """What the user declared, for messages ("" when built here)."""

    @property
    def label(self) -> str:
        if self.table is not None:
            return self.name or "curve file"
        base = (
            "sRGB"
            if self.gamma is None
            else ("linear" if self.gamma == 1.0 else f"gamma {self.gamma:g}")
        )
        return base if self.contrast == 0.0 else f"{base} + contrast {self.contrast:+.3f}"

    def with_contrast(self, c: float) -> Response:
        return Response(gamma=self.gamma, contrast=float(c), table=self.table, name=self.name)

    def to_json(self) -> dict:
        return {
            "label": self.label,
            "gamma": self.gamma,
            "contrast": self.contrast,
            "curve_file": self.name if self.table is not None else None,
        }


SRGB = Response()
LINEAR = Response(gamma=1.0)

_LUTS: dict[tuple, np.ndarray] = {}


def _srgb_decode(v: np.ndarray) -> np.ndarray:
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def linear_lut(response: Response | float = 0.0) -> np.ndarray:
    """(256,) float32: encoded uint8 → linear light in [0, 1]. A number is the
    contrast term on sRGB (the former one-parameter family)."""
    r = response if isinstance(response, Response) else SRGB.with_contrast(float(response))
    key = (r.gamma, round(r.contrast, 6), r.table)
    lut = _LUTS.get(key)
    if lut is None:
        if r.table is not None:
            lut = np.asarray(r.table, np.float32)
        else:
            v = np.arange(256, dtype=np.float64) / 255.0
            if key[1]:
                # invert s + c s(1-s)(2s-1) = v on a fine grid (monotone for |c| < 1)
                s = np.linspace(0.0, 1.0, 20001)
                v = np.interp(v, s + key[1] * s * (1 - s) * (2 * s - 1), s)
            lut = (_srgb_decode(v) if r.gamma is None else v**r.gamma).astype(np.float32)
        _LUTS[key] = lut
    return lut


def parse_response(text: str, site_root: Path | None = None) -> Response:
    """A declared response: "srgb", "linear", "gamma 2.2" or the path of a curve file
    (256 numbers, one per line or comma-separated: the linear light of each encoded
    value, increasing; relative paths from the site folder)."""
    t = text.strip()
    low = t.lower()
    if low == "srgb":
        return Response(name=t)
    if low == "linear":
        return Response(gamma=1.0, name=t)
    m = re.fullmatch(r"gamma\s*([0-9.]+)", low)
    if m:
        g = float(m.group(1))
        if not 0.5 <= g <= 4.0:
            raise UserError(f"response {t!r}: gamma must be between 0.5 and 4")
        return Response(gamma=g, name=t)
    path = Path(t)
    if not path.is_absolute() and site_root is not None:
        path = site_root / path
    if not path.is_file():
        raise UserError(
            f"response {t!r} is neither 'srgb', 'linear', 'gamma <γ>' nor a curve file "
            f"({path} not found)"
        )
    try:
        vals = np.array([float(x) for x in re.split(r"[,\s]+", path.read_text().strip()) if x])
    except ValueError as e:
        raise UserError(f"response curve {path}: not a list of numbers ({e})") from e
    if vals.shape != (256,) or np.any(np.diff(vals) < 0) or vals[0] < 0 or vals[-1] > 1.0001:
        raise UserError(
            f"response curve {path}: need 256 increasing values in 0–1 (the linear light "
            f"of encoded values 0–255), got {vals.size}"
        )
    return Response(table=tuple(float(v) for v in vals / max(vals[-1], 1e-9)), name=t)


def write_curve(path: Path, response: Response) -> None:
    """Write a response as a curve file `parse_response` reads (256 lines)."""
    path.write_text("\n".join(f"{v:.7f}" for v in linear_lut(response)) + "\n")


def thinning_to_shift(nb: int) -> float:
    """Edge shift δ per unit of border thinning λ for a marker of nb × nb bits: the
    border looks thin by λ = 2 δ (nb + 1) / (nb + 2) when every edge moves into the
    black by δ (the grid, taken from the shrunk outer corners, shrinks by 2 δ / (nb + 2)
    too)."""
    return (nb + 2) / (2.0 * (nb + 1))


def _kept(vals: list[tuple[float, float]], k: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(values, weights, mask of those kept): outliers k σ from the median (+ 0.05) out."""
    d = np.array([v[0] for v in vals])
    w = 1.0 / np.maximum([v[1] for v in vals], 1e-8)
    return d, w, np.abs(d - np.median(d)) < k / np.sqrt(w) + 0.05


def robust_mean(vals: list[tuple[float, float]], *, k: float = 4.0) -> tuple[float, float, float]:
    """Weighted mean of (value, variance) pairs without outliers (k σ from the
    median, + 0.05), its σ from the variances, and the reduced χ² of the kept ones
    (1 when fewer than two)."""
    if not vals:
        return 0.0, float("inf"), 1.0
    d, w, ok = _kept(vals, k)
    d, w = d[ok], w[ok]
    m = float(np.sum(w * d) / np.sum(w))
    chi2 = float(np.sum(w * (d - m) ** 2) / (len(d) - 1)) if len(d) > 1 else 1.0
    return m, float(1 / np.sqrt(np.sum(w))), chi2


def between_photos_se(
    samples: dict[Hashable, tuple[float, float]], *, k: float = 4.0
) -> tuple[float, float, float]:
    """σ of `robust_mean`'s mean of edge-shift samples as a measure of the *camera*,
    i.e. of what another set of its photos would show (another epoch), the photos'
    own spread τ, and the part of that σ that is the photos' (not the runs'
    measurement noise), px: (σ, τ, σ_photos).

    `robust_mean`'s σ is right for comparing curves on the same photos, whose
    photo-to-photo differences are common to both. Between two sets of photos they
    are not: a curve that does not have the camera's shape leaves a shift that
    depends on each photo's exposure and blur (a filmic curve reduced to a power
    law: ±0.05 px from photo to photo), which the runs of one photo share. The
    samples are grouped by photo (the first element of each key), the excess
    variance τ² of the photos' means over their own σ estimated (DerSimonian–Laird),
    and the σ of the weighted mean taken with each photo's variance + τ² (the
    runs' scatter within a photo, χ² > 1, inflating their variance as in
    `robust_mean`). σ_photos = τ·√ΣW²/ΣW is what the photos' own shifts put into
    the mean: the part that moves the corners too (the runs' noise is on the inner
    border edges, not on the sides the corners come from)."""
    keys = list(samples)
    if not keys:
        return float("inf"), 0.0, 0.0
    vals = [samples[x] for x in keys]
    d, w, ok = _kept(vals, k)
    photo = np.array([hash(x[0]) if isinstance(x, tuple) else hash(x) for x in keys])
    d, w, photo = d[ok], w[ok], photo[ok]
    groups = [photo == g for g in np.unique(photo)]
    W = np.array([w[g].sum() for g in groups])
    m_g = np.array([(w[g] * d[g]).sum() for g in groups]) / W
    m = float((W * m_g).sum() / W.sum())
    n_within = len(d) - len(groups)
    chi2_w = (
        max(
            float(sum((w[g] * (d[g] - mg) ** 2).sum() for g, mg in zip(groups, m_g, strict=True)))
            / n_within,
            1.0,
        )
        if n_within > 0
        else 1.0
    )
    var_g = chi2_w / W
    tau2 = 0.0
    if len(groups) > 1:
        wg = 1.0 / var_g
        q = float((wg * (m_g - m) ** 2).sum())
        tau2 = max(0.0, (q - (len(groups) - 1)) / float(wg.sum() - (wg**2).sum() / wg.sum()))
    se = float(np.sqrt(((W**2) * (var_g + tau2)).sum()) / W.sum())
    return se, float(np.sqrt(tau2)), float(np.sqrt(tau2 * (W**2).sum()) / W.sum())
