"""The CUDA PatchMatch path is detected, not required."""

from __future__ import annotations

import pycolmap
import pytest

from reconstruct import patchmatch


def test_detection_matches_pycolmap():
    assert patchmatch.cuda_available() == bool(pycolmap.has_cuda)


@pytest.mark.gpu
@pytest.mark.skipif(not pycolmap.has_cuda, reason="pycolmap built without CUDA")
def test_patch_match_on_sceaux(sceaux_site_small, tmp_path):
    site, _ = sceaux_site_small
    from reconstruct.dense import DenseConfig

    rec = pycolmap.Reconstruction(site.model_dir / "sparse")
    d = patchmatch.run_patch_match(rec, site.model_dir / "work" / "images", tmp_path, DenseConfig())
    assert len(d.faces) > 10_000
