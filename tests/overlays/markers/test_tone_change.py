"""The picture-style check between epochs and the response's part of the changes' σ.

A curve that does not have the camera's shape (a filmic S-curve reduced to a power
law) leaves an edge shift that follows each photo's exposure and blur, so two
epochs' shifts with one curve differ by more than the runs' own σ says: the check
compares them with the σ between photos (`reconstruct.tone.between_photos_se`).
Synthetic edge-shift samples with a known photo-to-photo spread give the truth here;
the world test (slow) renders a real change of picture style."""

from __future__ import annotations

import shutil
from collections.abc import Hashable
from pathlib import Path

import numpy as np
import pytest

from overlays.markers.io import load_epoch
from overlays.markers.measures import CHANGE_SIGMA_SCALE, _with_scale
from overlays.markers.observe import (
    EpochObservations,
    _change_shift_sigma,
    _choose_response,
    _shift_change,
)
from overlays.markers.pipeline import run
from reconstruct.detect import ResponseEstimate, search_response
from reconstruct.tone import SRGB, Response, between_photos_se, robust_mean
from tests.overlays.markers.world import EPOCHS, Variant, make_world

N_PHOTOS, N_RUNS, RUN_SD = 18, 20, 0.01


def samples(
    rng: np.random.Generator, tau: float, offset: float = 0.0
) -> dict[Hashable, tuple[float, float]]:
    """Edge-shift samples of one epoch: each photo's runs share a shift drawn with
    σ `tau` (its exposure and blur against the curve's misfit), plus `offset` (a
    changed picture style)."""
    out: dict[Hashable, tuple[float, float]] = {}
    for v in range(N_PHOTOS):
        photo = offset + rng.normal(0, tau)
        for r in range(N_RUNS):
            out[(v, 0, r)] = (photo + rng.normal(0, RUN_SD), RUN_SD**2)
    return out


def test_between_photos_se_counts_the_photos_spread() -> None:
    rng = np.random.default_rng(0)
    for tau in (0.0, 0.015, 0.03):
        se, spread, mix, runs_se = [], [], [], []
        for _ in range(40):
            s = samples(rng, tau)
            a, b, c = between_photos_se(s)
            se.append(a)
            spread.append(b)
            mix.append(c)
            runs_se.append(robust_mean(list(s.values()))[1])
        truth = np.sqrt(tau**2 / N_PHOTOS + RUN_SD**2 / (N_PHOTOS * N_RUNS))
        assert np.median(se) == pytest.approx(truth, rel=0.25), (tau, np.median(se), truth)
        assert np.median(spread) == pytest.approx(tau, abs=0.004)
        # the photos' part alone (what moves the corners): τ/√N
        assert np.median(mix) == pytest.approx(tau / np.sqrt(N_PHOTOS), abs=0.001)
        if tau:  # the runs' own σ claims far better than the camera allows
            assert np.median(runs_se) < 0.2 * truth


def estimate(s: dict[Hashable, tuple[float, float]], given: Response) -> ResponseEstimate:
    return search_response(lambda resp, n: s, given=given)


def test_style_check_is_honest_and_still_sees_a_change() -> None:
    """Photo-to-photo spread 0.03 px: two epochs of one camera pass the check nearly
    always (the runs' σ alone fails about half); a real change of 0.06 px (a contrast
    setting; linear vs sRGB is 0.4) is caught."""
    rng = np.random.default_rng(1)
    false_alarms = old_alarms = caught = 0
    trials = 60
    for _ in range(trials):
        ref = estimate(samples(rng, 0.03), SRGB)
        ref_tone = {
            "edge_shift_px": ref.edge_shift_px,
            "edge_shift_se_photos_px": ref.edge_shift_se_photos_px,
        }
        same = estimate(samples(rng, 0.03), SRGB)
        changed = estimate(samples(rng, 0.03, offset=0.06), SRGB)
        d, s = _shift_change(same, ref_tone)
        false_alarms += abs(d) > max(3 * s, 0.005)
        old_alarms += abs(same.edge_shift_px) > max(3 * same.edge_shift_se_px, 0.005)
        d, s = _shift_change(changed, ref_tone)
        caught += abs(d) > max(3 * s, 0.005)
    assert false_alarms <= 2, false_alarms
    assert old_alarms >= 0.3 * trials, old_alarms  # the test before: its runs σ only
    assert caught >= 0.9 * trials, caught


def test_choose_response_keeps_or_replaces_the_reference() -> None:
    rng = np.random.default_rng(2)
    ref = estimate(samples(rng, 0.03), SRGB)
    ref_tone = {
        "label": "sRGB",
        "gamma": None,
        "contrast": 0.0,
        "source": "measured",
        "edge_shift_px": ref.edge_shift_px,
        "edge_shift_sigma_px": ref.edge_shift_sigma_px,
        "edge_shift_se_photos_px": ref.edge_shift_se_photos_px,
        "edge_shift_se_mix_px": ref.edge_shift_se_mix_px,
    }
    for offset, kept in ((0.0, True), (0.08, False)):
        s = samples(rng, 0.03, offset)
        out = EpochObservations(epoch="e", n_images=N_PHOTOS)
        est, source, allowance = _choose_response(
            "cam", None, ref_tone, lambda given, s=s: estimate(s, given or SRGB), out
        )
        warned = [w for w in out.warnings if "picture style changed?" in w]
        assert (source == "reference epoch") is kept and bool(warned) is not kept, out.warnings
        sigma = _change_shift_sigma(est, source, allowance, ref_tone)
        assert sigma is not None and sigma > 0
        if kept:  # one curve in both epochs: the photos' part of their difference
            mix = np.hypot(est.edge_shift_se_mix_px, ref.edge_shift_se_mix_px)
            assert sigma == pytest.approx(mix) and 0 < sigma < _shift_change(est, ref_tone)[1]


def test_the_scale_change_goes_into_distance_and_opening_only() -> None:
    sig = np.array([0.05, 0.02, 0.02, 0.02, 0.02, 0.01, 0.01, 0.01])
    v = np.array([300.0, 10.0, -5.0])  # the pair across the crack, mostly along opening
    out = _with_scale(sig, 300.0, v, 1e-4)
    assert out[0] == sig[0]
    np.testing.assert_allclose(out[5:], sig[5:] * CHANGE_SIGMA_SCALE)
    expect = np.hypot(sig[1:5] * CHANGE_SIGMA_SCALE, np.abs([300.0, *v]) * 1e-4)
    np.testing.assert_allclose(out[1:5], expect)


@pytest.mark.slow
def test_a_changed_picture_style_is_warned_about(tmp_path: Path) -> None:
    """World photos, sRGB at the reference epoch and a gamma-2.6 curve at the next
    (another converter or picture style): the check sees the change, says so, and
    the later epoch measures its own response."""
    v = dict(scale=0.5, photos_per_distance=2, epochs=2, seed=5)
    world = make_world(tmp_path / "site", Variant(response="srgb", **v))
    other = make_world(tmp_path / "other", Variant(response="gamma 2.6", **v))
    shutil.rmtree(world.site.photos_dir / EPOCHS[1])
    shutil.copytree(other.site.photos_dir / EPOCHS[1], world.site.photos_dir / EPOCHS[1])
    run(world.site, force=True, show_progress=False)
    e1 = load_epoch(world.site, EPOCHS[1])
    (tone,) = (e1.tone or {}).values()
    assert any("picture style changed?" in w for w in e1.warnings), (e1.warnings, tone)
    assert tone["source"] == "measured" and tone["gamma"] is not None, tone
    assert abs(tone["gamma"] - 2.6) < 0.2, tone
