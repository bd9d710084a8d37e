"""The large preset's scene and survey plan are well formed, without rendering its
400 photos: the bastion is the quick preset's, the wall runs on unbroken, the survey
covers every face with drone-like overlap, and the markers are seen large enough
to be decoded (scale checks along the wall)."""

from __future__ import annotations

import numpy as np

from sample_site import closeup_scene
from sample_site import geometry as geo
from sample_site.layout import TARGET_IDS, make_layout
from tests.sample_site.large_plan import large_plan, seen, survey_visibility


def test_the_large_preset_extends_the_quick_bastion() -> None:
    quick, large = make_layout("quick", 3), make_layout("large", 3)
    assert np.array_equal(quick.crack_path, large.crack_path)
    assert large.markers[: len(quick.markers)] == quick.markers
    assert {m.id for m in large.markers[len(quick.markers) :]} == set(TARGET_IDS)
    # Every id once in site.toml, the close-up panel's included.
    ids = [m.id for m in large.markers] + [closeup_scene.MARKER_ID]
    assert len(ids) == len(set(ids))
    assert (large.motion, large.epochs, large.sensors) == (
        quick.motion,
        quick.epochs,
        quick.sensors,
    )
    assert large.noise_seed == quick.noise_seed and large.s_max_m > quick.s_max_m
    assert 90 < large.s_max_m - large.s_min_m < 120  # the atlas' noise lattice bounds it


def test_the_wall_runs_on_unbroken_round_every_corner() -> None:
    layout, _ = large_plan()
    s_v = layout.vertex_s_m()
    for s in s_v[1:-1]:
        for z in (0.0, 3.0, layout.height_m):
            a = geo.surface_point(layout, np.array(s - 1e-4), np.array(z))
            b = geo.surface_point(layout, np.array(s + 1e-4), np.array(z))
            assert np.linalg.norm(a - b) < 1e-3
    # The front faces' mesh spans the whole wall.
    front = [p for p in geo.wall_parts(layout, row_step_m=0.5) if p.name.startswith("front_")]
    s_attr = np.concatenate([p.attrs[:, 0] for p in front])
    assert s_attr.min() == layout.s_min_m and abs(s_attr.max() - layout.s_max_m) < 1e-4


def test_the_survey_covers_every_face_with_drone_like_overlap() -> None:
    layout, _ = large_plan()
    survey, s_grid, vis = survey_visibility()
    assert 400 <= len(survey) <= 420
    assert all(s.camera_id == "canon_eos_m_survey" for s in survey)
    # Every wall point in 3+ photos; every photo sees wall.
    assert vis.sum(0).min() >= 3 and vis.sum(1).min() > 0
    # Flight order: the photos' names follow the wall, so the first N photos are the
    # survey of a shorter wall (the scaling bench's subsets).
    s_seen = np.array([np.median(s_grid[v]) for v in vis])
    assert [s.name for s in survey] == sorted(s.name for s in survey)
    rank = np.argsort(np.argsort(s_seen))
    assert np.corrcoef(rank, np.arange(len(rank)))[0, 1] > 0.99
    assert np.percentile(np.diff(s_seen), 1) > -3.0
    # The same row at the next station shares most of the view (façade rows).
    shared = [
        (vis[i] & vis[i + 3]).sum() / vis[i].sum()
        for i in range(len(survey) - 3)
        if survey[i].T_site_camera[2, 3] < 6
        and abs(survey[i].T_site_camera[2, 3] - survey[i + 3].T_site_camera[2, 3]) < 1.0
    ]
    assert np.median(shared) > 0.75
    # No camera stands inside or on the wall: below the top, 4 m or more from every
    # face (8 m from its own; inside a re-entrant corner the next face is nearer);
    # the high obliques (4.5 m above the top) 3 m or more.
    face = geo.surface_point(layout, np.arange(layout.s_min_m, layout.s_max_m, 0.1), np.array(0.0))
    centres = np.array([s.T_site_camera[:3, 3] for s in survey])
    gap = np.linalg.norm(centres[:, None, :2] - face[None, :, :2], axis=2).min(1)
    low = centres[:, 2] < layout.height_m
    assert gap[low].min() > 4.0 and gap[~low].min() > 3.0


def test_every_marker_is_seen_large_enough_to_decode() -> None:
    layout, _ = large_plan()
    survey, *_ = survey_visibility()
    poses = geo.place_markers(layout)
    centres = np.array([mp.T_block_marker[:3, 3] for mp in poses])
    normals = np.array([mp.T_block_marker[:3, 2] for mp in poses])
    vis = seen(layout, list(survey), centres, normals)
    for k, mp in enumerate(poses):
        corners = mp.corners_block()
        side_px = np.array(
            [
                np.linalg.norm(
                    np.diff(s.intrinsics.project(s.T_site_camera, corners), axis=0), axis=1
                ).min()
                for s in survey
            ]
        )
        # 4x4 ArUco: 6 cells a side, ~3.5 px a cell decodes. The 0.1 m markers of the
        # crack pairs are left to the monitoring photos, as in the quick preset.
        if mp.size_m >= 0.2:
            assert (vis[:, k] & (side_px > 20.0)).sum() >= 3, mp.id
