"""A small georeferenced site for the publish tests: the viewer's test wall, placed at
a known WGS84 origin, with every model file reconstruct writes (full mesh with vertex
colours, textured OBJ + atlas, web GLB, a COLMAP sparse model, transform.json)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fortezza.site import SiteFolder
from reconstruct.export import write_obj, write_ply
from tests.viewer.site_builder import build_site, wall_mesh

ORIGIN = {"lat_deg": 43.55257, "lon_deg": 10.30345, "alt_m": 2.0}
"""Livorno's Fortezza Vecchia, UTM zone 32N."""


def add_geo_model(site: SiteFolder, *, source: str = "markers+survey") -> SiteFolder:
    """Add `[site.origin]` and the model files to a site made by `build_site`."""
    with open(site.config_path, "a", encoding="utf-8") as f:
        f.write("\n[site.origin]\n" + "".join(f"{k} = {v}\n" for k, v in ORIGIN.items()))
    m = wall_mesh(subdivisions=4)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    rng = np.random.default_rng(0)
    C = rng.integers(0, 256, (len(V), 3)).astype(np.uint8)
    write_ply(site.model_dir / "mesh_full.ply", V, F, C)
    write_obj(site.model_dir / "mesh.obj", V, np.asarray(m.visual.uv), F)
    m.visual.material.image.save(site.model_dir / "texture.png")
    (site.model_dir / "transform.json").write_text(
        json.dumps({"T": "site_from_sfm", "scale": 1.0, "source": source}), "utf-8"
    )
    _write_sparse(site.model_dir / "sparse", V[::7], C[::7])
    return site


def _write_sparse(path: Path, P: np.ndarray, C: np.ndarray) -> None:
    import pycolmap

    rec = pycolmap.Reconstruction()
    for p, c in zip(P, C, strict=True):
        rec.add_point3D(p, pycolmap.Track(), c)
    path.mkdir(parents=True, exist_ok=True)
    rec.write(path)


@pytest.fixture(scope="session")
def geo_site(tmp_path_factory: pytest.TempPathFactory) -> SiteFolder:
    return add_geo_model(build_site(tmp_path_factory.mktemp("publish") / "site", monitoring=True))
