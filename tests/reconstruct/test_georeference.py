"""Berlin Dom (3 iPhone photos with GPS): the sparse model comes out in ENU metres."""

from __future__ import annotations

import numpy as np
import pycolmap

from fortezza.config import parse_config
from reconstruct.images import ImagesConfig, initial_intrinsics, read_photos
from reconstruct.pipeline import _to_full_resolution
from reconstruct.scale import ScaleConfig, enu_origin, estimate_transform, gps_enu
from reconstruct.sfm import SfmConfig, run_sfm
from tests.conftest import shared_data


def _berlin_sfm(tmp_path, *, max_size_px: int, sfm: SfmConfig):
    """(photo folder, read photos, site config, SfM result) for the three photos."""
    d = shared_data("berlin_dom", "images")
    files = sorted(d.glob("*.jpg"))
    res = read_photos(
        files, d, tmp_path / "images", ImagesConfig(max_size_px=max_size_px), show_progress=False
    )
    cfg = parse_config({"site": {"name": "Berliner Dom"}})
    K = {p.name: initial_intrinsics(cfg, p) for p in res.photos}
    return (
        d,
        res,
        cfg,
        run_sfm(tmp_path, tmp_path / "images", res.photos, K, sfm, show_progress=False),
    )


def test_berlin_is_georeferenced(tmp_path):
    d, res, cfg, sfm = _berlin_sfm(tmp_path, max_size_px=1024, sfm=SfmConfig(max_num_features=4096))
    rec = sfm.reconstruction
    assert rec.num_reg_images() == 3
    _to_full_resolution(rec, {p.name: p for p in res.photos})
    T = estimate_transform(rec, d, res.photos, cfg, ScaleConfig(), show_progress=False)
    assert T.source == "gps"
    rec.transform(T.sim3d())
    enu = gps_enu(res.photos, enu_origin(cfg, res.photos))
    for i in rec.reg_image_ids():
        img = rec.image(i)
        # consumer GPS (±5 m per EXIF): the fit lands the cameras within metres of it
        assert np.linalg.norm(img.projection_center() - enu[img.name]) < 10
    # the photos were taken a few metres apart (a street in front of the cathedral)
    c = np.array([rec.image(i).projection_center() for i in rec.reg_image_ids()])
    assert 1 < np.linalg.norm(c[0] - c[-1]) < 100
    assert isinstance(T.sim3d(), pycolmap.Sim3d)


def test_global_mapper_option(tmp_path):
    *_, sfm = _berlin_sfm(
        tmp_path, max_size_px=800, sfm=SfmConfig(mapper="global", max_num_features=2048)
    )
    assert sfm.reconstruction.num_reg_images() == 3
    assert sfm.reconstruction.compute_mean_reprojection_error() < 2.0
