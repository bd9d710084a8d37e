"""Pair selection of the sparse step: the pairs COLMAP's spatial matcher proposes from
the photos' GPS cover a drone survey and hold it together; groups left apart are
bridged; the choice of matching says why (no photos are rendered or matched here)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import open3d  # noqa: F401, I001  (load before pycolmap/cv2, see reconstruct/pipeline.py)
import pycolmap
import pytest

from reconstruct import pairs
from reconstruct.images import GpsFix, PhotoInfo
from reconstruct.sfm import SfmConfig, choose_matching
from sample_site.generate import _gps
from tests.sample_site.large_plan import large_plan, seen, wall_grid


def _survey(n: int) -> tuple[list, list[str], np.ndarray]:
    """Shots, names and EXIF GPS (ECEF, metres, with the generator's GNSS noise) of
    the large preset's first `n` survey photos."""
    _, shots = large_plan()
    survey = [s for s in shots if s.group == "survey"][:n]
    lla = np.array([_gps(s)[1] for s in survey])
    return survey, [s.name for s in survey], pycolmap.GPSTransform().ellipsoid_to_ecef(lla)


def _database(path: Path, names: list[str], ecef: np.ndarray) -> Path:
    """A COLMAP database with the images and their GPS priors only (no features)."""
    db = pycolmap.Database.open(path)
    try:
        cam = db.write_camera(pycolmap.Camera.create_from_model_name(0, "PINHOLE", 900.0, 829, 553))
        for name, p in zip(names, ecef, strict=True):
            image_id = db.write_image(pycolmap.Image(name=name, camera_id=cam))
            prior = pycolmap.PosePrior(
                position=p, coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN
            )
            prior.corr_data_id = db.read_image(image_id).data_id
            db.write_pose_prior(prior)
    finally:
        db.close()
    return path


def test_spatial_pairs_cover_a_drone_survey_and_hold_it_together(tmp_path: Path) -> None:
    n = 120
    survey, names, ecef = _survey(n)
    k = SfmConfig().spatial_neighbours
    proposed = pairs.proposed_pairs(_database(tmp_path / "db.db", names, ecef), k)
    # Linear in the photo count, not the n (n - 1) / 2 of exhaustive matching.
    assert n * k / 2 <= len(proposed) <= n * k
    per_photo = {name: 0 for name in names}
    for a, b in proposed:
        per_photo[a] += 1
        per_photo[b] += 1
    assert min(per_photo.values()) >= k
    assert len(pairs.components(names, proposed)) == 1
    # Pairs join photos that see the same wall, despite the GPS noise; position alone
    # also pairs photos taken near each other of two faces (inside a re-entrant
    # corner): those fail verification, but the useful pairs alone must still hold
    # every photo.
    layout, _ = large_plan()
    pts, normals, _ = wall_grid(layout)
    vis = seen(layout, survey, pts, normals)
    index = {name: i for i, name in enumerate(names)}
    useful = [
        (a, b)
        for a, b in proposed
        if (vis[index[a]] & vis[index[b]]).sum()
        >= 0.2 * min(vis[index[a]].sum(), vis[index[b]].sum())
    ]
    assert len(useful) >= 0.6 * len(proposed)
    partners = {name: 0 for name in names}
    for a, b in useful:
        partners[a] += 1
        partners[b] += 1
    assert min(partners.values()) >= 3
    assert len(pairs.components(names, useful)) == 1


def test_groups_left_apart_are_bridged_to_their_nearest_photos() -> None:
    _, names, ecef = _survey(60)
    # Two stretches of the flight whose pairs do not reach across, and a photo
    # with no pair at all (no GPS: the spatial matcher skips it).
    chain = [(names[i], names[i + 1]) for i in range(59) if i not in (29, 44, 45)]
    groups = pairs.components(names, chain)
    assert [len(g) for g in groups] == [30, 15, 14, 1]
    positions = {n: p for n, p in zip(names, ecef, strict=True) if n != names[45]}
    links = pairs.bridge_pairs(groups, positions, per_image=3)
    assert len(pairs.components(names, chain + links)) == 1
    # Each group is joined where it comes closest to the rest (by GPS), the photo
    # without GPS to its neighbours in name order.
    pos = dict(zip(names, ecef, strict=True))
    for group in groups[1:3]:
        cross = [(a, b) for a, b in links if (a in group) != (b in group)]
        d = [np.linalg.norm(pos[a] - pos[b]) for a, b in cross]
        closest = min(
            np.linalg.norm(pos[a] - pos[b])
            for a in group
            for b in names
            if b not in group and b != names[45]
        )
        assert len(cross) >= 15 and min(d) == closest and np.median(d) < 4.0
    lone = [pair for pair in links if names[45] in pair]
    assert sorted(names.index(b if a == names[45] else a) for a, b in lone) == [43, 44, 46]


def _photos(n: int, with_gps: int) -> tuple[PhotoInfo, ...]:
    base = PhotoInfo(
        name="",
        width=800,
        height=600,
        make_model="cam",
        focal_mm=None,
        focal_35mm=None,
        focal_px_exif=None,
        gps=None,
        scale=1.0,
    )
    fix = GpsFix(lat_deg=43.5, lon_deg=10.3, alt_m=5.0)
    return tuple(
        dataclasses.replace(base, name=f"IMG_{i:04d}.JPG", gps=fix if i < with_gps else None)
        for i in range(n)
    )


@pytest.mark.parametrize(
    ("n", "with_gps", "vocab", "method", "why"),
    [
        (20, 20, False, "exhaustive", "20 photos <= 25"),
        (400, 400, False, "spatial", "400 carry GPS"),
        (400, 100, False, "sequential", "GPS in only 100 and no vocabulary tree"),
        (400, 100, True, "vocabtree", "the configured vocabulary tree"),
    ],
)
def test_matching_is_chosen_by_photo_count_and_gps(n, with_gps, vocab, method, why) -> None:
    cfg = SfmConfig(vocab_tree_path=Path("/x/tree.bin") if vocab else None)
    got, reason = choose_matching(cfg, _photos(n, with_gps))
    assert got == method and why in reason
    forced, reason = choose_matching(dataclasses.replace(cfg, matching="sequential"), _photos(n, 0))
    assert forced == "sequential" and "as configured" in reason
