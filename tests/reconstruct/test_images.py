"""Reading photos: bad files are reported by name, EXIF focal and GPS are read."""

from __future__ import annotations

import numpy as np
import pytest

from fortezza.config import parse_config
from reconstruct.images import ImagesConfig, initial_intrinsics, read_photos, working_scale
from tests.conftest import shared_data


def test_bad_files_are_skipped_by_name(tmp_path, sceaux_photos):
    src = tmp_path / "photos"
    src.mkdir()
    (src / "good.jpg").symlink_to(sceaux_photos[0])
    (src / "empty.jpg").write_bytes(b"")
    (src / "notes.png").write_text("not an image")
    (src / "cut.jpg").write_bytes(sceaux_photos[1].read_bytes()[:5000])
    files = sorted(src.iterdir())
    res = read_photos(
        files, src, tmp_path / "work", ImagesConfig(max_size_px=400), show_progress=False
    )
    assert [p.name for p in res.photos] == ["good.jpg"]
    assert {n for n, _ in res.skipped} == {"empty.jpg", "notes.png", "cut.jpg"}
    p = res.photos[0]
    assert (p.width, p.height) == (2832, 2128)
    assert p.work_size == (400, 301)
    assert p.focal_mm == pytest.approx(5.85) and p.focal_35mm == 35
    assert (tmp_path / "work" / "good.jpg").is_file()


def test_gps_and_exif_focal_from_berlin(tmp_path):
    d = shared_data("berlin_dom", "images")
    files = sorted(d.glob("*.jpg"))
    res = read_photos(files, d, tmp_path / "w", ImagesConfig(max_size_px=300), show_progress=False)
    assert len(res.photos) == 3
    g = res.photos[0].gps
    assert g is not None
    assert g.lat_deg == pytest.approx(52.5189, abs=1e-3)
    assert g.lon_deg == pytest.approx(13.4003, abs=1e-3)
    k = initial_intrinsics(parse_config({"site": {"name": "b"}}), res.photos[0])
    # iPhone 4S: 35 mm equivalent 35 mm on a 3264 px long side
    assert k.params[0] == pytest.approx(35 / 36 * 3264, rel=1e-6)
    assert not k.fixed and k.source.startswith("EXIF")


def test_calibration_from_site_toml_is_fixed(tmp_path, sceaux_photos):
    import tomllib

    from tests.reconstruct.conftest import SCEAUX_TOML

    cfg = parse_config(tomllib.loads(SCEAUX_TOML))
    res = read_photos(
        sceaux_photos[:1],
        sceaux_photos[0].parent,
        tmp_path,
        ImagesConfig(max_size_px=200),
        show_progress=False,
    )
    k = initial_intrinsics(cfg, res.photos[0])
    assert k.fixed and k.model == "PINHOLE" and k.params[0] == pytest.approx(2905.88)


def test_working_scale():
    assert working_scale(2832, 2128, 1600) == pytest.approx(1600 / 2832)
    assert working_scale(1296, 864, 1600) == 1.0
    assert working_scale(5184, 3456, 0) == 1.0


@pytest.mark.parametrize(
    ("model", "params"),
    [
        ("OPENCV", (5653.582, 5655.561, 2613.254, 1717.978, -0.0862, 0.0418, 3.1e-4, -2.2e-4)),
        ("PINHOLE", (2261.87, 2262.66, 1037.5, 691.0)),
        ("SIMPLE_RADIAL", (5654.0, 2592.0, 1728.0, 0.01)),
    ],
)
def test_working_intrinsics_round_trip(model, params):
    """A 5184×3456 photo worked at 1600×1067 is scaled 0.03 % more in y than in x (the
    rows are rounded): the working camera must be scaled per axis as the image was,
    so that rescaling it back gives the photo's own intrinsics (it came back with fy
    0.031 % short and cy 0.54 px off, and the model's scale 0.05 % off the truth)."""
    import pycolmap

    from reconstruct.images import Intrinsics
    from reconstruct.sfm import _work_params

    W, H = 5184, 3456
    w, h = round(W * 1600 / W), round(H * 1600 / W)
    assert (w, h) == (1600, 1067)
    k = Intrinsics(model=model, params=params, fixed=True, source="test")
    cam = pycolmap.Camera.create_from_model_name(1, model, 1.0, w, h)
    cam.params = _work_params(k, w / W, h / H)
    cam.rescale(W, H)
    np.testing.assert_allclose(cam.params, params, rtol=1e-7, atol=1e-9)
