"""The whole step on real photos (Sceaux, low resolution) and on bad input."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pycolmap
import pytest
import trimesh

from fortezza.errors import UserError
from fortezza.site import SiteFolder
from reconstruct.pipeline import run
from reconstruct.render import render
from tests.reconstruct.configs import SMALL
from tests.reconstruct.conftest import SCEAUX_TOML, make_photo_site


def test_sceaux_all_registered_and_outputs_written(sceaux_site_small):
    site, result = sceaux_site_small
    r = result.summary
    assert result.report == site.report_path("reconstruct")
    assert r.images_total == 11 and r.images_registered == 11
    assert r.images_unregistered == []
    assert r.mean_reprojection_px < 1.0
    assert r.intrinsics_source == ["site.toml calibration"]
    assert r.scale_source == "local"  # no markers, no GPS
    assert r.points > 1000 and r.mesh_faces > 10_000
    for sub in ("images", "sfm", "scale", "dense", "mesh", "texture"):
        assert sub in r.seconds
    m = site.model_dir
    for f in ("mesh.glb", "mesh_full.ply", "mesh.obj", "mesh.mtl", "texture.png", "transform.json"):
        assert (m / f).is_file(), f
    rec = pycolmap.Reconstruction(m / "sparse")
    names = {rec.image(i).name for i in rec.reg_image_ids()}
    assert names == {p.name for p in (site.photos_dir / "2020-01-01").iterdir()}
    cam = next(iter(rec.cameras.values()))
    assert (cam.width, cam.height) == (2832, 2128)  # full resolution in model/sparse
    assert cam.params[0] == pytest.approx(2905.88)  # calibration held fixed
    glb = trimesh.load(m / "mesh.glb", force="mesh")
    assert len(glb.faces) == r.mesh_faces or len(glb.faces) >= r.mesh_faces
    assert glb.visual.uv is not None
    t = json.loads((m / "transform.json").read_text())
    assert np.allclose(np.array(t["R"]) @ np.array(t["R"]).T, np.eye(3), atol=1e-9)
    # local frame: z up = the photos' up direction
    ups = [-(rec.image(i).cam_from_world().matrix()[1, :3]) for i in rec.reg_image_ids()]
    assert np.mean(ups, 0)[2] > 0.9


def test_sceaux_texture_matches_the_photo(sceaux_site_small, artifacts_dir):
    """Rendered from a photo's camera, the textured mesh looks like the photo."""
    site, _ = sceaux_site_small
    m = site.model_dir
    glb = trimesh.load(m / "mesh.glb", force="mesh")
    tex = np.asarray(glb.visual.material.baseColorTexture.convert("RGB"))
    rec = pycolmap.Reconstruction(m / "sparse")
    img = next(rec.image(i) for i in rec.reg_image_ids() if rec.image(i).name == "100_7104.JPG")
    c = img.camera
    s = 480 / c.width
    K = np.array(
        [
            [c.focal_length_x * s, 0, c.principal_point_x * s - 0.5],
            [0, c.focal_length_y * s, c.principal_point_y * s - 0.5],
            [0, 0, 1],
        ]
    )
    T = np.eye(4)
    T[:3] = img.cam_from_world().matrix()
    size = (480, round(c.height * s))
    out, depth = render(glb.vertices, glb.faces, K, T, size, uv=glb.visual.uv, texture=tex)
    photo = cv2.cvtColor(
        cv2.resize(
            cv2.imread(str(site.photos_dir / "2020-01-01" / img.name)),
            size,
            interpolation=cv2.INTER_AREA,
        ),
        cv2.COLOR_BGR2RGB,
    )
    cv2.imwrite(
        str(artifacts_dir / "reconstruct_sceaux_render.png"),
        cv2.cvtColor(np.hstack([photo, out]), cv2.COLOR_RGB2BGR),
    )
    hit = depth > 0
    assert hit.mean() > 0.35  # the façades fill the middle of the photo
    a = cv2.cvtColor(out, cv2.COLOR_RGB2GRAY).astype(float)[hit]
    b = cv2.cvtColor(photo, cv2.COLOR_RGB2GRAY).astype(float)[hit]
    assert np.corrcoef(a, b)[0, 1] > 0.8
    assert np.median(np.abs(a - b)) < 25


def test_second_run_is_seconds(sceaux_site_small):
    site, _ = sceaux_site_small
    t0 = time.perf_counter()
    again = run(site, show_progress=False, config=SMALL)
    assert again.skipped
    assert time.perf_counter() - t0 < 5


def test_no_photos(tmp_path):
    site = make_photo_site(tmp_path, [], SCEAUX_TOML)
    (site / "photos" / "2020-01-01" / "readme.txt").write_text("no photos here")
    with pytest.raises(UserError, match="no photos"):
        run(SiteFolder(site), show_progress=False, config=SMALL)


def test_single_photo(tmp_path, sceaux_photos):
    site = make_photo_site(tmp_path, sceaux_photos[:1], SCEAUX_TOML)
    with pytest.raises(UserError, match="only 1 usable photo"):
        run(SiteFolder(site), show_progress=False, config=SMALL)


def test_only_corrupt_photos(tmp_path):
    site = make_photo_site(tmp_path, [], SCEAUX_TOML)
    for n in ("a.jpg", "b.jpg", "c.jpg"):
        (site / "photos" / "2020-01-01" / n).write_bytes(b"\xff\xd8 broken")
    with pytest.raises(UserError, match="a.jpg"):
        run(SiteFolder(site), show_progress=False, config=SMALL)


def test_no_overlap_keeps_the_old_model(sceaux_site_small, copy_site, tmp_path):
    """Photos that do not overlap: a clear message, and the model written before survives."""
    site0, _ = sceaux_site_small
    root = copy_site(site0.root)
    site = SiteFolder(root)
    glb_before = (site.model_dir / "mesh.glb").read_bytes()
    ep = site.photos_dir / "2020-01-01"
    keep = sorted(ep.iterdir())
    for p in keep:
        p.unlink()
    # three unrelated pictures: a castle, a cathedral, a webcam photo of markers
    from tests.conftest import shared_data

    srcs = [
        keep[0].resolve(),
        *sorted(shared_data("berlin_dom", "images").glob("*.jpg"))[:1],
        *sorted(shared_data("aruco_tutorial").rglob("*.jpg"))[:1],
    ]
    for i, s in enumerate(srcs):
        (ep / f"x{i}{s.suffix}").symlink_to(s)
    with pytest.raises(UserError) as e:
        run(site, show_progress=False, config=SMALL)
    msg = str(e.value)
    assert "overlap" in msg or "registered" in msg
    assert (site.model_dir / "mesh.glb").read_bytes() == glb_before
