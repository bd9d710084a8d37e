"""Writing and reading the model files: PLY meshes, GLB, OBJ + MTL + texture.png.

Frames: site frame, metres, z up, for every file. glTF's convention is y up;
the GLB is written in the site frame all the same (z up) so that it overlays
the marker maps and sparse model without a conversion; viewers rotate it.
"""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path

import numpy as np
from PIL import Image

from fortezza.errors import UserError
from fortezza.io import atomic_path, atomic_write_bytes, atomic_write_text


def write_ply(
    path: Path,
    V: np.ndarray,
    F: np.ndarray,
    C: np.ndarray | None = None,
    *,
    comment: str = "",
    frame: str = "site frame, metres",
) -> None:
    """Binary little-endian PLY (float32 coordinates in `frame`, named in the header)
    with optional uint8 vertex colours, atomically; each line of `comment` becomes a
    header comment."""
    V = np.asarray(V, np.float32)
    F = np.asarray(F, np.int32)
    head = ["ply", "format binary_little_endian 1.0", f"comment Fortezza, {frame}"]
    head += [f"comment {line}" for line in comment.splitlines()]
    head += [f"element vertex {len(V)}", "property float x", "property float y", "property float z"]
    vdt = [("p", "<f4", 3)]
    if C is not None:
        head += ["property uchar red", "property uchar green", "property uchar blue"]
        vdt.append(("c", "u1", 3))
    head += [f"element face {len(F)}", "property list uchar int vertex_indices", "end_header"]
    vert = np.empty(len(V), dtype=vdt)
    vert["p"] = V
    if C is not None:
        vert["c"] = np.asarray(C, np.uint8)[:, :3]
    face = np.empty(len(F), dtype=[("n", "u1"), ("i", "<i4", 3)])
    face["n"] = 3
    face["i"] = F
    data = ("\n".join(head) + "\n").encode() + vert.tobytes() + face.tobytes()
    atomic_write_bytes(path, data)


def ply_counts(path: Path) -> tuple[int, int]:
    """(vertices, faces) from a PLY header."""
    nv = nf = 0
    with open(path, "rb") as f:
        for raw in f:
            line = raw.decode("ascii", "replace").strip()
            if line.startswith("element vertex"):
                nv = int(line.split()[-1])
            elif line.startswith("element face"):
                nf = int(line.split()[-1])
            elif line == "end_header":
                break
    return nv, nf


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V, F, C) of a triangle PLY (any layout trimesh reads); C grey when absent."""
    import trimesh

    m = trimesh.load(path, process=False, force="mesh")
    if not isinstance(m, trimesh.Trimesh):
        raise UserError(f"{path}: not a triangle mesh")
    V = np.asarray(m.vertices, np.float64)
    F = np.asarray(m.faces, np.int64)
    vc = getattr(m.visual, "vertex_colors", None)
    C = (
        np.asarray(vc)[:, :3].astype(np.uint8)
        if vc is not None and len(vc) == len(V)
        else np.full((len(V), 3), 180, np.uint8)
    )
    return V, F, C


WEB_TEXTURE_PX = 2048
"""Largest side of mesh.glb's texture. A browser without a GPU (software WebGL) takes
~1 s longer to show its first frame with the full 4k atlas (docs/bench/viewer.md);
the full atlas stays, lossless, in texture.png beside mesh.obj."""
WEB_JPEG_QUALITY = 90


def web_texture_jpeg(atlas: np.ndarray, *, max_px: int = WEB_TEXTURE_PX) -> bytes:
    """The atlas as mesh.glb carries it: JPEG, at most `max_px` on its longer side.
    UVs are relative, so a uniformly scaled atlas keeps them."""
    im = Image.fromarray(atlas).convert("RGB")
    k = max_px / max(im.size)
    if k < 1:
        im = im.resize(
            (max(1, round(im.width * k)), max(1, round(im.height * k))), Image.Resampling.LANCZOS
        )
    buf = io.BytesIO()
    im.save(buf, format="JPEG", quality=WEB_JPEG_QUALITY)
    return buf.getvalue()


def glb_replace_image(glb: bytes, image: bytes, mime_type: str) -> bytes:
    """A GLB with its (only) embedded image replaced by `image`.

    trimesh writes textures as PNG (or re-encodes JPEG at quality 75); this swaps in
    our own encoding and rebuilds the binary chunk's buffer views around it.
    """
    magic, version, _ = struct.unpack_from("<4sII", glb, 0)
    json_len, json_type = struct.unpack_from("<I4s", glb, 12)
    if magic != b"glTF" or version != 2 or json_type != b"JSON":
        raise ValueError("not a glTF 2.0 binary")
    tree = json.loads(glb[20 : 20 + json_len])
    bin_at = 20 + json_len
    bin_len, _ = struct.unpack_from("<I4s", glb, bin_at)
    blob = glb[bin_at + 8 : bin_at + 8 + bin_len]
    images = {im["bufferView"]: im for im in tree.get("images", []) if "bufferView" in im}
    if len(images) != 1:
        raise ValueError(f"expected one embedded image, found {len(images)}")
    out = bytearray()
    for k, view in enumerate(tree["bufferViews"]):
        start = view.get("byteOffset", 0)
        data = blob[start : start + view["byteLength"]]
        if k in images:
            data = image
            images[k]["mimeType"] = mime_type
        out += b"\0" * (-len(out) % 4)
        view["byteOffset"], view["byteLength"] = len(out), len(data)
        out += data
    out += b"\0" * (-len(out) % 4)
    tree["buffers"][0]["byteLength"] = len(out)
    js = json.dumps(tree, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(out)
    return (
        struct.pack("<4sII", b"glTF", 2, total)
        + struct.pack("<I4s", len(js), b"JSON")
        + js
        + struct.pack("<I4s", len(out), b"BIN\0")
        + bytes(out)
    )


def write_textured(model_dir: Path, tm) -> None:
    """mesh.glb (web: JPEG texture ≤ WEB_TEXTURE_PX), mesh.obj + mesh.mtl +
    texture.png (the full atlas, lossless) from a `TexturedMesh`."""
    png = io.BytesIO()
    Image.fromarray(tm.atlas).save(png, format="PNG", compress_level=3)
    atomic_write_bytes(model_dir / "texture.png", png.getvalue())
    write_web_glb(model_dir / "mesh.glb", tm.vertices, tm.faces, tm.uv, tm.atlas)
    write_obj(model_dir / "mesh.obj", tm.vertices, tm.uv, tm.faces)


def write_web_glb(
    path: Path,
    V: np.ndarray,
    F: np.ndarray,
    UV: np.ndarray | None,
    atlas: np.ndarray | None,
    C: np.ndarray | None = None,
) -> None:
    """mesh.glb: the mesh in the site frame as is (z up), one PBR material with `atlas`
    as a JPEG of at most WEB_TEXTURE_PX (UV: OBJ convention), atomically; without UV
    and atlas, untextured with the vertex colours `C` ((N, 3) uint8)."""
    import trimesh

    if UV is None or atlas is None:
        mesh = trimesh.Trimesh(vertices=V, faces=F, vertex_colors=C, process=False)
        with atomic_path(path) as tmp:
            plain = mesh.export(file_type="glb")
            assert isinstance(plain, bytes)  # trimesh types export() for every format
            tmp.write_bytes(plain)
        return
    with atomic_path(path) as tmp:
        glb = textured_glb(V, F, UV, atlas, web_texture_jpeg(atlas), material="fortezza_texture")
        tmp.write_bytes(glb)


def textured_glb(
    V: np.ndarray,
    F: np.ndarray,
    UV: np.ndarray,
    texture: np.ndarray,
    jpeg: bytes,
    *,
    material: str,
) -> bytes:
    """A glTF binary of one mesh (vertices `V` as given: the caller picks the axes)
    with one PBR material named `material`, double-sided, not metallic, whose base
    colour is `jpeg` (`texture`, (H, W, 3|4) uint8, encoded at any size: UVs are
    relative; UV: OBJ convention). mesh.glb and the level-of-detail tiles are this."""
    import trimesh

    mat = trimesh.visual.material.PBRMaterial(
        name=material,
        baseColorTexture=Image.fromarray(texture[:1, :1]),  # replaced by `jpeg` below
        metallicFactor=0.0,
        roughnessFactor=1.0,
        doubleSided=True,
    )
    mesh = trimesh.Trimesh(
        vertices=V,
        faces=F,
        visual=trimesh.visual.TextureVisuals(uv=UV, material=mat),
        process=False,
    )
    glb = mesh.export(file_type="glb")
    assert isinstance(glb, bytes)  # trimesh types export() for every format
    return glb_replace_image(glb, jpeg, "image/jpeg")


def write_obj(
    path: Path,
    V: np.ndarray,
    UV: np.ndarray,
    F: np.ndarray,
    *,
    header: str = "Fortezza textured mesh, site frame, metres",
    texture: str = "texture.png",
) -> None:
    """`path` (OBJ: `v`, `vt`, `f v/vt`, 10 µm) and its `.mtl` beside it, naming
    `texture` (relative to the OBJ), atomically. `header` lines become comments."""
    mtl = path.with_suffix(".mtl")
    buf = io.StringIO()
    for line in header.splitlines():
        buf.write(f"# {line}\n")
    buf.write(f"mtllib {mtl.name}\nusemtl texture\n")
    np.savetxt(buf, np.asarray(V, np.float64), fmt="v %.5f %.5f %.5f")
    np.savetxt(buf, UV, fmt="vt %.6f %.6f")
    np.savetxt(buf, np.repeat(np.asarray(F) + 1, 2, axis=1), fmt="f %d/%d %d/%d %d/%d")
    atomic_write_text(
        mtl, f"newmtl texture\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {texture}\n"
    )
    atomic_write_text(path, buf.getvalue())
