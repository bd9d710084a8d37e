"""Georeferenced exports: the site frame ↔ CRS map against pyproj's own geographic
path, and LAS / LAZ / E57 / PLY / OBJ round trips to the site frame within 1 cm."""

from __future__ import annotations

import shutil
from collections import namedtuple

import laspy
import numpy as np
import pyproj
import pytest
import trimesh

from fortezza.config import GeodeticOrigin
from fortezza.errors import UserError
from overlays.missions.geodesy import site_to_wgs84
from publish import folders
from publish.georef import SiteCRS, load_transform, parse_crs
from publish.georef_export import GeorefExportConfig, read_e57, read_las, run
from reconstruct.export import read_ply
from tests.publish.conftest import ORIGIN, add_geo_model
from tests.viewer.site_builder import build_site

ORIG = GeodeticOrigin(**ORIGIN)


def test_site_crs_agrees_with_the_geographic_path():
    """ENU → ECEF → UTM (ours) equals WGS84 lat/lon/h → UTM (pyproj alone), and map
    distances are ground distances times the projection's scale factor."""
    sc = SiteCRS(ORIG, parse_crs("EPSG:32632"))
    P = np.array([[0, 0, 0], [100, 0, 0], [0, 100, 0], [30, -40, 25.0]])
    Q = sc.site_to_crs(P)
    geo = [site_to_wgs84(ORIG, p) for p in P]
    t = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:32632", always_xy=True)
    ref = np.array([[*t.transform(lon, lat)[:2], h] for lat, lon, h in geo])
    assert np.abs(Q - ref).max() < 1e-3
    assert Q[0, 2] == pytest.approx(ORIGIN["alt_m"], abs=1e-6)
    k = pyproj.Proj(sc.crs).get_factors(ORIG.lon_deg, ORIG.lat_deg).meridional_scale
    for j in (1, 2):
        assert np.linalg.norm(Q[j, :2] - Q[0, :2]) / 100.0 == pytest.approx(k, abs=2e-6)
    assert np.abs(sc.crs_to_site(Q) - P).max() < 1e-6


@pytest.mark.parametrize("code", ["EPSG:999999", "not a crs", "EPSG:4326", "EPSG:5714"])
def test_bad_crs_is_a_user_error(code):
    with pytest.raises(UserError, match="--crs"):
        parse_crs(code)


def test_export_round_trips_within_1cm(geo_site, tmp_path):
    out = tmp_path / "georef"
    res = run(geo_site, out, config=GeorefExportConfig(crs="EPSG:32632"), show_progress=False)
    names = {p.name for p in res.files}
    assert {
        "points.las",
        "points.laz",
        "points.e57",
        "mesh_full.ply",
        "mesh.obj",
        "georef.json",
    } <= names
    V, _, C = read_ply(geo_site.model_dir / "mesh_full.ply")
    t = load_transform(out / "georef.json")
    sc = SiteCRS(t.origin, pyproj.CRS.from_wkt(t.crs_wkt))
    assert t.crs == "EPSG:32632"
    off = np.asarray(t.offset_crs_m)
    assert off[0] % 1000 == 0 and off[1] % 1000 == 0
    for name, reader in (
        ("points.las", read_las),
        ("points.laz", read_las),
        ("points.e57", read_e57),
    ):
        Q, Cr, wkt = reader(out / name)
        assert pyproj.CRS.from_wkt(wkt).to_epsg() == 32632, name
        err = np.linalg.norm(sc.crs_to_site(Q) - V, axis=1)
        assert err.max() < 0.01, f"{name}: {err.max() * 1000:.2f} mm"
        assert (Cr == C).all(), name
    assert (out / "points.laz").stat().st_size < 0.7 * (out / "points.las").stat().st_size
    with laspy.open(out / "points.laz") as r:
        assert r.header.are_points_compressed
    mp = trimesh.load(out / "mesh_full.ply", process=False)
    assert np.linalg.norm(sc.crs_to_site(np.asarray(mp.vertices) + off) - V, axis=1).max() < 0.01
    assert "EPSG:32632" in (out / "mesh_full.ply").read_bytes()[:2000].decode("ascii", "replace")
    mo = trimesh.load(out / "mesh.obj", process=False, force="mesh")
    src = trimesh.load(geo_site.model_dir / "mesh.obj", process=False, force="mesh")
    assert (
        np.linalg.norm(sc.crs_to_site(np.asarray(mo.vertices) + off) - src.vertices, axis=1).max()
        < 0.01
    )
    assert np.allclose(mo.visual.uv, src.visual.uv, atol=1e-5)
    assert (out / "texture.png").read_bytes() == (geo_site.model_dir / "texture.png").read_bytes()
    assert pyproj.CRS.from_wkt((out / "points.prj").read_text()).to_epsg() == 32632
    # the JSON's affine map alone reproduces the exact transform and inverts
    assert np.linalg.norm(t.apply(V) - sc.site_to_crs(V), axis=1).max() <= max(
        t.max_affine_error_m, 1e-4
    )
    assert t.max_affine_error_m < 1e-3
    assert np.abs(t.invert(t.apply(V)) - V).max() < 1e-6
    # unchanged inputs: skipped; --force writes again
    assert run(
        geo_site, out, config=GeorefExportConfig(crs="EPSG:32632"), show_progress=False
    ).skipped


def test_sparse_points_and_default_utm_zone(geo_site, tmp_path):
    import pycolmap

    res = run(
        geo_site,
        tmp_path / "g",
        config=GeorefExportConfig(formats=("laz",), points="sparse"),
        show_progress=False,
    )
    assert res.transform.crs == "EPSG:32632"  # UTM zone 32N holds 10.3° E
    Q, _, _ = read_las(tmp_path / "g" / "points.laz")
    rec = pycolmap.Reconstruction(geo_site.model_dir / "sparse")
    P = np.array([p.xyz for p in rec.points3D.values()])
    sc = SiteCRS(ORIG, parse_crs("EPSG:32632"))
    assert len(Q) == len(P)
    assert np.linalg.norm(sc.crs_to_site(Q) - P, axis=1).max() < 0.01


def _copy(geo_site, tmp_path):
    dst = tmp_path / "s"
    shutil.copytree(geo_site.root, dst)
    return type(geo_site)(dst)


def test_bad_input_writes_nothing(geo_site, tmp_path, monkeypatch):
    out = tmp_path / "out"
    with pytest.raises(UserError, match="--crs"):
        run(geo_site, out, config=GeorefExportConfig(crs="EPSG:999999"), show_progress=False)
    assert not out.exists()
    local = add_geo_model(build_site(tmp_path / "local", monitoring=False), source="markers+local")
    with pytest.raises(UserError, match="not tied to the site's origin"):
        run(local, out, show_progress=False)
    no_origin = build_site(tmp_path / "noorigin", monitoring=False)
    with pytest.raises(UserError, match="no \\[site.origin\\]"):
        run(no_origin, out, show_progress=False)
    Usage = namedtuple("Usage", "total used free")
    monkeypatch.setattr(folders.shutil, "disk_usage", lambda p: Usage(10**6, 10**6 - 1000, 1000))
    with pytest.raises(UserError, match="MB free"):
        run(geo_site, out, show_progress=False)
    monkeypatch.undo()
    assert not out.exists()
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "precious.txt").write_text("x")
    with pytest.raises(UserError, match="not a Fortezza export"):
        run(geo_site, tmp_path / "taken", show_progress=False)
    s = _copy(geo_site, tmp_path)
    (s.model_dir / "mesh.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(UserError, match="no texture coordinates"):
        run(s, out, config=GeorefExportConfig(formats=("obj",)), show_progress=False)
    assert not out.exists()


def test_cli(geo_site, tmp_path, capsys):
    from fortezza.cli import main

    assert main(["export-georef", "--help"]) == 0
    assert main(["export-georef", str(geo_site.root), str(tmp_path / "o"), "--crs", "EPSG:0"]) == 2
    assert "--crs" in capsys.readouterr().err
    assert (
        main(["export-georef", str(geo_site.root), str(tmp_path / "o"), "--formats", "las,ply"])
        == 0
    )
    assert {p.name for p in (tmp_path / "o").iterdir()} >= {
        "points.las",
        "mesh_full.ply",
        "georef.json",
    }
