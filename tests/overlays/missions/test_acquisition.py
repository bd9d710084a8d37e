"""Acquisition sets: what the markers and cracks steps need, and the façade survey."""

from __future__ import annotations

import numpy as np
import pytest

from fortezza.errors import UserError
from overlays.markers.epoch import distance_groups
from overlays.missions.acquisition import (
    MIN_IMAGES_PER_MAP,
    REFERENCE_MIN_SIDE_PX,
    AcquisitionConfig,
    check_pair_distances,
    crack_shots,
    in_frame,
    marker_corners,
    pair_shots,
    project,
    survey_shots,
)
from overlays.missions.viewpoints import (
    ViewpointConfig,
    focal_px,
    marker_poses,
    pick_camera,
    plan_viewpoints,
)
from tests.overlays.missions.walls import WALL, box
from tests.overlays.monitoring.synthetic import make_site


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    s, _ = make_site(tmp_path_factory.mktemp("acq") / "site", n_epochs=3, anomaly_index=None)
    return s


def test_pair_shots_give_the_markers_step_its_distance_groups(site):
    cfg = site.load_config()
    (vp,) = plan_viewpoints(
        site, statuses={("pair", "27-20"): "alert"}, config=ViewpointConfig(camera_id="canon")
    )
    camera = pick_camera(cfg, "canon")
    poses = marker_poses(site, cfg)
    shots = pair_shots(
        vp, cfg=cfg, poses=poses, camera=camera, config=AcquisitionConfig(), safety_distance_m=3.0
    )
    assert len(shots) == 9
    target = np.asarray(vp.target)
    groups = distance_groups(
        [(float(np.linalg.norm(np.asarray(s.position) - target)), s.id) for s in shots]
    )
    assert [len(g) for g in groups] == [3, 3, 3] and MIN_IMAGES_PER_MAP <= 3
    assert [round(float(np.median([d for d, _ in g])), 1) for g in groups] == [3.0, 6.5, 9.0]
    for s in shots:
        # both markers of the pair, and a stable one (27), wholly in the image
        for m in (27, 20):
            uv = project(
                marker_corners(poses[m], 0.1), np.asarray(s.position), np.asarray(s.look_at), camera
            )
            assert in_frame(uv, camera, 0.0), (s.id, m)
        assert {27, 20} <= set(s.in_frame) and s.photos == 2
    az = {
        round(np.degrees(np.arctan2(s.position[0] - s.look_at[0], -(s.position[1] - s.look_at[1]))))
        for s in shots
    }
    assert az == {-20, 0, 20}  # spread about the normal (-y)


def test_pair_distances_follow_the_markers_step(site):
    check_pair_distances(AcquisitionConfig())
    with pytest.raises(UserError, match="grouping ratio"):
        check_pair_distances(AcquisitionConfig(pair_distances_m=(3.0, 3.5)))
    with pytest.raises(UserError, match="needs"):
        check_pair_distances(AcquisitionConfig(pair_azimuths_deg=(0.0,)))


def test_crack_shots_resolve_the_width_with_a_reference_marker(tmp_path):
    # a hairline crack 0.25 m from a marker (the synthetic site's C2 has none nearby)
    s, _ = make_site(tmp_path / "site", n_epochs=2, anomaly_index=None, with_sensors=False)
    toml = s.config_path.read_text().replace(
        "polyline = [[2.0, 0.0, 1.0], [2.1, 0.0, 1.5]]",
        "polyline = [[-0.6, 0.0, 1.35], [-0.55, 0.0, 1.6]]",
    )
    s.config_path.write_text(toml)
    cfg = s.load_config()
    (vp,) = plan_viewpoints(s, statuses={("crack", "C2"): "alert"})
    camera = pick_camera(cfg, None)
    shots = crack_shots(
        vp, cfg=cfg, poses=marker_poses(s, cfg), camera=camera, config=AcquisitionConfig()
    )
    assert len(shots) == 3
    f = focal_px(camera)
    for sh in shots:
        assert sh.gsd_mm_per_px <= 0.1 * 1.001  # 0.2 mm over 2 px
        (m,) = sh.in_frame
        pose = marker_poses(s, cfg)[m]
        side_px = 0.1 * f / float(np.linalg.norm(pose.center_site_m - np.asarray(sh.position)))
        assert side_px >= REFERENCE_MIN_SIDE_PX
        pts = np.asarray(cfg.cracks[1].polyline)
        assert in_frame(
            project(pts, np.asarray(sh.position), np.asarray(sh.look_at), camera), camera, 0.0
        )


def test_survey_covers_the_wall_with_overlap(site):
    cfg = site.load_config()
    camera = pick_camera(cfg, "canon")
    wall = box(*WALL)
    acq = AcquisitionConfig(survey_gsd_mm_per_px=1.0, survey_overlap=0.6)
    shots = survey_shots(
        wall.vertices, wall.faces, camera=camera, config=acq, safety_distance_m=3.0
    )
    south = [s for s in shots if s.normal[1] < -0.9]
    assert south and all(s.gsd_mm_per_px == pytest.approx(1.0) for s in south)
    # every point of the south face is in ≥ 2 photos (60 % overlap: 2.5 photos a row)
    xs, zs = np.meshgrid(np.linspace(-5.95, 5.95, 25), np.linspace(0.05, 5.95, 13))
    pts = np.stack([xs.ravel(), np.zeros(xs.size), zs.ravel()], 1)
    count = np.zeros(len(pts), int)
    for s in south:
        uv = project(pts, np.asarray(s.position), np.asarray(s.look_at), camera)
        count += (
            (uv[:, 0] >= 0)
            & (uv[:, 0] <= camera.width)
            & (uv[:, 1] >= 0)
            & (uv[:, 1] <= camera.height)
        )
    assert count.min() >= 2
    assert {round(s.normal[0]), round(s.normal[1])} <= {0, 1, -1} and len(
        {s.subject_id for s in shots}
    ) == 4
