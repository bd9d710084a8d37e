"""`fortezza init` for the markers: intrinsics from EXIF, markers seen, a site.toml
people can extend (array-of-tables, commented examples), pairs without a crack."""

from __future__ import annotations

import re
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fortezza.config import parse_config
from fortezza.init_site import init_site
from tests.conftest import shared_data
from tests.overlays.markers.world import Variant, camera_matrix, camera_poses, marker_poses, render


def test_init_fills_the_sensor_from_exif(tmp_path: Path) -> None:
    src = shared_data("sceaux_castle", "images")
    photos = tmp_path / "in"
    photos.mkdir()
    for p in sorted(src.glob("*.JPG"))[:2]:
        shutil.copy(p, photos / p.name)
    site = init_site(tmp_path / "site", photos, epoch="2026-03-01", show_progress=False)
    (cam,) = site.load_config().cameras
    # the Kodak Z612's EXIF has a 35 mm-equivalent focal (35 mm at 5.85 mm); the
    # calibrated focal (images/K.txt) is 2905.88 px
    K = np.loadtxt(src / "K.txt")
    assert cam.sensor_width_mm is not None and cam.focal_length_mm is not None
    f_px = cam.focal_length_mm / cam.sensor_width_mm * cam.width
    assert abs(f_px / K[0, 0] - 1) < 0.03, (f_px, K[0, 0])
    text = site.config_path.read_text()
    assert "35 mm-equivalent" in text and "No ArUco markers were seen" in text


def _uncomment_examples(text: str) -> str:
    out = []
    started = False
    for line in text.splitlines():
        if line.startswith("# [[markers.list]]"):
            started = True
        if started and line.startswith("# ") and not line.startswith("# docs/"):
            body = line[2:]
            if re.match(r"^(\[|[a-z_]+ = )", body):
                out.append(body)
                continue
        if not line.startswith("#"):
            out.append(line)
    return "\n".join(out) + "\n"


def test_init_lists_the_markers_and_writes_an_extendable_site_toml(tmp_path: Path) -> None:
    v = Variant(scale=0.25, photos_per_distance=1, supersample=3, jpeg=95)
    K, W, H = camera_matrix(v.scale)
    rng = np.random.default_rng(0)
    photos = tmp_path / "in"
    photos.mkdir()
    for name, T in camera_poses(rng, 1)[:2]:  # 3 m and 6.5 m
        (photos / name).write_bytes(render(K, (W, H), T, marker_poses(0), v, rng))
    site = init_site(tmp_path / "site", photos, epoch="2026-03-01", show_progress=False)
    text = site.config_path.read_text()
    assert "pairs = []" not in text and "list = []" not in text
    seen = {m["id"]: m for m in site.read_report("init")["markers_seen"]}
    assert set(seen) == {3, 4, 20, 23, 27, 38}
    assert all(m["dictionary"] == "DICT_4X4_50" for m in seen.values())
    # the 0.2 m markers look about twice the 0.1 m ones
    assert 1.6 < seen[3]["side_px"] / seen[27]["side_px"] < 2.4
    assert "#   DICT_4X4_50 27: 2 photos" in text
    # the commented examples, uncommented, are a valid configuration to build on
    cfg = parse_config(tomllib.loads(_uncomment_examples(text)))
    assert [m.id for m in cfg.markers.list] == [3, 4] and cfg.pairs[0].markers == (3, 4)
    assert cfg.cracks[0].id == "C1" and cfg.sensors[0].crack == "C1"


def test_a_pair_needs_no_crack() -> None:
    cfg = parse_config(
        {
            "site": {"name": "w"},
            "markers": {"list": [{"id": 1, "size_m": 0.1}, {"id": 2, "size_m": 0.1}]},
            "pairs": [{"id": "1-2", "markers": [1, 2]}],
        }
    )
    assert cfg.pairs[0].crack is None
    with pytest.raises(Exception, match="no crack"):
        parse_config(
            {
                "site": {"name": "w"},
                "markers": {"list": [{"id": 1, "size_m": 0.1}, {"id": 2, "size_m": 0.1}]},
                "pairs": [{"id": "1-2", "markers": [1, 2], "crack": "C9"}],
            }
        )


def test_sensor_width_from_each_exif_source() -> None:
    """The Canon EOS M (5184×3456, 22.3 mm sensor) at 24 mm, described three ways."""
    from fortezza.init_site import PhotoInfo, sensor_width

    base = dict(path=Path("x.jpg"), width=5184, height=3456, focal_length_mm=24.0, taken_at=None)
    plane = PhotoInfo(make_model="Canon EOS M", focal_plane_px_per_mm=5184 / 22.3, **base)
    w, how = sensor_width(plane)
    assert w == pytest.approx(22.3) and "focal-plane" in how
    # 35 mm-equivalent 38 mm at 24 mm: crop 1.58, the diagonal of a 22.3 × 14.9 mm sensor
    eq = PhotoInfo(make_model="Canon EOS M", focal_35mm=38.0, **base)
    w, how = sensor_width(eq)
    assert w == pytest.approx(22.7, abs=0.3) and "35 mm-equivalent" in how and "assumed" in how
    table = PhotoInfo(make_model="DJI FC6310", **base)
    w, how = sensor_width(table)
    assert w == 13.2 and "sensor table" in how
    w, how = sensor_width(PhotoInfo(make_model="Unknown Cam", **base))
    assert w is None and "not in the sensor table" in how
