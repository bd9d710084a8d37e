"""The model files as written: mesh.glb carries a web-sized JPEG of the atlas, mesh.obj
and texture.png the full atlas, and every viewer-facing file loads back the same."""

from __future__ import annotations

import io
import json
import struct
from types import SimpleNamespace

import numpy as np
import trimesh
from PIL import Image

from reconstruct import export


def _textured_square(atlas_px: tuple[int, int]) -> SimpleNamespace:
    """Two triangles spanning a 2 m square, mapped on a striped atlas (h, w)."""
    h, w = atlas_px
    atlas = np.zeros((h, w, 3), np.uint8)
    atlas[:, : w // 2] = (200, 60, 40)  # left half red, right half blue-grey
    atlas[:, w // 2 :] = (60, 90, 160)
    V = np.array([[0, 0, 0], [2, 0, 0], [2, 0, 2], [0, 0, 2]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    return SimpleNamespace(vertices=V, faces=F, uv=uv, atlas=atlas)


def test_glb_carries_a_web_sized_jpeg_and_the_obj_the_full_atlas(tmp_path):
    tm = _textured_square((3000, 4000))
    export.write_textured(tmp_path, tm)
    glb = trimesh.load(tmp_path / "mesh.glb", force="mesh")
    np.testing.assert_allclose(glb.vertices, tm.vertices, atol=1e-6)
    np.testing.assert_allclose(glb.visual.uv, tm.uv, atol=1e-6)
    tex = glb.visual.material.baseColorTexture
    assert tex.size == (export.WEB_TEXTURE_PX, 1536)
    raw = (tmp_path / "mesh.glb").read_bytes()
    tree = json.loads(raw[20 : 20 + struct.unpack_from("<I", raw, 12)[0]])
    assert [im["mimeType"] for im in tree["images"]] == ["image/jpeg"]
    rgb = np.asarray(tex.convert("RGB"), float)
    assert np.abs(rgb[:, :900] - (200, 60, 40)).max() < 12  # the stripes survive
    assert np.abs(rgb[:, 1150:] - (60, 90, 160)).max() < 12
    full = Image.open(tmp_path / "texture.png")
    assert full.size == (4000, 3000) and np.array_equal(np.asarray(full), tm.atlas)
    assert "texture.png" in (tmp_path / "mesh.mtl").read_text()


def test_small_atlas_is_not_upscaled_and_bad_glb_is_refused():
    small = export.web_texture_jpeg(np.full((256, 512, 3), 128, np.uint8))
    assert Image.open(io.BytesIO(small)).size == (512, 256)
    try:
        export.glb_replace_image(b"not a glb at all....", small, "image/jpeg")
    except ValueError as e:
        assert "glTF" in str(e)
    else:
        raise AssertionError("a non-GLB was accepted")
