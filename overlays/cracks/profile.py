"""Sub-pixel width of a dark bar from one 1-D intensity profile.

A crack seen across its direction is a dark bar: the gap of width ``w`` reflects
less light (its floor ``F``) than the surface around it (the background ``B``).
The camera blurs it with its point-spread function (lens, defocus, pixel area), so
a 1 px crack never reaches the floor and an Otsu threshold counts it as 0, 1 or 2
pixels. What the blur keeps exactly is the *area deficit*: the integral of
``B − I`` across the bar is ``(B − F) · w`` whatever the blur. So the model fitted
here is a box convolved with a Gaussian over a linear background,

    I(x) = b0 + b1·(x − c) − D · [Φ((x − c + w/2)/σ) − Φ((x − c − w/2)/σ)],

with ``D = B(c) − F`` the depth. Where the crack is resolved (w ≳ 2σ) all of
``c, w, D, σ`` are fitted. Below that the shape only tells ``D·w`` (the area), so
``w`` needs the depth: pass the crack's floor intensity ``floor`` (measured where
the same crack is resolved, see `overlays.cracks.measure`) and, when known, the
blur ``blur_sigma_px`` (from the reference marker's edges, at the same distance).

Intensities must be *linear* in light (undo the sRGB tone curve first): a tone
curve applied after the blur breaks the area argument.

`bar_width` is public and self-contained so that it can be checked on profile data
alone (tests/overlays/cracks/test_profile.py does, with analytic blurred bars).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.special import ndtr

logger = logging.getLogger(__name__)

_SQRT2PI = float(np.sqrt(2.0 * np.pi))


@dataclass(frozen=True, kw_only=True)
class BarWidth:
    """Result of `bar_width` on one profile."""

    ok: bool
    """False when no dark bar could be fitted (then `reason` says why and the
    widths are NaN: never a made-up number)."""
    reason: str = ""
    """Why the fit failed, or "" when `ok`."""
    width_px: float = float("nan")
    """Fitted width, in units of the profile's samples × `step_px` (pixels)."""
    sigma_px: float = float("nan")
    """One-sigma uncertainty of `width_px` (fit covariance, floor uncertainty)."""
    width_mm: float = float("nan")
    """`width_px` × `pixel_size_mm`."""
    sigma_mm: float = float("nan")
    """`sigma_px` × `pixel_size_mm`."""
    center_px: float = float("nan")
    """Bar centre, pixels from the profile's first sample."""
    depth: float = float("nan")
    """D = background − floor at the centre (same units as the profile)."""
    background: float = float("nan")
    """Background intensity at the bar's centre."""
    floor: float = float("nan")
    """Floor intensity (background − depth)."""
    blur_px: float = float("nan")
    """Gaussian σ of the blur, pixels (fitted or as given)."""
    resolved: bool = False
    """True when the bar is wide enough against the blur (w > 2σ) for its depth
    and blur to be fitted from the profile alone."""
    rms: float = float("nan")
    """RMS residual of the fit (profile units)."""


def _model(
    x: np.ndarray, c: float, w: float, d: float, s: float, b0: float, b1: float
) -> np.ndarray:
    half = 0.5 * w
    return b0 + b1 * (x - c) - d * (ndtr((x - c + half) / s) - ndtr((x - c - half) / s))


def _failed(reason: str) -> BarWidth:
    return BarWidth(ok=False, reason=reason)


def bar_width(
    profile: np.ndarray,
    *,
    pixel_size_mm: float = 1.0,
    step_px: float = 1.0,
    blur_sigma_px: float | None = None,
    floor: float | None = None,
    floor_sigma: float = 0.0,
    max_width_px: float | None = None,
    local_background_px: float | None = None,
) -> BarWidth:
    """Width of the dark bar in one intensity profile taken across it.

    profile: (N,) intensities, linear in light, sampled every `step_px` pixels
        along the normal to the crack, roughly centred on it, with at least a
        bar-width of background on each side (N ≥ 7).
    pixel_size_mm: size of one pixel on the surface along the profile (mm/px), so
        that `width_mm = width_px × pixel_size_mm`.
    step_px: spacing of the samples, pixels.
    blur_sigma_px: Gaussian σ of the image blur if known (fixed in the fit);
        None fits it (only possible when the bar is resolved).
    floor: intensity of the crack's interior if known; fixes the depth to
        background − floor, which is what makes bars narrower than the blur
        measurable. None fits the depth.
    floor_sigma: uncertainty of `floor`, propagated into `sigma_px`.
    max_width_px: widest bar accepted (default: a third of the profile length).
    local_background_px: when given, the fit is made again on the samples within
        w/2 + 3σ + `local_background_px` of the first fit's centre: the background is
        then the surface right beside the bar's edges. A stain, a damp halo or a swell
        of the texture around the crack bends the surface over the whole profile, and
        a line through it reads the dark shoulders as width (and as blur).

    Returns a `BarWidth`; `ok` is False, with a reason, when the profile holds no
    dark bar (no deficit, bar at the profile's end, fit diverged).
    """
    y = np.asarray(profile, dtype=np.float64).ravel()
    if local_background_px is not None:
        return _local_refit(
            y,
            bar_width(y, pixel_size_mm=pixel_size_mm, step_px=step_px,
                      blur_sigma_px=blur_sigma_px, floor=floor, floor_sigma=floor_sigma,
                      max_width_px=max_width_px),
            margin_px=local_background_px,
            pixel_size_mm=pixel_size_mm, step_px=step_px, blur_sigma_px=blur_sigma_px,
            floor=floor, floor_sigma=floor_sigma, max_width_px=max_width_px,
        )  # fmt: skip
    n = y.size
    if n < 7 or not np.all(np.isfinite(y)):
        return _failed("profile too short or not finite")
    x = np.arange(n, dtype=np.float64) * step_px
    length = x[-1]
    max_w = max_width_px if max_width_px is not None else length / 3.0

    # Background: a line through the outer quarters of the profile.
    k = max(2, n // 4)
    xo = np.concatenate([x[:k], x[-k:]])
    yo = np.concatenate([y[:k], y[-k:]])
    b1, b0_at0 = np.polyfit(xo, yo, 1)
    bg = b0_at0 + b1 * x
    deficit = bg - y
    noise = float(np.std(yo - (b0_at0 + b1 * xo))) + 1e-12
    inner = slice(k, n - k)
    area = float(np.sum(deficit[inner]) * step_px)
    if area <= 0 or deficit[inner].max() < 2.0 * noise:
        return _failed("no dark bar in the profile (no intensity deficit above the noise)")
    pos = np.clip(deficit[inner], 0, None)
    c0 = float(np.sum(x[inner] * pos) / np.sum(pos))
    d_peak = float(deficit[inner].max())

    fix_d = floor is not None
    fix_s = blur_sigma_px is not None
    s0 = float(blur_sigma_px) if blur_sigma_px is not None else 1.0
    floor_v = float(floor) if floor is not None else 0.0
    d0 = max(float(b0_at0 + b1 * c0) - floor_v, 1e-9) if fix_d else d_peak
    w0 = float(np.clip(area / max(d0, 1e-9), 0.1, max_w))

    # Parameters: c, log w, [log d], [log(σ − σ_min)], b0 (background at c), b1 —
    # logs keep w, d, σ positive without bounds, so MINPACK's Levenberg-Marquardt
    # (fast) can be used.
    s_min = 0.25

    def unpack(p: np.ndarray) -> tuple[float, float, float, float, float, float]:
        c, w = p[0], float(np.exp(min(p[1], 30.0)))
        i = 2
        d = None
        if not fix_d:
            d = float(np.exp(min(p[i], 30.0)))
            i += 1
        s = s0 if fix_s else s_min + float(np.exp(min(p[i], 30.0)))
        i += 0 if fix_s else 1
        b0, b1_ = p[i], p[i + 1]
        if d is None:  # depth from the known floor: background at c minus floor
            d = b0 - floor_v
        return c, w, d, s, b0, b1_

    start = [c0, float(np.log(w0))]
    if not fix_d:
        start.append(float(np.log(max(d0, 1e-6))))
    if not fix_s:
        start.append(float(np.log(max(s0 - s_min, 1e-3))))
    start += [float(b0_at0 + b1 * c0), float(b1)]
    p0 = np.asarray(start, float)

    def resid(p: np.ndarray) -> np.ndarray:
        c, w, d, s, b0, b1_ = unpack(p)
        return _model(x, c, w, d, s, b0, b1_) - y

    def jac(p: np.ndarray) -> np.ndarray:
        c, w, d, s, b0, b1_ = unpack(p)
        a1 = (x - c + 0.5 * w) / s
        a2 = (x - c - 0.5 * w) / s
        f1 = np.exp(-0.5 * a1**2) / _SQRT2PI
        f2 = np.exp(-0.5 * a2**2) / _SQRT2PI
        box = ndtr(a1) - ndtr(a2)
        cols = [-b1_ + d * (f1 - f2) / s, -d * (f1 + f2) / (2 * s) * w]
        if not fix_d:
            cols.append(-box * d)
        if not fix_s:
            cols.append(d * (f1 * a1 - f2 * a2) / s * (s - s_min))
        cols.append(np.ones_like(x) - (box if fix_d else 0.0))
        cols.append(x - c)
        return np.column_stack(cols)

    try:
        sol = least_squares(resid, p0, jac=jac, method="lm", x_scale="jac", max_nfev=200)
    except (ValueError, np.linalg.LinAlgError) as e:  # pragma: no cover - defensive
        return _failed(f"fit failed: {e}")
    if not np.all(np.isfinite(sol.x)):
        return _failed("fit diverged")
    c, w, d, s, b0, b1_ = unpack(sol.x)
    dof = max(n - sol.x.size, 1)
    rms = float(np.sqrt(np.sum(sol.fun**2) / dof))
    if not (x[0] + w / 2 <= c <= x[-1] - w / 2) or d <= 0:
        return _failed("the dark bar runs off the profile's end")
    if w >= max_w * 0.999:
        return _failed("bar as wide as the profile allows (not a crack, or profile too short)")
    try:
        jtj = sol.jac.T @ sol.jac
        cov = np.linalg.pinv(jtj) * rms**2
        var_w = float(cov[1, 1]) * w**2  # from log w
    except np.linalg.LinAlgError:  # pragma: no cover - defensive
        var_w = float("inf")
    if fix_d and floor_sigma > 0:
        var_w += (w * floor_sigma / d) ** 2
    sig_w = float(np.sqrt(max(var_w, 0.0)))
    if w < 3.0 * sig_w:
        return _failed("no dark bar in the profile (the deficit is not significant)")
    return BarWidth(
        ok=True,
        width_px=float(w),
        sigma_px=sig_w,
        width_mm=float(w * pixel_size_mm),
        sigma_mm=float(sig_w * pixel_size_mm),
        center_px=float(c),
        depth=float(d),
        background=float(b0),
        floor=float(b0 - d),
        blur_px=float(s),
        resolved=bool(w > 2.0 * s),
        rms=rms,
    )


def _local_refit(
    y: np.ndarray, first: BarWidth, *, margin_px: float, step_px: float, **kw: Any
) -> BarWidth:
    """`first` (the fit over the whole profile `y`) fitted again on the samples within
    w/2 + 3σ + `margin_px` of its centre; `first` itself when that is the whole profile."""
    if not first.ok:
        return first
    half = 0.5 * first.width_px + 3.0 * first.blur_px + margin_px
    lo = max(0, int(np.floor((first.center_px - half) / step_px)))
    hi = min(y.size, int(np.ceil((first.center_px + half) / step_px)) + 1)
    if lo == 0 and hi == y.size:
        return first
    if hi - lo < 7:
        return _failed("too few samples beside the bar for a local background")
    # The widest bar accepted stays the whole profile's (the window is mostly bar).
    kw["max_width_px"] = kw.get("max_width_px") or (y.size - 1) * step_px / 3.0
    r = bar_width(y[lo:hi], step_px=step_px, **kw)
    return dataclasses.replace(r, center_px=r.center_px + lo * step_px) if r.ok else r


def blurred_bar(
    n: int,
    *,
    width_px: float,
    center_px: float | None = None,
    blur_sigma_px: float = 0.8,
    background: float = 1.0,
    floor: float = 0.1,
    oversample: int = 64,
) -> np.ndarray:
    """An analytic profile: a bar of `width_px` at `center_px`, area-integrated over
    each pixel, blurred by a Gaussian of `blur_sigma_px` (a test and demo helper).

    Pixel k covers [k − 0.5, k + 0.5]; the Gaussian acts on the continuous signal.
    """
    c = (n - 1) / 2 if center_px is None else center_px
    sub = (np.arange(oversample) + 0.5) / oversample - 0.5
    xs = np.arange(n)[:, None] + sub[None, :]
    half = width_px / 2
    cover = ndtr((xs - c + half) / blur_sigma_px) - ndtr((xs - c - half) / blur_sigma_px)
    return background - (background - floor) * cover.mean(axis=1)
