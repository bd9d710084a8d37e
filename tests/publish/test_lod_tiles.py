"""Levels of detail (tree, texture against the known brick image, errors) and the
3D Tiles export (structure, glTF-Validator, placement on the globe); CesiumJS drawing
it: tests/viewer/test_cesium.py."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from fortezza.config import GeodeticOrigin
from fortezza.errors import UserError
from publish import lod
from publish.io import load_lod_index
from publish.tiles import T_ecef_site
from tests.publish.conftest import ORIGIN
from tests.viewer.site_builder import WALL_X_M, WALL_Z_M, brick_texture
from viewer.cesium import NODE_MODULES

MAX_FACES = 600
ORIG = GeodeticOrigin(**ORIGIN)


def _node_tools() -> Path:
    if not (NODE_MODULES / "gltf-validator").is_dir() or shutil.which("node") is None:
        pytest.skip(
            f"npm tools absent ({NODE_MODULES}): `scripts/setup.sh --test` installs "
            "gltf-validator and cesium there (needs node and npm)"
        )
    return NODE_MODULES


@pytest.fixture(scope="module")
def lod_site(geo_site, tmp_path_factory):
    dst = tmp_path_factory.mktemp("lod") / "site"
    shutil.copytree(geo_site.root, dst)
    site = type(geo_site)(dst)
    lod.run(site, config=lod.LodConfig(max_tile_faces=MAX_FACES), show_progress=False)
    return site


def test_tree_covers_the_full_mesh_and_coarsens_upwards(lod_site):
    from reconstruct.export import ply_counts

    index = load_lod_index(lod_site.root / "lod" / "lod.json")
    tiles = index.by_id()
    assert (
        sum(t.faces for t in index.leaves()) == ply_counts(lod_site.model_dir / "mesh_full.ply")[1]
    )
    assert max(t.level for t in index.tiles) >= 2
    for t in index.tiles:
        assert (lod_site.root / "lod" / t.content).stat().st_size == t.content_bytes
        assert t.faces <= MAX_FACES
        if not t.children:
            assert t.geometric_error_m == 0 and t.texel_m == pytest.approx(index.source_texel_m)
            continue
        assert t.geometric_error_m >= t.texel_m > 0
        for c in (tiles[k] for k in t.children):
            assert c.geometric_error_m < t.geometric_error_m
            assert t.texel_m == pytest.approx(2 * c.texel_m, rel=0.01) or t.texel_m > 2 * c.texel_m
            lo, hi = np.asarray(c.box_site_m)
            assert (lo >= np.asarray(t.box_site_m[0]) - 1e-3).all()
            assert (hi <= np.asarray(t.box_site_m[1]) + 1e-3).all()
    assert lod.run(
        lod_site, config=lod.LodConfig(max_tile_faces=MAX_FACES), show_progress=False
    ).skipped


def _front_colours(glb: Path, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """(tile texture colour, truth) at n random points of the wall's front face."""
    m = trimesh.load(glb, force="mesh", process=False)
    V = np.asarray(m.vertices) @ lod.Z_UP_TO_Y_UP  # back to the site frame
    F = np.asarray(m.faces)
    nrm = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    front = np.nonzero(nrm[:, 1] / np.linalg.norm(nrm, axis=1) < -0.99)[0]
    f = rng.choice(front, n)
    b = rng.dirichlet([1, 1, 1], n)
    P = np.einsum("nk,nkd->nd", b, V[F[f]])
    uv = np.einsum("nk,nkd->nd", b, np.asarray(m.visual.uv)[F[f]])
    tex = np.asarray(m.visual.material.baseColorTexture.convert("RGB")).astype(float)
    h, w = tex.shape[:2]
    got = tex[
        np.clip(((1 - uv[:, 1]) * h).astype(int), 0, h - 1),
        np.clip((uv[:, 0] * w).astype(int), 0, w - 1),
    ]
    truth_img = np.asarray(brick_texture()).astype(float)
    H = truth_img.shape[0]
    tu = (P[:, 0] - WALL_X_M[0]) / (WALL_X_M[1] - WALL_X_M[0])
    tv = (P[:, 2] - WALL_Z_M[0]) / (WALL_Z_M[1] - WALL_Z_M[0])
    truth = truth_img[
        np.clip(((1 - tv) * H).astype(int), 0, H - 1), np.clip((tu * H).astype(int), 0, H - 1)
    ]
    return got, truth


def test_leaves_carry_the_full_texture(lod_site):
    """At the leaves the re-sampled texture is the source atlas (the brick image the
    wall was textured with) to a few grey levels; the root's is coarser."""
    rng = np.random.default_rng(1)
    index = load_lod_index(lod_site.root / "lod" / "lod.json")
    errs = []
    for t in index.leaves():
        got, truth = _front_colours(lod_site.root / "lod" / t.content, 300, rng)
        errs.append(np.abs(got - truth).mean(axis=1))
    leaf = float(np.median(np.concatenate(errs)))
    got, truth = _front_colours(lod_site.root / "lod" / index.root.content, 3000, rng)
    root = float(np.median(np.abs(got - truth).mean(axis=1)))
    assert leaf < 8, leaf
    assert root > leaf


def test_mesh_without_uvs_is_refused(geo_site, tmp_path):
    dst = tmp_path / "s"
    shutil.copytree(geo_site.root, dst)
    site = type(geo_site)(dst)
    (site.model_dir / "mesh.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(UserError, match="no texture coordinates"):
        lod.run(site, show_progress=False)
    assert not (site.root / "lod").exists()


@pytest.fixture(scope="module")
def tiles_out(lod_site, tmp_path_factory) -> Path:
    from fortezza.cli import main

    out = tmp_path_factory.mktemp("tiles") / "out"
    assert main(["export-tiles", str(lod_site.root), str(out)]) == 0
    return out


def test_tileset_structure_and_placement(tiles_out, lod_site):
    ts = json.loads((tiles_out / "tileset.json").read_text())
    assert ts["asset"]["version"] == "1.1"
    T = np.asarray(ts["root"]["transform"]).reshape(4, 4).T
    assert np.allclose(T, T_ecef_site(ORIG))
    import pyproj

    to_geo = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
    lon, lat, h = to_geo.transform(*(T @ [0, 0, 0, 1])[:3])
    assert (lat, lon, h) == pytest.approx((ORIG.lat_deg, ORIG.lon_deg, ORIG.alt_m), abs=1e-8)
    # 10 m east of the origin is 10 m from it in ECEF, along the local east
    assert np.linalg.norm(T @ [10, 0, 0, 1] - T @ [0, 0, 0, 1]) == pytest.approx(10)

    def walk(node, parent_err):
        assert node["geometricError"] <= parent_err
        assert (tiles_out / node["content"]["uri"]).is_file()
        box = np.asarray(node["boundingVolume"]["box"])
        assert len(box) == 12 and (np.abs(box[3:].reshape(3, 3)).sum(1) > 0).all()
        return 1 + sum(walk(c, node["geometricError"]) for c in node.get("children", []))

    n = walk(ts["root"], ts["geometricError"])
    assert n == len(list((tiles_out / "tiles").glob("*.glb")))
    gj = json.loads((tiles_out / ts["extras"]["fortezza"]["overlays"]).read_text())
    kinds = [f["properties"]["kind"] for f in gj["features"]]
    cfg = lod_site.load_config()
    assert kinds.count("sensor") == len(cfg.sensors)
    assert kinds.count("crack") == sum(len(c.polyline) >= 2 for c in cfg.cracks)
    assert kinds.count("pair") == len(cfg.pairs)
    for f in gj["features"]:
        pts = np.asarray(f["geometry"]["coordinates"]).reshape(-1, 3)
        assert (
            np.abs(pts[:, 1] - ORIG.lat_deg).max() < 1e-3
            and np.abs(pts[:, 0] - ORIG.lon_deg).max() < 1e-3
        )
        assert f["properties"]["status"] in ("normal", "watch", "alert", "unknown")


def test_gltf_validator_finds_no_error(tiles_out):
    nm = _node_tools()
    script = Path(__file__).resolve().parents[2] / "scripts" / "node" / "validate-gltf.cjs"
    r = subprocess.run(
        ["node", str(script), str(tiles_out / "tiles")],
        capture_output=True,
        text=True,
        env={**os.environ, "NODE_PATH": str(nm)},
        timeout=120,
    )
    reports = [json.loads(line) for line in r.stdout.splitlines()]
    assert r.returncode == 0, r.stdout + r.stderr
    assert len(reports) == len(list((tiles_out / "tiles").glob("*.glb")))
    assert all(x["errors"] == 0 for x in reports)


def test_export_static_with_tiles(lod_site, geo_site, tmp_path):
    from viewer.export import export_static

    out = tmp_path / "public"
    export_static(lod_site, out, tiles=True, cesium_url="https://cdn.example/Cesium/")
    assert "globe.html" in (out / "index.html").read_text()
    page = (out / "globe.html").read_text()
    assert 'src="https://cdn.example/Cesium/Cesium.js"' in page and "tiles/tileset.json" in page
    ts = json.loads((out / "tiles" / "tileset.json").read_text())
    assert ts["asset"]["version"] == "1.1"
    assert not (out / "cesium").exists()
    with pytest.raises(UserError, match="no levels of detail"):
        export_static(geo_site, tmp_path / "p2", tiles=True, cesium_url="x")
    assert not (tmp_path / "p2").exists()


def test_stale_temporaries_of_a_killed_run_are_removed(lod_site, caplog):
    # what `atomic_path` leaves when build-lod is killed (SIGKILL: no finally runs)
    stale = lod_site.root / ".lod.tmp-999999-12345"
    (stale / "tiles").mkdir(parents=True)
    (stale / "tiles" / "r.glb").write_bytes(b"half")
    old = lod_site.root / ".lod.old-999999"
    old.mkdir()
    other = lod_site.root / ".lodge.tmp-1-2"  # not lod/'s: kept
    other.mkdir()
    before = load_lod_index(lod_site.root / "lod" / "lod.json")
    with caplog.at_level("WARNING", logger="fortezza.io"):
        res = lod.run(lod_site, show_progress=False)
    assert res.skipped and res.index == before  # the built tiles are kept
    assert not stale.exists() and not old.exists() and other.is_dir()
    assert sum("left by an interrupted run, removed" in r.getMessage() for r in caplog.records) == 2
