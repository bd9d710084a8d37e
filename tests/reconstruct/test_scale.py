"""Scale and frame: marker squares fitted in a synthetic SfM model, Sim3 recovery."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest
from scipy.spatial.transform import Rotation

from fortezza.config import parse_config
from reconstruct.scale import ScaleConfig, fit_marker, fit_markers, umeyama


def _synthetic():
    pycolmap.set_random_seed(0)
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs, o.num_frames_per_rig, o.num_points3D = 1, 6, 200
    return pycolmap.synthesize_dataset(o)


def _square(side: float, centre: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    unit = np.array([[-0.5, 0.5, 0], [0.5, 0.5, 0], [0.5, -0.5, 0], [-0.5, -0.5, 0]])
    return Rotation.from_rotvec(rotvec).apply(unit * side) + centre


def _observe(rec, X, noise_px, rng):
    views = []
    for i in sorted(rec.reg_image_ids()):
        img = rec.image(i)
        M = img.cam_from_world().matrix()
        Xc = X @ M[:, :3].T + M[:, 3]
        if (Xc[:, 2] <= 0).any():
            continue
        px = img.camera.img_from_cam(Xc) + rng.normal(0, noise_px, (4, 2))
        views.append((i, px))
    return views


def test_marker_square_fit_recovers_the_side():
    rec = _synthetic()
    pts = np.array([p.xyz for p in rec.points3D.values()])
    centre = np.median(pts, 0)
    X = _square(0.35, centre, np.array([0.2, -0.3, 0.1]))
    views = _observe(rec, X, 0.0, np.random.default_rng(0))
    assert len(views) >= 4
    corners, side, rms = fit_marker(rec, views)
    assert side == pytest.approx(0.35, rel=1e-6)
    assert np.abs(corners - X).max() < 1e-6
    assert rms < 1e-6
    # with 0.3 px corner noise the side stays within 0.3 %
    views = _observe(rec, X, 0.3, np.random.default_rng(1))
    _, side, rms = fit_marker(rec, views)
    assert side == pytest.approx(0.35, rel=3e-3)
    assert 0.1 < rms < 0.6


def test_scale_from_several_markers():
    rec = _synthetic()
    pts = np.array([p.xyz for p in rec.points3D.values()])
    c = np.median(pts, 0)
    rng = np.random.default_rng(2)
    cfg = parse_config(
        {
            "site": {"name": "t"},
            "markers": {"list": [{"id": i, "size_m": 0.1} for i in range(4)]},
        }
    )
    # the SfM frame is 1/2.5 of metres: a 0.1 m marker is 0.04 units
    obs = {
        i: _observe(rec, _square(0.04, c + rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)), 0.2, rng)
        for i in range(4)
    }
    fits = fit_markers(rec, obs, cfg, ScaleConfig())
    assert len(fits) == 4
    scale = np.median([f.size_m / f.side_sfm for f in fits])
    assert scale == pytest.approx(2.5, rel=0.01)


def test_umeyama_exact():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(20, 3))
    R = Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix()
    dst = 3.7 * src @ R.T + [1.0, -2.0, 5.0]
    s, R2, t = umeyama(src, dst)
    assert s == pytest.approx(3.7) and np.allclose(R2, R) and np.allclose(t, [1, -2, 5])


def test_an_id_seen_twice_in_a_photo_is_ignored_there(tmp_path, monkeypatch):
    """A false decode (or a reflection) gives one id two squares in a photo: neither
    is used there, the marker keeps its other views (it used to be rejected whole)."""
    import cv2

    from reconstruct import scale
    from reconstruct.detect import MarkerDetection

    rec = _synthetic()
    ids = sorted(rec.reg_image_ids())
    for i in ids:
        cam = rec.image(i).camera
        cv2.imwrite(str(tmp_path / rec.image(i).name), np.zeros((cam.height, cam.width), np.uint8))
    first = rec.image(ids[0]).name
    sq = np.array([[10.0, 10], [20, 10], [20, 20], [10, 20]])

    def fake_detect(gray, dictionary):
        # marker 3 in every photo; in the first one a second "3" far away
        dets = [MarkerDetection(id=3, corners_px=sq)]
        if fake_detect.calls == 0:
            dets.append(MarkerDetection(id=3, corners_px=sq + 500))
        fake_detect.calls += 1
        return dets

    fake_detect.calls = 0
    monkeypatch.setattr(scale, "detect_markers", fake_detect)
    cfg = parse_config(
        {
            "site": {"name": "t"},
            "markers": {"dictionary": "DICT_4X4_50", "list": [{"id": 3, "size_m": 0.1}]},
        }
    )
    obs = scale.detect_in_photos(rec, tmp_path, cfg, show_progress=False)
    used = [rec.image(i).name for i, _ in obs[3]]
    assert first not in used and len(used) == len(ids) - 1
