"""Reference map triangulated from known camera poses (overlays.markers.sfm_map).

On the synthetic wall the cameras are exact, so the triangulated squares must land
on the true markers; cameras whose centres are spread by a wrong scale (an SfM model
scaled 0.2 % off) must be put right by the marker sizes.
"""

from __future__ import annotations

import numpy as np
import pytest

from overlays.markers.cameras import CameraResolver
from overlays.markers.observe import observe_epoch
from overlays.markers.sfm_map import triangulate_map
from tests.overlays.markers.conftest import EPOCHS, SIZE, cameras


@pytest.fixture(scope="module")
def reference_obs(synthetic_site):
    site = synthetic_site.site
    cfg = site.load_config()
    obs = observe_epoch(
        site, cfg, EPOCHS[0], resolver=CameraResolver(site, cfg), show_progress=False
    )
    return obs, dict(cameras(seed=0)), synthetic_site.truth[EPOCHS[0]]


def _errors(T_site: dict, truth: dict) -> tuple[float, float]:
    pos = max(np.linalg.norm(T[:3, 3] - truth[m][:3, 3]) for m, T in T_site.items())
    ang = max(
        np.degrees(np.arccos(np.clip((np.trace(truth[m][:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1)))
        for m, T in T_site.items()
    )
    return float(pos) * 1e3, float(ang)


def test_triangulation_with_exact_cameras(reference_obs) -> None:
    obs, T_cam_site, truth = reference_obs
    sizes = dict.fromkeys(truth, SIZE)
    mmap, scale = triangulate_map(obs.images, sizes, T_cam_site, scale="sfm")
    assert scale == 1.0
    assert set(mmap.T_map_marker) == set(truth)
    pos_mm, ang_deg = _errors(mmap.T_map_marker, truth)
    assert pos_mm < 0.1 and ang_deg < 0.1, (pos_mm, ang_deg)
    assert 0.05 < mmap.sigma0 < 3
    # the covariance is that of free markers (no gauge): every block positive
    assert np.all(np.linalg.eigvalsh(mmap.cov) > 0)


def test_marker_sizes_correct_a_wrong_sfm_scale(reference_obs) -> None:
    obs, T_cam_site, truth = reference_obs
    sizes = dict.fromkeys(truth, SIZE)
    centres = {n: -T[:3, :3].T @ T[:3, 3] for n, T in T_cam_site.items()}
    c0 = np.mean(list(centres.values()), axis=0)
    off = {}
    for n, T in T_cam_site.items():
        T2 = T.copy()
        T2[:3, 3] = -T[:3, :3] @ (c0 + 1.002 * (centres[n] - c0))
        off[n] = T2
    _, s_fixed = triangulate_map(obs.images, sizes, off, scale="sfm")
    wrong = triangulate_map(obs.images, sizes, off, scale="sfm")[0]
    mmap, s = triangulate_map(obs.images, sizes, off, scale="markers")
    assert s_fixed == 1.0
    assert abs(s * 1.002 - 1) < 2e-4, s
    d = lambda mp: np.linalg.norm(mp.T_map_marker[27][:3, 3] - mp.T_map_marker[20][:3, 3])  # noqa: E731
    d_true = np.linalg.norm(truth[27][:3, 3] - truth[20][:3, 3])
    assert abs(d(mmap) - d_true) < 0.3 * abs(d(wrong) - d_true)


def test_too_few_registered_photos(reference_obs) -> None:
    obs, T_cam_site, truth = reference_obs
    one = dict(list(T_cam_site.items())[:1])
    assert triangulate_map(obs.images, dict.fromkeys(truth, SIZE), one) is None
