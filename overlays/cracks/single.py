"""Width of a crack from ONE grey-value profile, with no resolved stretch to borrow a floor from.

`bar_width` (profile.py) needs the crack's floor intensity to measure a bar
narrower than the blur; in a single real profile there is none. What real
profiles show instead (the 490 gauge-measured profiles of Benz & Rodehorst 2021,
in ../shared/data/crack_width_profiles) is that the crack's *contrast* is nearly
constant: the area deficit divided by the background, per pixel of gauge width,
stays at ≈ 0.85 from 0.3 px to 10 px wide cracks, on bridges and indoors, in the
8-bit values as the camera wrote them. The floor does not darken with width in the
JPEG's values; the bar of a narrow crack is shallow because it is blurred, not
because its floor is brighter.

So the model is a box of width ``w`` and contrast ``f`` (floor = (1 − f)·background)
area-integrated over each pixel and blurred by a Gaussian ``s``, on a sloped
background, fitted to the 8-bit values, with two priors calibrated on development
profiles (`calibrate_profiles.py`, shipped as model/profile_calibration.json):
``f ~ N(contrast, contrast_sd)`` and ``log s ~ N(log blur_px, blur_log_sd)``. Where
the crack is resolved the profile outweighs the priors (its depth and edges are
seen); where it is not, the area deficit and the contrast prior give the width —
the blurred-rectangle model of the rectangle transform, with the floor from data.

The uncertainty is the fit's posterior σ combined with a model error
``model_sd_px + model_sd_rel·w`` fitted on the development profiles (the gauge's
own 0.05 mm steps, crack edges that are not straight, JPEG). A profile whose
deficit is not significant against its background's noise gets no width.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.special import ndtr

from fortezza.errors import UserError
from fortezza.io import atomic_write_text
from overlays.cracks.profile import BarWidth

logger = logging.getLogger(__name__)

CALIBRATION_FILE = Path(__file__).with_name("model") / "profile_calibration.json"
CALIBRATION_FORMAT = 1
_SQRT2PI = float(np.sqrt(2.0 * np.pi))


@dataclass(frozen=True, kw_only=True)
class ProfileCalibration:
    """Priors of the single-profile crack model (fitted by calibrate_profiles.py)."""

    contrast: float
    """Prior mean of the crack contrast f = 1 − floor/background (8-bit values)."""
    contrast_sd: float
    """Prior σ of the contrast."""
    blur_px: float
    """Prior median of the Gaussian blur σ, pixels."""
    blur_log_sd: float
    """Prior σ of log(blur σ)."""
    model_sd_px: float
    """Model error added to the fit's σ: constant part, pixels."""
    model_sd_rel: float
    """Model error: part proportional to the width."""
    min_significance: float = 4.0
    """Smallest area deficit, in units of its noise σ, for a profile to hold a crack."""
    source: str = ""
    """How and on what the calibration was fitted (free text)."""


def load_calibration(path: Path = CALIBRATION_FILE) -> ProfileCalibration:
    """The shipped calibration (or another file written by `write_calibration`)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"cannot read the crack-profile calibration {path}: {e}") from e
    if data.get("format") != CALIBRATION_FORMAT:
        raise UserError(
            f"{path}: calibration format {data.get('format')!r}, expected {CALIBRATION_FORMAT}"
        )
    fields = {k: v for k, v in data.items() if k != "format"}
    return ProfileCalibration(**fields)


def write_calibration(cal: ProfileCalibration, path: Path = CALIBRATION_FILE) -> None:
    """Write `cal` as JSON (atomically)."""
    atomic_write_text(
        path, json.dumps({"format": CALIBRATION_FORMAT, **asdict(cal)}, indent=2) + "\n"
    )


def _ramp(u: np.ndarray) -> np.ndarray:
    """Antiderivative of Φ: ∫Φ = u·Φ(u) + φ(u)."""
    return u * ndtr(u) + np.exp(-0.5 * u * u) / _SQRT2PI


def _box(x: np.ndarray, c: float, w: float, s: float) -> np.ndarray:
    """Coverage of pixel x (spanning x ± 0.5) by a box of width w at c blurred by a
    Gaussian σ = s: the exact pixel-area integral, in closed form."""
    a, b = x - c + 0.5 * w, x - c - 0.5 * w
    return s * (
        _ramp((a + 0.5) / s) - _ramp((a - 0.5) / s) - _ramp((b + 0.5) / s) + _ramp((b - 0.5) / s)
    )


def crack_width(
    profile: np.ndarray,
    *,
    pixel_size_mm: float = 1.0,
    calibration: ProfileCalibration | None = None,
    search_px: int = 6,
) -> BarWidth:
    """Width of the crack in one grey-value profile taken across it.

    profile: (N,) grey values as in the photo (8-bit scale, not linearised),
        one sample per pixel along the normal to the crack, the crack within
        `search_px` of the middle, N ≥ 15.
    pixel_size_mm: mm per pixel on the surface along the profile.
    calibration: the priors (default: the shipped model/profile_calibration.json).

    Returns a `BarWidth` (`resolved` when the width exceeds 2 blur σ); `ok` is
    False with a reason when the profile holds no significant dark bar.
    """
    cal = calibration if calibration is not None else load_calibration()
    y = np.asarray(profile, dtype=np.float64).ravel()
    n = y.size
    if n < 15 or not np.all(np.isfinite(y)):
        return BarWidth(ok=False, reason="profile too short (< 15 samples) or not finite")
    x = np.arange(n, dtype=np.float64)
    mid = n // 2
    lo_s, hi_s = max(mid - search_px, 1), min(mid + search_px + 1, n - 1)
    i0 = lo_s + int(np.argmin(y[lo_s:hi_s]))
    outer = np.abs(x - i0) > 5
    if outer.sum() < 6:
        return BarWidth(ok=False, reason="profile too short for a background on both sides")
    b1, b0 = np.polyfit(x[outer], y[outer], 1)
    bg_line = b0 + b1 * x
    # Pixel noise from neighbour differences (texture and slope barely enter them),
    # at least one grey level; the background's texture is in `noise_bg`.
    d1 = np.diff(y[outer])
    pixel_noise = max(float(np.median(np.abs(d1 - np.median(d1)))) / 0.6745 / np.sqrt(2.0), 1.0)
    noise = max(float(np.std(y[outer] - bg_line[outer])), 1.0)
    bg0 = float(bg_line[i0])
    if bg0 < 10.0:
        return BarWidth(
            ok=False, reason="background too dark (< 10 grey levels) to see a crack in it"
        )
    # The dip below the mean of the two sides' levels 3–7 px away (a step edge
    # beside the crack does not hide it).
    left = float(np.median(y[max(i0 - 7, 0) : max(i0 - 2, 1)]))
    right = float(np.median(y[i0 + 3 : i0 + 8]))
    dip = 0.5 * (left + right) - float(y[i0])
    significance = dip / pixel_noise
    if significance < cal.min_significance:
        return BarWidth(
            ok=False,
            reason=f"no dark bar in the profile (dip {significance:.1f} σ of the pixel noise, "
            f"below {cal.min_significance:g})",
        )
    core = slice(max(i0 - 5, 0), i0 + 6)
    area = max(float(np.sum(bg_line[core] - y[core])), dip)
    k, log_s0 = cal.contrast, float(np.log(cal.blur_px))

    def unpack(p: np.ndarray) -> tuple[float, float, float, float, float, float]:
        c, lw, lf, ls, a0, a1 = (float(v) for v in p)
        return c, float(np.exp(min(lw, 5.0))), 1.0 / (1.0 + np.exp(-lf)), float(np.exp(ls)), a0, a1

    def resid(p: np.ndarray) -> np.ndarray:
        c, w, f, s, a0, a1 = unpack(p)
        model = (a0 + a1 * (x - c)) * (1.0 - f * _box(x, c, w, s))
        priors = [(f - k) / cal.contrast_sd, (np.log(s) - log_s0) / cal.blur_log_sd]
        return np.concatenate([(model - y) / noise, priors])

    w0 = max(area / (k * bg0), 0.2)
    p0 = np.array([i0, np.log(w0), np.log(k / (1.0 - k)), log_s0, bg0, b1])
    sol = least_squares(resid, p0, method="lm", x_scale="jac", max_nfev=400)
    if not np.all(np.isfinite(sol.x)):
        return BarWidth(ok=False, reason="fit diverged")
    c, w, f, s, a0, _ = unpack(sol.x)
    if not (x[0] < c < x[-1]) or w >= n / 2.0:
        return BarWidth(
            ok=False, reason="the dark bar runs off the profile or fills it (not a crack)"
        )
    try:
        cov = np.linalg.pinv(sol.jac.T @ sol.jac)
        var_fit = float(cov[1, 1]) * w * w  # from log w
    except np.linalg.LinAlgError:  # pragma: no cover - defensive
        var_fit = float("inf")
    sig = float(np.sqrt(var_fit + (cal.model_sd_px + cal.model_sd_rel * w) ** 2))
    rms = float(np.sqrt(np.mean(sol.fun[:n] ** 2)) * noise)
    return BarWidth(
        ok=True,
        width_px=w,
        sigma_px=sig,
        width_mm=w * pixel_size_mm,
        sigma_mm=sig * pixel_size_mm,
        center_px=c,
        depth=f * a0,
        background=a0,
        floor=(1.0 - f) * a0,
        blur_px=s,
        resolved=bool(w > 2.0 * s),
        rms=rms,
    )
