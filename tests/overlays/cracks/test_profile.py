"""`bar_width` on analytic blurred bars (no images involved)."""

from __future__ import annotations

import numpy as np
import pytest

from overlays.cracks.profile import bar_width, blurred_bar


@pytest.mark.parametrize("width_px", [0.5, 0.8, 1.0, 1.5, 2.0, 3.0])
def test_width_with_known_floor(width_px: float) -> None:
    """Bars from 0.5 to 3 px, blur σ = 0.8 px, 1 % noise: the floor (as measured on
    the resolved part of a crack) makes every width measurable to a few per cent."""
    rng = np.random.default_rng(int(width_px * 10))
    errs, sig = [], []
    for _ in range(30):
        c = 15 + rng.uniform(-0.5, 0.5)
        y = blurred_bar(31, width_px=width_px, center_px=c, blur_sigma_px=0.8)
        y = y + rng.normal(0, 0.01, y.size)
        r = bar_width(y, floor=0.1, pixel_size_mm=0.05)
        assert r.ok, r.reason
        errs.append(r.width_px - width_px)
        sig.append(r.sigma_px)
        assert abs(r.center_px - c) < 0.3
        assert r.width_mm == pytest.approx(r.width_px * 0.05)
    errs = np.array(errs)
    assert abs(errs.mean()) < 0.02 + 0.01 * width_px  # unbiased
    assert errs.std() < 0.05  # precise: a few hundredths of a pixel
    # The reported uncertainty matches the scatter (within a factor 2).
    assert 0.5 < np.median(sig) / errs.std() < 2.0


@pytest.mark.parametrize("width_px", [3.0, 5.0, 8.0])
def test_resolved_bar_needs_no_prior(width_px: float) -> None:
    """A bar wider than ~3σ: depth, blur and width all come from the profile alone."""
    y = blurred_bar(41, width_px=width_px, blur_sigma_px=0.8, floor=0.2)
    r = bar_width(y)
    assert r.ok and r.resolved
    assert r.width_px == pytest.approx(width_px, rel=0.02)
    assert r.floor == pytest.approx(0.2, abs=0.02)
    assert r.blur_px == pytest.approx(np.hypot(0.8, 1 / np.sqrt(12)), rel=0.15)


def test_known_blur_and_sloped_background() -> None:
    x = np.arange(31)
    y = blurred_bar(31, width_px=1.2, blur_sigma_px=1.0) * (1 + 0.01 * (x - 15))
    r = bar_width(y, floor=0.1, blur_sigma_px=1.0)
    assert r.ok
    assert r.width_px == pytest.approx(1.2, rel=0.03)


def test_no_bar_is_reported_not_invented() -> None:
    rng = np.random.default_rng(0)
    r = bar_width(1.0 + rng.normal(0, 0.01, 31), floor=0.1)
    assert not r.ok and "no dark bar" in r.reason, r
    assert np.isnan(r.width_mm)
    assert not bar_width(np.ones(4)).ok
    # A bar at the very end of the profile is not measured.
    y = blurred_bar(31, width_px=2.0, center_px=29.5)
    assert not bar_width(y, floor=0.1).ok


@pytest.mark.parametrize(("width_px", "floor", "tol"), [(8.0, None, 0.02), (1.5, 0.1, 0.04)])
def test_a_stain_around_the_crack_is_not_width(
    width_px: float, floor: float | None, tol: float
) -> None:
    """A crack inside a stain (the surface up to 15 % darker beside it, recovering over
    ~10 px, more on one side): a line through the whole profile reads the dark shoulders
    as width; the background beside the edges (`local_background_px`) much less."""
    n = 71
    x = np.arange(n, dtype=float)
    cover = (1.0 - blurred_bar(n, width_px=width_px, blur_sigma_px=0.8)) / 0.9
    stain = 1.0 - 0.15 * np.exp(-0.5 * ((x - 38.0) / 10.0) ** 2)
    y = stain * (1.0 - cover) + 0.1 * cover
    blur = None if floor is None else float(np.hypot(0.8, 1 / np.sqrt(12)))
    whole = bar_width(y, floor=floor, blur_sigma_px=blur)
    local = bar_width(y, floor=floor, blur_sigma_px=blur, local_background_px=3.0)
    assert whole.ok and local.ok, (whole.reason, local.reason)
    assert whole.width_px > (1.0 + 2 * tol) * width_px  # the bias this guards against
    assert local.width_px == pytest.approx(width_px, rel=tol)
    assert abs(local.center_px - 35.0) < 0.2
