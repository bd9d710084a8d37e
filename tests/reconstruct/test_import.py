"""`fortezza import-model`: a mesh or COLMAP model made elsewhere, placed in the site
frame (a given similarity, GCPs or camera centres, the markers), used by the later steps
(reconstruct keeps it, the viewer draws it with its overlays); bad input refused with
nothing written."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from fortezza.errors import UserError
from fortezza.site import SiteFolder
from reconstruct import import_model
from reconstruct.export import read_ply
from reconstruct.import_model import ImportConfig
from reconstruct.scale import umeyama
from tests.conftest import shared_data
from tests.viewer import site_builder as sb

# a similarity taking the site frame to the "other software's" frame: x_in = s R x + t
S_IN = 2.5
R_IN = Rotation.from_euler("zyx", [40.0, -15.0, 7.0], degrees=True).as_matrix()
T_IN = np.array([120.0, -43.0, 7.5])


def _to_input(x: np.ndarray) -> np.ndarray:
    return S_IN * x @ R_IN.T + T_IN


def _site_from_input_json(path: Path) -> Path:
    # the inverse: x_site = (1/s) Rᵀ (x_in - t)
    s, R = 1 / S_IN, R_IN.T
    path.write_text(json.dumps({"scale": s, "R": R.tolist(), "t": (-s * R @ T_IN).tolist()}))
    return path


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {
        p.relative_to(folder).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture()
def wall_site(tmp_path: Path) -> tuple[SiteFolder, trimesh.Trimesh, Path]:
    """The viewer's test site (overlays, no model) and the wall mesh in another frame,
    as a textured OBJ."""
    site = sb.build_site(tmp_path / "site", model=False)
    wall = sb.wall_mesh(subdivisions=3)
    moved = wall.copy()
    moved.vertices = _to_input(np.asarray(wall.vertices))
    obj = tmp_path / "in" / "wall.obj"
    obj.parent.mkdir()
    moved.export(obj)
    return site, wall, obj


def test_textured_mesh_placed_by_a_similarity_is_what_the_viewer_shows(wall_site, tmp_path):
    site, wall, obj = wall_site
    cfg = ImportConfig(
        mesh=obj, transform=_site_from_input_json(tmp_path / "T.json"), web_faces=300
    )
    res = import_model.run(site, config=cfg, show_progress=False)
    assert res.info.frame == "transform" and res.info.textured
    V, F, C = read_ply(site.model_dir / "mesh_full.ply")
    assert len(F) == len(wall.faces) and np.abs(V - wall.vertices).max() < 1e-5  # float32
    # the full texture kept as is; the web mesh decimated, its texture re-sampled from it
    full = trimesh.load(site.model_dir / "mesh.obj", process=False, force="mesh")
    assert np.array_equal(np.asarray(full.visual.material.image.convert("RGB")),
                          np.asarray(sb.brick_texture()))  # fmt: skip
    web = trimesh.load(site.model_dir / "mesh.glb", force="mesh")
    assert len(web.faces) <= 300 and res.info.faces_web == len(web.faces)
    # the web texture's colours where the front face's texture is known: the brick image
    front = np.asarray(web.vertices)[:, 1] < sb.WALL_Y_M[0] + 1e-3
    assert front.sum() > 10
    src = np.asarray(sb.brick_texture()).astype(float)
    v = np.asarray(web.vertices)[front]
    u = (v[:, 0] - sb.WALL_X_M[0]) / (sb.WALL_X_M[1] - sb.WALL_X_M[0])
    w = (v[:, 2] - sb.WALL_Z_M[0]) / (sb.WALL_Z_M[1] - sb.WALL_Z_M[0])
    truth = src[
        np.clip(((1 - w) * 512).astype(int), 0, 511), np.clip((u * 512).astype(int), 0, 511)
    ]
    got = np.asarray(web.visual.to_color().vertex_colors)[front, :3].astype(float)
    assert np.median(np.abs(got - truth)) < 30  # bilinear, at chart borders: a few levels
    # reconstruct keeps the imported model (fingerprints), and says so
    from reconstruct.pipeline import run as reconstruct

    before = _snapshot(site.model_dir)
    r = reconstruct(site, show_progress=False)
    assert r.skipped and r.summary.ran == ["import-model"] and r.summary.dense_method == "imported"
    assert _snapshot(site.model_dir) == before
    # the viewer draws it with the site's overlays on its surface
    from viewer.app import start

    app = start(site, port=0, mode="engineer")
    try:
        for name in ("/site/mesh", "/overlays/cracks/C1/line", "/overlays/pairs/27-20/link"):
            assert app.server.scene.get_handle_by_name(name) is not None, name
        assert np.allclose(app.cracks["C1"].polyline_site_m[:, 1], sb.WALL_Y_M[0], atol=1e-3)
    finally:
        app.stop()


def test_glb_y_up_and_gcps(wall_site, tmp_path):
    site, wall, _ = wall_site
    # a GLB from other software: Y up, so its (x, y, z) are the input frame's (x, z, -y)
    moved = wall.copy()
    Vin = _to_input(np.asarray(wall.vertices))
    moved.vertices = Vin @ import_model.GLB_Y_UP  # the inverse rotation (orthonormal)
    glb = tmp_path / "wall.glb"
    glb.write_bytes(moved.export(file_type="glb"))
    corners = np.array([[-3.0, -0.4, 0.0], [3.0, -0.4, 0.0], [3.0, -0.4, 4.0], [-3, 0.4, 4.0]])
    gcps = tmp_path / "gcps.json"
    pts = [{"input": _to_input(c).tolist(), "site": c.tolist()} for c in corners]
    gcps.write_text(json.dumps({"points": pts}))
    res = import_model.run(site, config=ImportConfig(mesh=glb, gcps=gcps), show_progress=False)
    assert res.info.frame == "gcps" and max(res.info.gcp_residuals_m) < 1e-6
    V, _, _ = read_ply(site.model_dir / "mesh_full.ply")
    assert np.abs(V - wall.vertices).max() < 1e-5


def test_gcps_in_wgs84_through_the_site_origin(wall_site, tmp_path):
    """Control points given as latitude, longitude and ellipsoidal height: placed through
    [site.origin] (the site frame is ENU there). Their WGS84 positions are made here by
    another route than the import's (publish.georef's ECEF matrix, then pyproj's ECEF →
    WGS84), so a wrong axis order or frame shows."""
    import pyproj

    from fortezza.config import GeodeticOrigin
    from publish.georef import T_ecef_site
    from tests.publish.conftest import ORIGIN

    site, wall, obj = wall_site
    corners = np.array([[-3.0, -0.4, 0.0], [3.0, -0.4, 0.0], [3.0, -0.4, 4.0], [-3, 0.4, 4.0]])
    gcps = tmp_path / "gcps.json"
    T = T_ecef_site(GeodeticOrigin(**ORIGIN))
    to_lla = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
    pts = []
    for c in corners:
        lon, lat, alt = to_lla.transform(*(T[:3, :3] @ c + T[:3, 3]))
        pts.append({"input": _to_input(c).tolist(), "wgs84": [lat, lon, alt]})
    gcps.write_text(json.dumps({"points": pts}))
    with pytest.raises(UserError, match=r"need the site's geodetic origin: add \[site.origin\]"):
        import_model.run(site, config=ImportConfig(mesh=obj, gcps=gcps), show_progress=False)
    with open(site.config_path, "a", encoding="utf-8") as f:
        f.write("\n[site.origin]\n" + "".join(f"{k} = {v}\n" for k, v in ORIGIN.items()))
    res = import_model.run(site, config=ImportConfig(mesh=obj, gcps=gcps), show_progress=False)
    assert res.info.frame == "gcps" and res.info.source == import_model.GCPS_WGS84
    assert max(res.info.gcp_residuals_m) < 1e-4  # 0.1 mm
    V, _, _ = read_ply(site.model_dir / "mesh_full.ply")
    assert np.abs(V - wall.vertices).max() < 1e-4
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"points": [{"input": [0, 0, 0], "wgs84": [120.0, 10.0, 0.0]}] * 3}))
    with pytest.raises(UserError, match="not \\[lat°, lon°, alt m\\]"):
        import_model.run(site, config=ImportConfig(mesh=obj, gcps=bad), show_progress=False)


def _photo_site(wall_site, tmp_path):
    """The test site with three photos of the brick wall (rendered, JPEG) and their
    cameras as a COLMAP model, the wall as an untextured PLY in the site frame."""
    import pycolmap
    from PIL import Image

    from reconstruct.render import render

    site, wall, _ = wall_site
    W, H, f = 640, 480, 420.0
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(
        pycolmap.Camera(
            model="PINHOLE", width=W, height=H, params=[f, f, W / 2, H / 2], camera_id=1
        )
    )
    photos = site.photos_dir / site.reference_epoch()
    atlas = np.asarray(wall.visual.material.image.convert("RGB"))
    for i, x in enumerate((-1.8, 0.0, 1.8), start=1):
        # looking at the wall's front (y = -0.4) from 3.4 m: camera x right, y down, z +y
        R = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
        C = np.array([x, -3.8, 2.0])
        T_cam = np.eye(4)
        T_cam[:3, :3], T_cam[:3, 3] = R, -R @ C
        img, _ = render(
            wall.vertices,
            wall.faces,
            K,
            T_cam,
            (W, H),
            uv=np.asarray(wall.visual.uv),
            texture=atlas,
            background=90,
        )
        name = f"IMG_{i}.jpg"
        Image.fromarray(img).save(photos / name, quality=95)
        im = pycolmap.Image(name=name, camera_id=1, image_id=i)
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ C))
    sparse = tmp_path / "in" / "sparse"
    sparse.mkdir(parents=True)
    rec.write(sparse)
    ply = tmp_path / "in" / "wall.ply"
    trimesh.Trimesh(wall.vertices, wall.faces, process=False).export(ply)
    ident = tmp_path / "in" / "identity.json"
    ident.write_text(json.dumps({"scale": 1.0, "R": np.eye(3).tolist(), "t": [0, 0, 0]}))
    return site, wall, sparse, ply, ident


def test_untextured_mesh_textured_from_the_photos(wall_site, tmp_path):
    """An untextured mesh is textured from the site's photos by reconstruct's own
    texturing: the front of the wall then shows the bricks it was photographed with."""
    from reconstruct.resample import SourceTexture

    site, wall, sparse, ply, ident = _photo_site(wall_site, tmp_path)
    cfg = ImportConfig(mesh=ply, sparse=sparse, transform=ident, texture=True, web_faces=500)
    res = import_model.run(site, config=cfg, show_progress=False)
    assert res.info.textured and 0.2 < res.info.textured_from_photos < 0.6  # front + a side
    assert not any("imported untextured" in w for w in res.info.warnings)
    got = SourceTexture.from_obj(site.model_dir / "mesh.obj", needed_by="the test")
    truth = SourceTexture(
        np.asarray(wall.vertices), np.asarray(wall.faces), np.asarray(wall.visual.uv),
        np.asarray(wall.visual.material.image.convert("RGB")),
    )  # fmt: skip
    rng = np.random.default_rng(1)
    P = np.column_stack(
        [rng.uniform(-2.5, 2.5, 2000), np.full(2000, -0.4), rng.uniform(0.6, 3.4, 2000)]
    )
    err = np.abs(got.colours(P).astype(float) - truth.colours(P).astype(float)).mean()
    # baseline: the same points one course of bricks (0.25 m) up: other bricks, other tones
    off = np.abs(
        got.colours(P).astype(float) - truth.colours(P + [0, 0, 0.25]).astype(float)
    ).mean()
    assert err < 12 and off > 2 * err, (err, off)
    # without cameras: one line, nothing written
    site2 = sb.build_site(tmp_path / "site2", model=False)
    before = {k: v for k, v in _snapshot(site2.root).items() if not k.startswith(".fortezza")}
    with pytest.raises(UserError, match="--texture needs cameras"):
        import_model.run(
            site2, config=ImportConfig(mesh=ply, transform=ident, texture=True), show_progress=False
        )
    after = {k: v for k, v in _snapshot(site2.root).items() if not k.startswith(".fortezza")}
    assert after == before


def test_bad_input_is_refused_and_nothing_is_written(wall_site, tmp_path, monkeypatch):
    site, wall, obj = wall_site
    T = _site_from_input_json(tmp_path / "T.json")
    import_model.run(site, config=ImportConfig(mesh=obj, transform=T), show_progress=False)
    before = _snapshot(site.model_dir)

    def refused(cfg: ImportConfig, match: str) -> None:
        with pytest.raises(UserError, match=match):
            import_model.run(site, config=cfg, show_progress=False)
        assert _snapshot(site.model_dir) == before

    refused(ImportConfig(), "nothing to import")
    refused(ImportConfig(mesh=obj), "a mesh alone carries no frame")
    bad = tmp_path / "wall.stl"
    bad.write_text("solid x\nendsolid x\n")
    refused(ImportConfig(mesh=bad, transform=T), "unknown mesh format")
    line = tmp_path / "line.json"
    line.write_text(
        json.dumps({"points": [{"input": [k, 0, 0], "site": [k, 1, 0]} for k in range(4)]})
    )
    refused(ImportConfig(mesh=obj, gcps=line), "on a line")
    refused(ImportConfig(mesh=obj, gcps=tmp_path / "T.json"), "1 control point|0 control point")
    (tmp_path / "sparse").mkdir()
    refused(ImportConfig(sparse=tmp_path / "sparse", transform=T), "no COLMAP model there")
    # an interruption half-way (the web mesh fails): the old model/ stays whole
    from reconstruct import export

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(export, "write_web_glb", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        import_model.run(site, config=ImportConfig(mesh=obj, transform=T), show_progress=False)
    assert _snapshot(site.model_dir) == before
    assert not [p for p in site.root.iterdir() if p.name.startswith(".model.")]


def test_mesh_without_uvs_is_imported_untextured_with_a_warning(wall_site, tmp_path, caplog):
    site, wall, _ = wall_site
    ply = tmp_path / "wall.ply"
    trimesh.Trimesh(_to_input(np.asarray(wall.vertices)), wall.faces).export(ply)
    T = _site_from_input_json(tmp_path / "T.json")
    with caplog.at_level("WARNING"):
        res = import_model.run(
            site, config=ImportConfig(mesh=ply, transform=T), show_progress=False
        )
    assert not res.info.textured and "no texture coordinates" in res.info.warnings[0]
    assert any("imported untextured" in r.getMessage() for r in caplog.records)
    assert not (site.model_dir / "mesh.obj").exists()
    from viewer.scene import load_model

    assert not load_model(site).textured  # drawn in a flat colour, with its own warning
    # the steps that need a texture say so in one line
    from publish import lod

    with pytest.raises(UserError, match="mesh.obj: missing"):
        lod.run(site, show_progress=False)


def _voxel(sparse: Path) -> float:
    import pycolmap

    rec = pycolmap.Reconstruction(sparse)
    C = np.array([rec.image(i).projection_center() for i in rec.reg_image_ids()])
    return float(np.linalg.norm(C[:, None] - C[None], axis=2).max() / 500)


def test_openmvs_sceaux_mesh_aligned_by_camera_centres(sceaux_site_small, copy_site):
    """The small Sceaux site's SfM runs on 800 px images: its cameras and OpenMVS's
    (full resolution) agree to ~1.6 voxels (the full-resolution SfM, to < 1: the slow test
    below); the ICP refinement on the site's mesh then brings the surfaces together."""
    mvs = shared_data("openmvs_sceaux")
    site0, _ = sceaux_site_small
    site = SiteFolder(copy_site(site0.root))
    cfg = ImportConfig(
        mesh=mvs / "scene_mesh_refine.ply", gcps=mvs / "camera_centres.json", refine=True
    )
    res = import_model.run(site, config=cfg, show_progress=False)
    voxel = _voxel(site.model_dir / "sparse")  # 1/500 of the camera spread
    resid = np.array(res.info.gcp_residuals_m)
    assert len(resid) == 11 and np.median(resid) <= 2 * voxel, (np.median(resid), voxel)
    assert res.info.source == "local" and not res.info.textured
    # the surface lands on Fortezza's own mesh of the same photos (measured here, not the
    # ICP's own figure)
    import open3d as o3d

    V0, F0, _ = read_ply(site0.model_dir / "mesh_full.ply")
    V1, _, _ = read_ply(site.model_dir / "mesh_full.ply")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(V0.astype(np.float32)), o3d.core.Tensor(F0.astype(np.uint32))
    )
    d = scene.compute_distance(o3d.core.Tensor(V1[::3].astype(np.float32))).numpy()
    assert res.info.refine_median_m is not None
    before, after = res.info.refine_median_m
    assert after < before and np.median(d) <= 1.5 * voxel, (before, after, np.median(d), voxel)
    # shown by the viewer (untextured: a flat colour)
    from viewer.scene import load_model

    assert len(load_model(site).mesh.faces) == res.info.faces_web


@pytest.mark.slow
def test_openmvs_cameras_agree_with_a_full_resolution_sfm_within_a_voxel(tmp_path, sceaux_photos):
    """pycolmap's SfM of the 11 photos at full resolution (~5 min on 2 cores), and
    OpenMVS's cameras mapped onto it by import-model's GCP fit: median ≤ 1 voxel."""
    from reconstruct import pipeline
    from tests.reconstruct.conftest import SCEAUX_TOML, make_photo_site

    mvs = shared_data("openmvs_sceaux")
    site = SiteFolder(make_photo_site(tmp_path / "s", sceaux_photos, SCEAUX_TOML))
    cfg = pipeline.ReconstructConfig()
    cfg = dataclasses.replace(cfg, images=dataclasses.replace(cfg.images, max_size_px=0))
    job = pipeline._Job(site, cfg, False)
    job.work.mkdir(parents=True)
    for step in pipeline.SUBSTEPS[:3]:  # images, sfm, scale: model/sparse
        step.build(job)
    S, D, from_cameras = import_model._gcp_pairs(mvs / "camera_centres.json", site)
    s, R, t = umeyama(S, D)
    resid = np.linalg.norm(s * S @ R.T + t - D, axis=1)
    voxel = _voxel(site.model_dir / "sparse")
    assert from_cameras and len(resid) == 11
    assert np.median(resid) <= voxel, (np.median(resid), voxel)


def test_a_model_in_an_unknown_frame_is_refused(sceaux_site_small, copy_site):
    site0, _ = sceaux_site_small
    site = SiteFolder(copy_site(site0.root))
    before = _snapshot(site.model_dir)
    cfg = ImportConfig(sparse=site0.model_dir / "sparse", mesh=site0.model_dir / "mesh_full.ply")
    with pytest.raises(UserError, match="frame is unknown.*--gcps"):
        import_model.run(site, config=cfg, show_progress=False)
    assert _snapshot(site.model_dir) == before


@pytest.mark.slow
def test_colmap_model_written_by_pycolmap_round_trips_on_the_quick_site(processed_site, tmp_path):
    """The quick site's own model (COLMAP text + OBJ) moved into an arbitrary frame, as
    another program would hand it over; the markers in its photos put it back (~3 min
    on 2 cores: marker detection in the 46 photos)."""
    import pycolmap

    src = processed_site
    rec = pycolmap.Reconstruction(src.model_dir / "sparse")
    centres0 = {
        rec.image(i).name: np.asarray(rec.image(i).projection_center()) for i in rec.reg_image_ids()
    }
    rec.transform(pycolmap.Sim3d(S_IN, pycolmap.Rotation3d(R_IN), T_IN.reshape(3, 1)))
    sparse = tmp_path / "colmap"
    sparse.mkdir()
    rec.write_text(sparse)  # text, as other software writes it
    mesh = trimesh.load(src.model_dir / "mesh.obj", process=False, force="mesh")
    V0 = np.asarray(mesh.vertices).copy()
    mesh.vertices = _to_input(V0)
    obj = tmp_path / "mesh" / "model.obj"
    obj.parent.mkdir()
    mesh.export(obj)
    epoch = src.reference_epoch()
    photos = sorted(p for p in (src.photos_dir / epoch).rglob("*") if p.is_file())
    dst = tmp_path / "site"
    (dst / "photos" / epoch).mkdir(parents=True)
    for p in photos:  # the same photos, same relative names
        rel = p.relative_to(src.photos_dir / epoch)
        (dst / "photos" / epoch / rel).parent.mkdir(parents=True, exist_ok=True)
        (dst / "photos" / epoch / rel).symlink_to(p)
    shutil.copy(src.config_path, dst / "site.toml")
    site = SiteFolder(dst)
    res = import_model.run(site, config=ImportConfig(sparse=sparse, mesh=obj), show_progress=False)
    assert res.info.frame == "markers" and res.info.source == "markers+survey"
    back = pycolmap.Reconstruction(site.model_dir / "sparse")
    err = [
        np.linalg.norm(np.asarray(back.image(i).projection_center()) - centres0[back.image(i).name])
        for i in back.reg_image_ids()
    ]
    assert len(err) == len(centres0) and np.median(err) < 0.002, np.median(err)  # metres
    V, _, _ = read_ply(site.model_dir / "mesh_full.ply")
    assert np.median(np.linalg.norm(V - V0, axis=1)) < 0.002
    assert res.info.textured and (site.model_dir / "texture.png").is_file()
