"""The sparse step on a stretch of the large preset's drone survey (slow: renders
30 photos): more photos than exhaustive matching is used for, so the GPS pairs
carry it; every photo registers in one model and the markers give the true scale."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d  # noqa: F401, I001  (load before pycolmap/cv2, see reconstruct/pipeline.py)
import pytest

from bench.sfm_scaling import _run
from fortezza.io import atomic_write_bytes
from fortezza.site import SiteFolder
from sample_site import geometry as geo
from sample_site.generate import _encoded_photo, build_scene
from sample_site.photo import photo_path
from sample_site.siteconfig import build_config

N = 30


def _subset_site(root: Path) -> Path:
    """A site folder with the large preset's site.toml and its first N survey photos."""
    root.mkdir(parents=True)
    model = build_scene("large", 0, workers=1)
    L = model.layout
    pos = {s.id: geo.surface_point(L, np.array(s.s_m), np.array(s.z_m)) for s in L.sensors}
    site = SiteFolder(root)
    site.save_config(build_config(L, model.cameras, model.poses, pos))
    scene = model.epoch_scene(0)
    for shot in [s for s in model.shots if s.group == "survey"][:N]:
        data, _, _ = _encoded_photo(model, shot, ideal=False, scene=scene)
        atomic_write_bytes(photo_path(site.photos_dir / L.epochs[0].date, shot, ideal=False), data)
    return root


@pytest.mark.slow
def test_a_stretch_of_the_large_survey_registers_with_true_scale(tmp_path: Path) -> None:
    site = _subset_site(tmp_path / "site")
    r = _run("fortezza", site, tmp_path / "work", N, ("large", 0))
    assert r["matching"] == "spatial"
    assert r["registered"] == N and r["models"] == 1
    # The 0.2 m markers across the crack are in this stretch; 0.1 m ones are too small.
    assert {25, 18, 5, 10} & set(r["scale_markers"])
    assert abs(r["scale_error_pct"]) < 0.5
    assert r["camera_rms_m"] < 0.02
