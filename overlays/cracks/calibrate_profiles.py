"""Fit the single-profile crack model's priors on the DEVELOPMENT split of real profiles.

    python -m overlays.cracks.calibrate_profiles [--data ../shared/data/crack_width_profiles]

Data: the gauge-measured profiles of Benz & Rodehorst (2021) in
../shared/data/crack_width_profiles (SOURCE.txt there). Split: a profile is for
development when the first byte of the SHA-1 of ``<folder>/<file>`` is < 128, held
out otherwise (`is_development`); only development profiles are read here. The
held-out ones are for `bench.cracks.real_profile_table`.

What is fitted: the contrast prior (mean, σ) and the blur prior (median, log-σ) by
a grid search minimising the development mean absolute error in pixels; then the
model-error terms of the uncertainty (constant + proportional to width) by maximum
likelihood of the development residuals. Writes overlays/cracks/model/profile_calibration.json.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from fortezza.errors import UserError
from overlays.cracks.single import (
    CALIBRATION_FILE,
    ProfileCalibration,
    crack_width,
    write_calibration,
)
from overlays.cracks.train import default_data_dir

logger = logging.getLogger(__name__)

MAX_MM_PER_PX = 5.0
CONTRASTS = (0.75, 0.8, 0.85, 0.9, 0.95)
CONTRAST_SDS = (0.05, 0.1, 0.2)
BLURS = (0.5, 0.65, 0.8, 1.0)
BLUR_LOG_SD = 0.3  # the set's documented outlier has 26.7 mm/px


@dataclass(frozen=True, kw_only=True)
class RealProfile:
    """One gauge-measured profile of the real set."""

    name: str
    """``<folder>/<file>``, e.g. ``BridgeS/DSC06604.csv``."""
    values: np.ndarray
    """(N,) grey values (8-bit, as in the JPEG), one per pixel across the crack."""
    width_mm: float
    """Crack-gauge width."""
    mm_per_px: float
    """Surface size of one pixel."""

    @property
    def width_px(self) -> float:
        return self.width_mm / self.mm_per_px


def is_development(name: str) -> bool:
    """The deterministic split: development when SHA-1(name)[0] < 128."""
    return hashlib.sha1(name.encode()).digest()[0] < 128


def load_profiles(root: Path) -> list[RealProfile]:
    """Every profile CSV under `root`/<folder>/ (skipping the mm/px outlier)."""
    files = sorted(root.glob("*/*.csv"))
    if not files:
        raise UserError(f"no crack-width profiles under {root} (expected <folder>/<file>.csv)")
    out = []
    for f in files:
        lines = f.read_text().splitlines()
        cols = [c.strip() for c in lines[0].split(",")]
        head = dict(zip(cols, (float(v) for v in lines[1].split(",")), strict=True))
        if head["mean_res"] > MAX_MM_PER_PX:
            logger.warning(
                "%s: %.1f mm/px is the set's documented outlier, skipped", f.name, head["mean_res"]
            )
            continue
        vals = np.array([float(v) for v in lines[3].split(",") if v.strip()])
        # width_m holds millimetres despite its name (SOURCE.txt).
        out.append(
            RealProfile(
                name=f"{f.parent.name}/{f.name}",
                values=vals,
                width_mm=head["width_m"],
                mm_per_px=head["mean_res"],
            )
        )
    return out


def _estimates(
    profiles: list[RealProfile], cal: ProfileCalibration
) -> tuple[np.ndarray, np.ndarray]:
    """(width_px, fit-only σ_px) per profile, NaN where no width is given."""
    base = replace(cal, model_sd_px=0.0, model_sd_rel=0.0)
    w, s = np.full(len(profiles), np.nan), np.full(len(profiles), np.nan)
    for i, p in enumerate(profiles):
        r = crack_width(p.values, pixel_size_mm=p.mm_per_px, calibration=base)
        if r.ok:
            w[i], s[i] = r.width_px, r.sigma_px
    return w, s


def calibrate(dev: list[RealProfile]) -> ProfileCalibration:
    """Grid search of the priors on `dev`, then the model-error terms."""
    truth = np.array([p.width_px for p in dev])
    memo: dict[tuple[float, float, float], float] = {}

    def dev_mae(k: float, sk: float, s0: float) -> float:
        if (k, sk, s0) not in memo:
            cal = ProfileCalibration(contrast=k, contrast_sd=sk, blur_px=s0, blur_log_sd=BLUR_LOG_SD,
                                     model_sd_px=0.0, model_sd_rel=0.0)  # fmt: skip
            w, _ = _estimates(dev, cal)
            # a profile with no answer costs 1 px
            memo[k, sk, s0] = float(np.nanmean(np.abs(w - truth))) * np.mean(
                np.isfinite(w)
            ) + float(np.mean(np.isnan(w)))
            logger.info(
                "contrast %.2f±%.2f, blur %.2f px: dev MAE %.3f px", k, sk, s0, memo[k, sk, s0]
            )
        return memo[k, sk, s0]

    # Coordinate search, two rounds: contrast, its spread, then the blur.
    x = {"k": 0.85, "sk": 0.1, "s0": 0.8}
    axes = {"k": CONTRASTS, "sk": CONTRAST_SDS, "s0": BLURS}
    for _ in range(2):
        for name, values in axes.items():
            maes = [dev_mae(**{**x, name: v}) for v in values]
            x[name] = values[int(np.argmin(maes))]
    mae = dev_mae(**x)
    cal = ProfileCalibration(contrast=x["k"], contrast_sd=x["sk"], blur_px=x["s0"], blur_log_sd=BLUR_LOG_SD,
                             model_sd_px=0.0, model_sd_rel=0.0)  # fmt: skip
    w, s = _estimates(dev, cal)
    ok = np.isfinite(w)
    e, v, wk = (w - truth)[ok], (s**2)[ok], w[ok]

    def nll(ab: np.ndarray) -> float:
        var = v + (abs(ab[0]) + abs(ab[1]) * wk) ** 2
        return float(np.sum(0.5 * np.log(var) + 0.5 * e**2 / var))

    a, b = np.abs(minimize(nll, np.array([0.1, 0.05]), method="Nelder-Mead").x)
    n_dev = len(dev)
    return replace(
        cal,
        model_sd_px=round(float(a), 4),
        model_sd_rel=round(float(b), 4),
        source=(
            f"calibrate_profiles.py on the {n_dev} development profiles (SHA-1 split) of "
            f"crack_width_profiles; dev MAE {mae:.3f} px"
        ),
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--data", type=Path, default=None, help="default: <shared data>/crack_width_profiles"
    )
    ap.add_argument("--out", type=Path, default=CALIBRATION_FILE)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    dev = [
        p
        for p in load_profiles(args.data or default_data_dir() / "crack_width_profiles")
        if is_development(p.name)
    ]
    cal = calibrate(dev)
    write_calibration(cal, args.out)
    logger.info("wrote %s: %s", args.out, cal)


if __name__ == "__main__":
    main()
