"""The markers step end to end on the synthetic wall (exact truth)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from overlays.markers.io import load_all, load_epoch
from overlays.markers.measures import crack_frame, true_measure
from overlays.markers.pipeline import run
from tests.overlays.markers.conftest import EPOCHS


@pytest.fixture(scope="module")
def processed(synthetic_site):
    result = run(synthetic_site.site, force=True, show_progress=False)
    return synthetic_site, result


def test_epochs_and_bad_input(processed) -> None:
    syn, result = processed
    assert result.epochs == {EPOCHS[0]: "ok", EPOCHS[1]: "ok", EPOCHS[2]: "n.a."}
    e0 = load_epoch(syn.site, EPOCHS[0])
    assert e0.status == "ok" and e0.n_images == 9 and e0.n_images_used == 8
    assert e0.unknown_ids == (11,)
    assert any("notes.jpg" in w for w in e0.warnings)
    assert e0.registration.source == "surveyed markers"
    na = load_epoch(syn.site, EPOCHS[2])
    assert na.status == "n.a." and "marker" in na.reason and na.pairs == ()
    report = json.loads(syn.site.report_path("markers").read_text())
    assert report["epochs"][EPOCHS[2]]["status"] == "n.a."
    assert "seconds" in report


def test_marker_positions_in_site_frame(processed) -> None:
    syn, _ = processed
    for epoch in EPOCHS[:2]:
        e = load_epoch(syn.site, epoch)
        for m in e.markers:
            err_mm = np.linalg.norm(m.center_site_m - syn.truth[epoch][m.id][:3, 3]) * 1e3
            assert err_mm < 1.0, (epoch, m.id, err_mm)


def test_pair_measures_against_truth(processed) -> None:
    syn, _ = processed
    e0, e1 = (load_epoch(syn.site, e) for e in EPOCHS[:2])
    t0, t1 = syn.truth[EPOCHS[0]], syn.truth[EPOCHS[1]]
    for p in e1.pairs:
        a, b = p.markers
        frame = crack_frame(t0[a], t0[b], ((0, 0, 1.0), (0, 0, 2.0)))  # vertical cracks
        truth = true_measure(t1[a], t1[b], t0[a], t0[b], frame)
        got = np.array(
            [p.distance_mm, p.delta_distance_mm, p.opening_mm, p.sliding_mm, p.out_of_plane_mm]
        )
        sig = np.array([p.distance_sigma_mm, p.delta_distance_sigma_mm, *p.displacement_sigma_mm])
        err = got - truth[:5]
        assert abs(err[0]) < 0.1 and abs(err[1]) < 0.1 and abs(err[2]) < 0.1, err
        # every error within 4 σ (honest uncertainties)
        assert np.all(np.abs(err) < 4 * sig + 0.01), (err, sig)
        rot_err = np.array(p.rotation_deg) - truth[5:]
        assert np.all(np.abs(rot_err) < 4 * np.array(p.rotation_sigma_deg) + 0.005)
        assert abs(rot_err[2]) < 0.05  # about the wall normal
        # per-distance view: the 2 m and 4 m photos, the far ones less precise
        assert [round(b.distance_m) for b in p.by_distance] == [2, 4]
        assert p.by_distance[0].distance_sigma_mm < p.by_distance[1].distance_sigma_mm
        for bd in p.by_distance:
            assert abs(bd.distance_mm - truth[0]) < 4 * bd.distance_sigma_mm + 0.02
    for p in e0.pairs:
        assert p.delta_distance_mm == 0 and p.opening_mm == 0


def test_unchanged_epochs_are_skipped_and_failures_isolated(processed, tmp_path) -> None:
    syn, _ = processed
    site_copy = tmp_path / "site"
    shutil.copytree(syn.site.root, site_copy)
    from fortezza.site import SiteFolder

    site = SiteFolder(site_copy)
    again = run(site, show_progress=False)  # a copied site keeps its fingerprints
    assert set(again.epochs.values()) == {"unchanged"}
    before = (site.markers_dir / f"{EPOCHS[0]}.json").read_text()
    # corrupt the later epoch's photos: it becomes n.a., the reference is untouched
    for p in (site.photos_dir / EPOCHS[1]).rglob("*.png"):
        p.write_bytes(b"garbage")
    third = run(site, show_progress=False)
    assert third.epochs[EPOCHS[0]] == "unchanged" and third.epochs[EPOCHS[1]] == "n.a."
    assert (site.markers_dir / f"{EPOCHS[0]}.json").read_text() == before
    (site.markers_dir / f"{EPOCHS[2]}.json").write_text("{broken")
    loaded = {e.epoch: e for e in load_all(site)}
    assert loaded[EPOCHS[2]].status == "n.a." and "not valid JSON" in loaded[EPOCHS[2]].reason


def test_duplicates_unknown_camera_and_single_view(synthetic_site, tmp_path) -> None:
    """A photo with a marker twice, one from an unknown camera, a marker seen once."""
    import cv2

    from overlays.markers.cameras import CameraResolver
    from overlays.markers.epoch import measure_epoch
    from overlays.markers.observe import observe_epoch
    from tests.overlays.markers.conftest import (
        SIZE,
        K,
        T_site_marker,
        cameras,
        marker_homographies,
        scratch_site,
    )
    from tests.reconstruct.test_detect import pose_homography, render_markers

    site, d = scratch_site(synthetic_site, tmp_path / "site", "2026-09-01")
    cams = cameras(seed=7)
    for i, (_, T_cam_site) in enumerate(cams[:3]):
        ms = marker_homographies(T_cam_site, (27, 20, 3) if i < 2 else (27, 20, 4))
        if i == 0:  # marker 27 printed twice in the first photo
            Tcm = T_cam_site @ T_site_marker(27, False)
            Tcm[:3, 3] += Tcm[:3, :3] @ np.array([0.0, -0.2, 0.0])
            ms.append((27, pose_homography(K, Tcm[:3, :3], Tcm[:3, 3], SIZE)))
        cv2.imwrite(str(d / f"img_{i}.png"), render_markers((1200, 1600), ms, ss=4, seed=i))
    cv2.imwrite(str(d / "small.png"), np.full((300, 500), 128, np.uint8))  # unknown camera
    cfg = site.load_config()
    obs = observe_epoch(
        site, cfg, "2026-09-01", resolver=CameraResolver(site, cfg), show_progress=False
    )
    text = " | ".join(obs.warnings)
    assert "marker 27 appears 2 times" in text
    assert "small.png: photo size 500×300 does not match" in text
    data, _ = measure_epoch(site, cfg, obs, reference=None, is_reference=True)
    assert data.status == "ok"
    assert 4 in data.single_view_ids and 3 not in data.single_view_ids
    assert {m.id for m in data.markers} == {27, 20, 3}
    pair = data.pair("3-4")
    assert pair is not None and pair.distance_mm is None and "not mapped" in (pair.reason or "")


def test_overexposed_epoch_is_measured_true(synthetic_site, tmp_path, monkeypatch) -> None:
    """An epoch shot 1.6× over (the markers' white clipped in every photo): the pair
    distances come out true, where the plain edge fit makes every square small and
    every distance long; the epoch says how many views it corrected."""
    import cv2

    from overlays.markers.cameras import CameraResolver
    from overlays.markers.epoch import measure_epoch
    from overlays.markers.observe import observe_epoch
    from tests.overlays.markers.conftest import (
        CENTRES,
        T_site_marker,
        cameras,
        marker_homographies,
        scratch_site,
    )
    from tests.reconstruct.test_detect import render_markers, srgb_encode

    site, d = scratch_site(synthetic_site, tmp_path / "site", "2026-08-01")
    for i, (name, T_cam_site) in enumerate(cameras(seed=3)):
        ms = marker_homographies(T_cam_site, CENTRES)
        img = render_markers(
            (1200, 1600), ms, ss=4, seed=i, blur_px=0.7, encode=lambda x: srgb_encode(1.6 * x)
        )
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(d / name), img)
    cfg = site.load_config()
    truth = {
        p.id: np.linalg.norm(
            T_site_marker(p.markers[0], False)[:3, 3] - T_site_marker(p.markers[1], False)[:3, 3]
        )
        * 1000
        for p in cfg.pairs
    }

    def distances(given: float | None = None) -> tuple[dict[str, float], list[str]]:
        obs = observe_epoch(
            site,
            cfg,
            "2026-08-01",
            resolver=CameraResolver(site, cfg),
            show_progress=False,
            tone_contrast=given,
        )
        data, _ = measure_epoch(site, cfg, obs, reference=None, is_reference=True)
        assert data.status == "ok"
        return {p.id: p.distance_mm for p in data.pairs}, obs.warnings

    got, warnings = distances()
    assert any("8 of 8 photos overexposed" in w and "corrected" in w for w in warnings), warnings
    # the plain fit, for comparison (nothing counts as clipped)
    monkeypatch.setattr("reconstruct.detect.CLIPPED_FRACTION", 2.0)
    monkeypatch.setattr("reconstruct.refine.CLIPPED_FRACTION", 2.0)
    monkeypatch.setattr("overlays.markers.observe.CLIPPED_FRACTION", 2.0)
    # (through plain sRGB: a response measured on clipped borders would absorb part of
    # the clipping, as the wider response family can)
    plain, _ = distances(given=0.0)
    # measured: corrected +0.11 / +0.15 mm, plain +0.92 / +0.86 mm (well exposed:
    # +0.04 / +0.01 mm)
    for pid, true_mm in truth.items():
        assert abs(got[pid] - true_mm) < 0.25, (pid, got[pid], true_mm)
        assert plain[pid] - true_mm > 3 * abs(got[pid] - true_mm), (pid, plain, got)
