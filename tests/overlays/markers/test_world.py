"""The markers step on the independent plane-pair world (tests/overlays/markers/world.py):
photos in linear light (a linear TIFF / RAW conversion), never seen by the sample
site's tone curve. Small case (half resolution, 2 photos per distance, 2 epochs);
every combination is in `python -m bench.markers --world`."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from fortezza.errors import UserError
from fortezza.site import SiteFolder
from overlays.markers.io import load_epoch
from overlays.markers.pipeline import run
from reconstruct.detect import aruco_dictionary, detect_markers, estimate_response
from reconstruct.tone import LINEAR, SRGB, Response, linear_lut, parse_response, write_curve
from tests.overlays.markers.world import EPOCHS, Variant, camera_matrix, evaluate, make_world


@pytest.fixture(scope="module")
def linear_world(tmp_path_factory):
    v = Variant(response="linear", scale=0.5, photos_per_distance=2, epochs=2, seed=3)
    world = make_world(tmp_path_factory.mktemp("world") / "site", v)
    run(world.site, force=True, show_progress=False)
    return world


def test_linear_photos_are_measured_as_linear(linear_world) -> None:
    e0 = load_epoch(linear_world.site, EPOCHS[0])
    (tone,) = _tone(linear_world).values()
    # sRGB would move every edge by ~0.4 px into the white; the response found is
    # (close to) linear light and leaves no significant shift
    assert tone["source"] == "measured" and tone["gamma"] is not None
    assert tone["gamma"] <= 1.2 and abs(tone["contrast"]) < 0.1, tone
    assert abs(tone["srgb_edge_shift_px"]) > 0.2
    assert abs(tone["edge_shift_px"]) < 0.02
    e1 = _tone(linear_world, EPOCHS[1])
    assert next(iter(e1.values()))["source"] == "reference epoch"
    assert not [w for w in e0.warnings if "response" in w]


def _tone(world, epoch: str = EPOCHS[0]) -> dict:
    return load_epoch(world.site, epoch).tone or {}


def test_linear_photos_give_unbiased_measures(linear_world) -> None:
    sc = evaluate(linear_world)
    # per-distance pair distances: 3 m good to 0.2 mm (the old single-contrast
    # model was 2–4 mm short here), 9 m to 1 mm at this half resolution
    assert np.median(np.abs(sc.distance_mm[3.0])) < 0.2, sc.distance_mm
    assert np.median(np.abs(sc.distance_mm[9.0])) < 1.0, sc.distance_mm
    assert np.all(np.abs(np.concatenate(list(sc.distance_z.values()))) < 4.0)
    # the changes: opening to 0.2 mm, every error within 4 σ
    assert np.sqrt(np.mean(np.square(sc.opening_mm))) < 0.2, sc.opening_mm
    assert np.all(np.abs(sc.change_z) < 4.0), sc.change_z


def _views(world, epoch: str) -> list:
    K, W, H = camera_matrix(world.variant.scale)
    out = []
    for name in sorted(world.photos[epoch])[:4]:
        img = cv2.imread(str(world.site.photos_dir / epoch / name), cv2.IMREAD_GRAYSCALE)
        out.append((img, detect_markers(img, "DICT_4X4_50", camera_matrix=K), K, None))
    return out


def test_a_declared_response_is_checked(linear_world) -> None:
    views = _views(linear_world, EPOCHS[0])
    d = aruco_dictionary("DICT_4X4_50")
    wrong = estimate_response(views, d, edge_floor_px=0.045, given=SRGB)
    right = estimate_response(views, d, edge_floor_px=0.045, given=LINEAR)
    assert wrong.measured and not wrong.fits and wrong.edge_shift_px < -0.2
    assert right.fits and right.response == LINEAR
    # the misfit goes into the σ the distances carry
    assert wrong.edge_shift_sigma_px is not None and right.edge_shift_sigma_px is not None
    assert wrong.edge_shift_sigma_px > 10 * right.edge_shift_sigma_px


def test_declared_responses_parse(tmp_path: Path) -> None:
    assert parse_response("sRGB").gamma is None
    assert parse_response("linear").gamma == 1.0
    assert parse_response("gamma 2.2").gamma == 2.2
    curve = Response(gamma=1.8, contrast=0.1)
    write_curve(tmp_path / "cam.txt", curve)
    got = parse_response("cam.txt", tmp_path)
    assert np.allclose(linear_lut(got), linear_lut(curve), atol=1e-6)
    (tmp_path / "bad.txt").write_text("0.0\n0.5\n0.2\n")
    with pytest.raises(UserError, match="256 increasing"):
        parse_response("bad.txt", tmp_path)
    with pytest.raises(UserError, match="neither"):
        parse_response("gama 2.2", tmp_path)


def test_an_uncalibrated_camera_is_self_calibrated(tmp_path: Path) -> None:
    """Only a nominal focal length, 3 % off (as EXIF gives it): the marker adjustment
    refines the focal length and k1/k2, says so, and the distances come out right
    (their σ carries the intrinsics' uncertainty)."""
    v = Variant(response="srgb", scale=0.5, photos_per_distance=2, epochs=1, seed=4)
    world = make_world(tmp_path / "site", v, nominal_focal_mm=24.0 * 1.03)
    run(world.site, force=True, show_progress=False)
    e0 = load_epoch(world.site, EPOCHS[0])
    assert any("self-calibrated on the markers" in w for w in e0.warnings), e0.warnings
    sc = evaluate(world)
    errs = np.concatenate(list(sc.distance_mm.values()))
    assert np.median(np.abs(errs)) < 0.5, sc.distance_mm
    assert np.all(np.abs(np.concatenate(list(sc.distance_z.values()))) < 4.0)
    # the focal length found is the true one to well under the nominal's 3 %
    (src,) = (w for w in e0.warnings if "self-calibrated" in w)
    f_found = float(src.split(" f ")[1].split(" px")[0])
    K, _, _ = camera_matrix(v.scale)
    assert abs(f_found / K[0, 0] - 1) < 0.01, src


def _one_epoch_site(world, root: Path, **changes) -> SiteFolder:
    """The reference epoch's photos of `world` in a new site whose site.toml has
    `changes` (fields of SiteConfig) instead."""
    from dataclasses import replace

    from fortezza.config import save_config

    site = SiteFolder(root)
    root.mkdir(parents=True)
    shutil.copytree(world.site.photos_dir / EPOCHS[0], site.photos_dir / EPOCHS[0])
    save_config(replace(world.site.load_config(), **changes), site.config_path)
    return site


def test_a_response_file_that_does_not_fit_is_warned_about(linear_world, tmp_path) -> None:
    """Linear photos with an sRGB curve file declared: measured with it as declared,
    and the epoch says the markers do not fit it, which way, and what to do."""
    from dataclasses import replace

    (cam,) = linear_world.site.load_config().cameras
    site = _one_epoch_site(
        linear_world, tmp_path / "site", cameras=(replace(cam, response="calibration/cam.txt"),)
    )
    (site.root / "calibration").mkdir()
    write_curve(site.root / "calibration" / "cam.txt", SRGB)
    run(site, force=True, show_progress=False)
    e0 = load_epoch(site, EPOCHS[0])
    (tone,) = (e0.tone or {}).values()
    assert tone["source"] == "declared" and tone["curve_file"] == "calibration/cam.txt"
    (w,) = [w for w in e0.warnings if "do not fit the declared response" in w]
    assert "calibration/cam.txt" in w and "squares look large" in w and "remove `response`" in w
    # the misfit is in the σ of the absolute distances
    assert tone["edge_shift_sigma_px"] > 0.3


def test_too_few_photos_to_self_calibrate_give_an_honest_sigma(tmp_path: Path) -> None:
    """Three photos (one per distance) of an uncalibrated camera whose nominal focal
    is 3 % off: too few to pin the focal length down, so the weak priors keep the
    adjustment posed, the epoch says what it found and with what σ, and every
    distance comes with a σ that holds its error (here ~1 mm, not the 0.05 mm of a
    calibrated camera)."""
    v = Variant(response="srgb", scale=0.5, photos_per_distance=1, epochs=1, seed=6)
    world = make_world(tmp_path / "site", v, nominal_focal_mm=24.0 * 1.03)
    run(world.site, force=True, show_progress=False)
    e0 = load_epoch(world.site, EPOCHS[0])
    (w,) = (w for w in e0.warnings if "self-calibrated on the markers" in w)
    assert "±" in w and "fortezza calibrate" in w
    assert all(p.distance_mm is not None for p in e0.pairs)
    assert all((p.distance_sigma_mm or 0) > 0.3 for p in e0.pairs), e0.pairs
    z = np.concatenate(list(evaluate(world).distance_z.values()))
    assert len(z) >= 6 and np.all(np.abs(z) < 3.0), z


def test_pairs_without_a_crack_are_measured(linear_world, tmp_path) -> None:
    """No [[cracks]] at all, pairs naming none (a new user's first site.toml): the
    distances are measured; the opening direction is the in-plane one between the
    two markers."""
    from dataclasses import replace

    cfg = linear_world.site.load_config()
    pairs = tuple(replace(p, crack=None) for p in cfg.pairs)
    site = _one_epoch_site(linear_world, tmp_path / "site", pairs=pairs, cracks=(), sensors=())
    run(site, force=True, show_progress=False)
    e0 = load_epoch(site, EPOCHS[0])
    assert e0.status == "ok" and len(e0.pairs) == 3
    truth = linear_world.truth[EPOCHS[0]]
    for p in e0.pairs:
        a, b = p.markers
        d_true = 1e3 * np.linalg.norm(truth[b][:3, 3] - truth[a][:3, 3])
        assert p.crack == "" and p.distance_mm is not None and p.crack_frame is not None
        assert abs(p.distance_mm - d_true) < 4 * (p.distance_sigma_mm or 0), (p.id, p.distance_mm)
