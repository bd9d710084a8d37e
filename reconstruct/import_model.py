"""`fortezza import-model SITE`: a model made elsewhere, put in the site frame, as model/.

Inputs (either or both):

- a **COLMAP sparse model** (`cameras`, `images`, `points3D`, text or binary: anything
  `pycolmap.Reconstruction` reads), its image names those of `photos/<reference epoch>/`;
- a **mesh** (OBJ, PLY, GLB; textured through UVs and an image, or not) in the same
  frame as the sparse model, or in a frame the GCPs tie to the site.

The similarity ``T_site_input`` (x_site = scale · R · x_input + t) comes from, in this
order: `--transform` (a JSON similarity), `--gcps` (points known in both frames, or the
cameras' centres in the input frame, matched to the site's own `model/sparse`), or the
**markers** detected in the photos the sparse model registers (`reconstruct.scale`, as
`fortezza reconstruct`'s scale step; surveyed corners or GPS fix the frame). A model
whose frame none of these fixes is refused: its units and axes are unknown.

Writes, all at once (`model/` is built beside the old one and swapped in), through the
files' owners: `model/sparse/` (site frame, full-resolution cameras), `transform.json`,
`mesh_full.ply` (vertex colours: the mesh's own, else its texture's), `mesh.glb`
(decimated to the web budget, its texture re-sampled from the full one), `mesh.obj` +
`mesh.mtl` + `texture.png` (the textured mesh as imported), `import.json` (what was
imported, the similarity and its residuals); and `reports/import-model.json`.
`fortezza reconstruct` then keeps the imported model (it skips) unless `--force`.
"""

from __future__ import annotations

# isort: off
import open3d  # noqa: F401  (first: loaded after pycolmap + cv2 it corrupts the heap)

# isort: on
import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pycolmap

from fortezza.errors import UserError
from fortezza.formats import read_json_object, read_versioned_json
from fortezza.geodesy import wgs84_to_site
from fortezza.io import atomic_path, atomic_write_json, fingerprint
from fortezza.site import SiteFolder, writes_site
from reconstruct import export
from reconstruct.images import PhotoInfo, _gps
from reconstruct.io import ReconstructReport, load_scale_info
from reconstruct.mesh import MeshConfig, decimate
from reconstruct.resample import SourceTexture, bake
from reconstruct.scale import ScaleConfig, SiteTransform, estimate_transform, umeyama

logger = logging.getLogger(__name__)

IMPORT_JSON = "import.json"
FORMAT_VERSION = 1
CACHE_KEY = "reconstruct/import"
"""The step cache entry `fortezza reconstruct` checks to keep an imported model."""
MODEL_FILES = ("mesh_full.ply", "mesh.glb", "transform.json", IMPORT_JSON)
"""Files every import writes (with `sparse/` and `mesh.obj` + `texture.png` when it
has them): `reconstruct` keeps the import while these are as the import left them."""
GCPS_WGS84 = "gcps+wgs84"
"""`transform.json`'s source for a model placed by control points given in WGS84: the
site frame is then East-North-Up at the site's origin (georeferenced)."""
GLB_Y_UP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
"""(x, y, z)_z-up = this @ (x, y, z)_glTF: glTF is Y up, the site frame Z up."""


@dataclass(frozen=True, kw_only=True)
class ImportConfig:
    """What to import and how to place it."""

    sparse: Path | None = None
    """A COLMAP model folder (text or binary)."""
    mesh: Path | None = None
    """A mesh file: .obj (with its .mtl and image), .ply, .glb/.gltf."""
    transform: Path | None = None
    """A JSON similarity `{"scale", "R" (3×3), "t" (3)}`: x_site = scale · R · x + t."""
    gcps: Path | None = None
    """A JSON of ground control points: `{"points": [{"input": [x, y, z], "site": [x, y,
    z]}, ...]}` (or `"wgs84": [lat°, lon°, ellipsoidal alt m]` instead of `"site"`,
    through the site's geodetic origin) and/or `{"camera_centres": {"<photo name>": [x, y, z], ...}}` (input
    frame; matched to the cameras of the site's `model/sparse`)."""
    glb_up: Literal["y", "z"] = "y"
    """Up axis of a GLB's coordinates: glTF's Y (other software) or Z (Fortezza's own
    mesh.glb, written in the site frame)."""
    web_faces: int = field(default_factory=lambda: MeshConfig().web_faces)
    """Face budget of mesh.glb."""
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    """Marker fitting, when the markers place the model."""
    max_texture_px: int = 4096
    """Largest side of mesh.glb's re-sampled atlas (before the web JPEG's own cap)."""
    refine: bool = False
    """After the placement, refine it by ICP (a similarity) of the mesh onto the site's
    own `model/mesh_full.ply`, within 3× the GCP residual median (or 3 % of the mesh's
    size without GCPs): for a mesh placed by camera centres that two SfM solutions
    put slightly apart."""
    refine_points: int = 30_000
    """Points sampled on each surface for the ICP."""
    texture: bool = False
    """Texture an untextured mesh from the site's photos (the reference epoch's), seen
    through the imported COLMAP model's cameras, else the site's own `model/sparse`:
    `reconstruct`'s own view selection and atlas baking (`reconstruct.texture`)."""


@dataclass(frozen=True, kw_only=True)
class ImportInfo:
    """`model/import.json`: what was imported and how it was placed."""

    sparse: str | None
    """The COLMAP model imported (path as given), or None."""
    mesh: str | None
    frame: Literal["transform", "gcps", "markers"]
    """What placed it: the given similarity, the GCPs, or the markers in the photos."""
    scale: float
    R: list[list[float]]
    t: list[float]
    """x_site = scale · R · x_input + t."""
    source: str
    """`model/transform.json`'s source: the markers' (`markers+survey`, ...), the site's
    own model's for camera-centre GCPs, `gcps` or `given`."""
    gcp_residuals_m: list[float]
    """Distance of each GCP from its fitted place, site frame (empty without GCPs)."""
    textured: bool
    """Whether the mesh came with texture coordinates and an image."""
    faces_full: int
    faces_web: int
    warnings: list[str]
    refine_median_m: tuple[float, float] | None = None
    """Median distance of the mesh's vertices to the site's mesh before and after the
    ICP refinement (None: not refined)."""
    textured_from_photos: float | None = None
    """With `--texture`: the share of the surface some photo saw (None: not textured
    from the photos)."""
    format_version: int = FORMAT_VERSION


def write_import_info(path: Path, info: ImportInfo) -> None:
    atomic_write_json(path, info)


def load_import_info(path: Path) -> ImportInfo:
    """Raises FileNotFoundError, or `FormatError` for a file of another format."""
    data = read_versioned_json(
        path,
        version=FORMAT_VERSION,
        what="record of an imported model",
        remedy="fortezza import-model SITE ... again, or fortezza reconstruct SITE --force",
    )
    try:
        return ImportInfo(**data)
    except TypeError as e:
        raise UserError(f"{path}: not a record of an imported model ({e})") from None


@dataclass(frozen=True, kw_only=True)
class ImportResult:
    report: Path
    """reports/import-model.json."""
    info: ImportInfo
    model_dir: Path


def imported_fingerprint(model_dir: Path) -> str:
    """Of the files an import left in `model_dir` (what `reconstruct` checks to keep it)."""
    files = [model_dir / n for n in MODEL_FILES]
    files += [p for n in ("mesh.obj", "texture.png") if (p := model_dir / n).is_file()]
    files += sorted((model_dir / "sparse").glob("*")) if (model_dir / "sparse").is_dir() else []
    return fingerprint(files=[f for f in files if f.is_file()], options={"import": 1})


# --- reading the inputs -----------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class _Mesh:
    V: np.ndarray
    """(N, 3) input frame."""
    F: np.ndarray
    C: np.ndarray
    """(N, 3) uint8 vertex colours."""
    uv: np.ndarray | None
    """(N, 2) OBJ convention, or None (untextured)."""
    atlas: np.ndarray | None


def _read_mesh(path: Path, glb_up: str, warnings: list[str]) -> _Mesh:
    import trimesh

    if not path.is_file():
        raise UserError(f"{path}: no such mesh file")
    kind = path.suffix.lower().lstrip(".")
    if kind not in ("obj", "ply", "glb", "gltf"):
        raise UserError(f"{path}: unknown mesh format .{kind} (OBJ, PLY, GLB or glTF)")
    try:
        m = trimesh.load(path, process=False, force="mesh")
    except Exception as e:  # trimesh raises many types on malformed files
        raise UserError(f"{path}: cannot be read as a mesh ({type(e).__name__}: {e})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise UserError(f"{path}: holds no triangles")
    V = np.asarray(m.vertices, np.float64)
    if kind in ("glb", "gltf") and glb_up == "y":
        V = V @ GLB_Y_UP.T
    F = np.asarray(m.faces, np.int64)
    uv = getattr(m.visual, "uv", None)
    mat = getattr(m.visual, "material", None)
    image = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
    atlas = None
    if uv is not None and len(uv) == len(V) and image is not None:
        atlas = np.asarray(image.convert("RGB"))
        uv = np.asarray(uv, np.float64)
    else:
        why = "no texture coordinates" if uv is None or len(uv) != len(V) else "no texture image"
        w = (
            f"{path}: {why}: imported untextured (vertex colours, else grey); the levels "
            "of detail and the textured exports need a textured mesh"
        )
        logger.warning(w)
        warnings.append(w)
        uv = None
    vc = getattr(m.visual, "vertex_colors", None)
    if atlas is None and vc is not None and len(vc) == len(V):
        C = np.asarray(vc)[:, :3].astype(np.uint8)
    elif atlas is not None and uv is not None:
        C = SourceTexture(V, F, uv, atlas).colours(V)
    else:
        C = np.full((len(V), 3), 180, np.uint8)
    return _Mesh(V=V, F=F, C=C, uv=uv, atlas=atlas)


def _read_sparse(path: Path) -> pycolmap.Reconstruction:
    if not path.is_dir():
        raise UserError(f"{path}: not a folder (a COLMAP model: cameras, images, points3D)")
    names = {p.name for p in path.iterdir()}
    if not ({"images.bin", "cameras.bin"} <= names or {"images.txt", "cameras.txt"} <= names):
        raise UserError(
            f"{path}: no COLMAP model there (cameras.bin/images.bin or cameras.txt/images.txt)"
        )
    try:
        rec = pycolmap.Reconstruction(path)
    except Exception as e:  # pycolmap raises RuntimeError/ValueError on bad files
        raise UserError(f"{path}: cannot be read as a COLMAP model ({e})") from None
    if rec.num_reg_images() == 0:
        raise UserError(f"{path}: the COLMAP model registers no image")
    return rec


def _photo_infos(rec: pycolmap.Reconstruction, photo_dir: Path) -> tuple[PhotoInfo, ...]:
    """The photos the model registers, found under `photo_dir` by their COLMAP names
    (GPS from EXIF for the frame); cameras (and 2D points) rescaled to the photos' size.
    Raises when a registered image is not among the photos."""
    from PIL import Image

    infos, missing = [], []
    sizes: dict[int, tuple[int, int]] = {}
    for i in sorted(rec.reg_image_ids()):
        img = rec.image(i)
        p = photo_dir / img.name
        if not p.is_file():
            missing.append(img.name)
            continue
        with Image.open(p) as im:
            exif = im.getexif()
            w, h = im.size
            if exif.get(0x0112, 1) in (5, 6, 7, 8):  # EXIF orientation: rotated 90°
                w, h = h, w
        infos.append(
            PhotoInfo(
                name=img.name,
                width=w,
                height=h,
                make_model="",
                focal_mm=None,
                focal_35mm=None,
                focal_px_exif=None,
                gps=_gps(exif),
                scale=1.0,
            )  # fmt: skip
        )
        sizes.setdefault(img.camera_id, (w, h))
    if missing:
        raise UserError(
            f"{len(missing)} image(s) of the COLMAP model are not in {photo_dir} "
            f"({', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}): the model's "
            "image names must be those of the reference epoch's photos"
        )
    for cam_id, (w, h) in sizes.items():
        cam = rec.cameras[cam_id]
        if (cam.width, cam.height) == (w, h):
            continue
        if abs(cam.width / cam.height - w / h) > 0.01 * w / h:
            raise UserError(
                f"camera {cam_id} of the COLMAP model is {cam.width}×{cam.height} px, its "
                f"photos {w}×{h}: not the same images"
            )
        sx, sy = w / cam.width, h / cam.height
        logger.info("camera %d: rescaled from %d×%d to the photos' %d×%d px", cam_id,
                    cam.width, cam.height, w, h)  # fmt: skip
        cam.rescale(w, h)
        rec.cameras[cam_id] = cam
        for img in rec.images.values():
            if img.camera_id == cam_id:
                for pt in img.points2D:
                    pt.xy = pt.xy * [sx, sy]
    return tuple(infos)


def _camera_centres(rec: pycolmap.Reconstruction) -> dict[str, np.ndarray]:
    return {
        rec.image(i).name: np.asarray(rec.image(i).projection_center()) for i in rec.reg_image_ids()
    }


def _read_transform(path: Path) -> SiteTransform:
    data = read_json_object(path, what="similarity {scale, R, t}")
    try:
        s = float(data["scale"])
        R = np.array(data["R"], float).reshape(3, 3)
        t = np.array(data["t"], float).reshape(3)
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{path}: expected {{'scale', 'R' (3×3), 't' (3)}} ({e})") from None
    if s <= 0 or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise UserError(f"{path}: scale must be > 0 and R a rotation")
    return SiteTransform(scale=s, R=R, t=t, source="given", scale_error_pct=None)


def _gcp_pairs(path: Path, site: SiteFolder) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """(input (N, 3), site (N, 3), whether any pair came from the site's cameras,
    whether any came from WGS84 through the site's origin)."""
    data = read_json_object(path, what="ground control points")
    src, dst = [], []
    origin = None
    try:
        for p in data.get("points", []):
            src.append(np.array(p["input"], float).reshape(3))
            if "site" in p:
                dst.append(np.array(p["site"], float).reshape(3))
                continue
            lat, lon, alt = (float(v) for v in np.array(p["wgs84"], float).reshape(3))
            if origin is None:
                origin = site.load_config().site.origin
                if origin is None:
                    raise UserError(
                        f"{path}: control points in WGS84 need the site's geodetic origin: "
                        f"add [site.origin] (lat_deg, lon_deg, alt_m) to {site.root}/site.toml"
                    )
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise UserError(f"{path}: wgs84 {[lat, lon, alt]}: not [lat°, lon°, alt m]")
            dst.append(wgs84_to_site(origin, lat, lon, alt))
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(
            f"{path}: points: expected [{{'input': [x,y,z], 'site': [x,y,z]}}] or "
            f"[{{'input': [x,y,z], 'wgs84': [lat°, lon°, ellipsoidal alt m]}}] ({e})"
        ) from None
    centres = data.get("camera_centres") or {}
    from_cameras = False
    if centres:
        sparse = site.model_dir / "sparse"
        if not (sparse / "images.bin").is_file():
            raise UserError(
                f"{path}: camera_centres are matched to the cameras of {sparse}, which does "
                f"not exist: run `fortezza reconstruct {site.root}` first, or give points"
            )
        known = _camera_centres(pycolmap.Reconstruction(sparse))
        common = sorted(n for n in centres if n in known)
        if not common:
            raise UserError(f"{path}: none of its camera_centres names a photo of {sparse}")
        for n in common:
            src.append(np.array(centres[n], float).reshape(3))
            dst.append(known[n])
        from_cameras = True
    if len(src) < 3:
        raise UserError(f"{path}: {len(src)} control point(s); a similarity needs 3 or more")
    S, D = np.array(src), np.array(dst)
    if np.linalg.matrix_rank(S - S.mean(0), tol=1e-9 * max(np.ptp(S), 1e-12)) < 2:
        raise UserError(f"{path}: the control points are on a line: they fix no rotation")
    return S, D, from_cameras, origin is not None


# --- the step ---------------------------------------------------------------------


def _web_mesh(
    mesh: _Mesh, V: np.ndarray, cfg: ImportConfig, warnings: list[str]
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray]:
    """(V, F, UV, atlas, C) of mesh.glb: the mesh itself within the budget, else
    decimated (its texture re-sampled from the full one)."""
    if len(mesh.F) <= cfg.web_faces:
        return V, mesh.F, mesh.uv, mesh.atlas, mesh.C
    Vw, Fw, Cw = decimate(V, mesh.F, mesh.C, cfg.web_faces)
    if mesh.uv is None or mesh.atlas is None:
        return Vw, Fw, None, None, Cw
    src = SourceTexture(V, mesh.F, mesh.uv, mesh.atlas)
    Vt, Ft, UV, img, texel = bake(
        Vw, Fw, src, src.texel_m, max_texture_px=cfg.max_texture_px, padding_px=2
    )
    if texel > src.texel_m * 1.001:
        w = (
            f"web mesh: texture capped at {cfg.max_texture_px} px, texel "
            f"{texel * 1000:.2f} mm instead of {src.texel_m * 1000:.2f} mm"
        )
        logger.warning(w)
        warnings.append(w)
    return Vt, Ft, UV, img, src.colours(Vt)


def _place(
    site: SiteFolder,
    cfg: ImportConfig,
    rec: pycolmap.Reconstruction | None,
    photos: tuple[PhotoInfo, ...],
    show_progress: bool,
) -> tuple[SiteTransform, Literal["transform", "gcps", "markers"], list[float]]:
    if cfg.transform is not None:
        return _read_transform(cfg.transform), "transform", []
    if cfg.gcps is not None:
        S, D, from_cameras, geodetic = _gcp_pairs(cfg.gcps, site)
        s, R, t = umeyama(S, D)
        resid = np.linalg.norm(s * S @ R.T + t - D, axis=1)
        source = GCPS_WGS84 if geodetic and not from_cameras else "gcps"
        # the site's own frame, whatever fixed it
        if from_cameras and (site.model_dir / "transform.json").is_file():
            source = load_scale_info(site).source
        logger.info(
            "GCP fit over %d points: residual median %.4g, max %.4g (site units)",
            len(resid), float(np.median(resid)), float(resid.max()),
        )  # fmt: skip
        return (
            SiteTransform(scale=s, R=R, t=t, source=source, scale_error_pct=None),
            "gcps",
            [float(r) for r in resid],
        )
    if rec is None:
        raise UserError(
            "a mesh alone carries no frame: give --sparse (the COLMAP model of its photos, "
            "placed by the markers), --gcps or --transform"
        )
    site_cfg = site.load_config()
    photo_dir = site.photos_dir / site.reference_epoch(site_cfg)
    T = estimate_transform(rec, photo_dir, photos, site_cfg, cfg.scale, show_progress=show_progress)
    if T.source == "local":
        raise UserError(
            "the imported model's frame is unknown: no declared marker was seen in 2+ of "
            f"its photos ({', '.join(T.notes) or 'no markers'}) and the photos carry no "
            "GPS; give --gcps (control points or camera centres) or --transform"
        )
    return T, "markers", []


def _refine(
    site: SiteFolder, mesh: _Mesh, T: SiteTransform, resid: list[float], n: int
) -> tuple[SiteTransform, tuple[float, float]]:
    """`T` refined by a scaled point-to-point ICP of the placed mesh onto the site's
    `model/mesh_full.ply`; and the vertices' median distance to it before and after."""
    import open3d as o3d

    ref = site.model_dir / "mesh_full.ply"
    if not ref.is_file():
        raise UserError(f"{ref}: no mesh of the site to refine the placement on")
    V0, F0, _ = export.read_ply(ref)
    V1 = T.apply(mesh.V)

    def cloud(V: np.ndarray, F: np.ndarray) -> o3d.geometry.PointCloud:
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F))
        return m.sample_points_uniformly(n)

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(V0, dtype=np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(F0, dtype=np.uint32)),
    )

    def median_m(V: np.ndarray) -> float:
        sub = np.ascontiguousarray(V[:: max(1, len(V) // n)], dtype=np.float32)
        return float(np.median(scene.compute_distance(o3d.core.Tensor.from_numpy(sub)).numpy()))

    radius = 3 * float(np.median(resid)) if resid else 0.03 * float(np.ptp(V1, axis=0).max())
    reg = o3d.pipelines.registration
    r = reg.registration_icp(
        cloud(V1, mesh.F), cloud(V0, F0), radius, np.eye(4),
        reg.TransformationEstimationPointToPoint(with_scaling=True),
        reg.ICPConvergenceCriteria(max_iteration=50),
    )  # fmt: skip
    M = np.asarray(r.transformation)
    s = float(np.cbrt(np.linalg.det(M[:3, :3])))
    R = M[:3, :3] / s
    T2 = SiteTransform(
        scale=s * T.scale, R=R @ T.R, t=s * R @ T.t + M[:3, 3], source=T.source,
        scale_error_pct=T.scale_error_pct, markers=T.markers,
        notes=(*T.notes, f"refined by ICP on {ref.name} (fitness {r.fitness:.2f})"),
    )  # fmt: skip
    before, after = median_m(V1), median_m(T2.apply(mesh.V))
    logger.info("ICP on %s: vertices' median distance %.4g → %.4g", ref.name, before, after)
    if after > before:
        logger.warning("ICP made the placement worse (%.4g → %.4g): kept the first", before, after)
        return T, (before, before)
    return T2, (before, after)


def _texture_from_photos(
    site: SiteFolder,
    mesh: _Mesh,
    T: SiteTransform,
    rec: pycolmap.Reconstruction | None,
    warnings: list[str],
    cfg: ImportConfig,
    show_progress: bool,
) -> tuple[_Mesh, float | None]:
    """`mesh` textured from the reference epoch's photos through `rec` (already in the
    site frame) or the site's own `model/sparse`; and the share of its surface seen.
    A mesh that has a texture keeps it (with a warning)."""
    from reconstruct.texture import TextureConfig, bake_texture, load_views

    if mesh.uv is not None:
        w = "--texture: the mesh has its own texture: kept (not re-textured from the photos)"
        logger.warning(w)
        warnings.append(w)
        return mesh, None
    if rec is None:
        sparse = site.model_dir / "sparse"
        if not (sparse / "images.bin").is_file():
            raise UserError(
                f"--texture needs cameras: give --sparse (the COLMAP model of the photos) or "
                f"run `fortezza reconstruct {site.root}` first (no {sparse})"
            )
        rec = pycolmap.Reconstruction(sparse)
    photo_dir = site.photos_dir / site.reference_epoch()
    views = load_views(rec, photo_dir)
    if not views:
        raise UserError(f"--texture: none of the cameras' photos is readable in {photo_dir}")
    tm = bake_texture(
        T.apply(mesh.V), mesh.F, views, TextureConfig(max_atlas_px=cfg.max_texture_px),
        show_progress=show_progress,
    )  # fmt: skip
    if tm.textured_fraction < 0.5:
        w = f"--texture: the photos see {100 * tm.textured_fraction:.0f} % of the surface (the rest grey)"
        logger.warning(w)
        warnings.append(w)
    warnings[:] = [w for w in warnings if "imported untextured" not in w]
    V_in = (np.asarray(tm.vertices) - np.asarray(T.t)) @ np.asarray(T.R) / T.scale  # back to input
    src = SourceTexture(tm.vertices, tm.faces, tm.uv, tm.atlas)
    textured = _Mesh(V=V_in, F=tm.faces, C=src.colours(tm.vertices), uv=tm.uv, atlas=tm.atlas)
    logger.info("textured from %d photos: %.0f %% of the surface seen", len(views),
                100 * tm.textured_fraction)  # fmt: skip
    return textured, tm.textured_fraction


@writes_site("import-model")
def run(
    site: SiteFolder,
    *,
    config: ImportConfig | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> ImportResult:
    """Import the model of `config` into `site`'s model/ (see the module docstring).
    `force` is accepted for the step interface: an import always redoes its work."""
    cfg = config or ImportConfig()
    if cfg.sparse is None and cfg.mesh is None:
        raise UserError("nothing to import: give --sparse (a COLMAP model) and/or --mesh")
    if cfg.sparse is None and cfg.gcps is None and cfg.transform is None:
        raise UserError(
            "a mesh alone carries no frame: give --sparse (the COLMAP model of its photos, "
            "placed by the markers), --gcps or --transform"
        )
    site.load_config()
    warnings: list[str] = []
    rec = _read_sparse(cfg.sparse) if cfg.sparse is not None else None
    mesh = _read_mesh(cfg.mesh, cfg.glb_up, warnings) if cfg.mesh is not None else None
    # the photos the model registers (its cameras rescaled to their size)
    photos = _photo_infos(rec, site.photos_dir / site.reference_epoch()) if rec else ()
    T, frame, resid = _place(site, cfg, rec, photos, show_progress)
    refined = None
    if cfg.refine:
        if mesh is None:
            raise UserError("--refine aligns an imported mesh: give --mesh")
        T, refined = _refine(site, mesh, T, resid, cfg.refine_points)
    old = site.model_dir
    if mesh is None and not (old / "mesh_full.ply").is_file():
        raise UserError(f"{old}: no mesh to keep beside the imported cameras; give --mesh as well")
    with atomic_path(old) as tmp:
        tmp.mkdir(parents=True)
        if rec is not None:
            rec.transform(T.sim3d())
            (tmp / "sparse").mkdir()
            rec.write(tmp / "sparse")
        elif (old / "sparse").is_dir():
            shutil.copytree(old / "sparse", tmp / "sparse")
        body: dict[str, Any] = {"T": "site_from_input", **T.to_json()}
        body["mean_reprojection_px"] = (
            float(rec.compute_mean_reprojection_error()) if rec is not None else None
        )
        if rec is None and (old / "transform.json").is_file():
            # the site's own cameras stay: their frame's record, with the import noted
            kept = load_scale_info(site)
            body.update(
                source=kept.source, scale_error_pct=kept.scale_error_pct,
                markers=kept.markers, mean_reprojection_px=kept.mean_reprojection_px,
            )  # fmt: skip
            body["notes"] = [*kept.notes, f"mesh imported from {cfg.mesh}, placed by {frame}"]
        atomic_write_json(tmp / "transform.json", body)
        from_photos = None
        if mesh is not None and cfg.texture:
            mesh, from_photos = _texture_from_photos(
                site, mesh, T, rec, warnings, cfg, show_progress
            )
        if mesh is not None:
            V = T.apply(mesh.V)
            export.write_ply(tmp / "mesh_full.ply", V, mesh.F, mesh.C)
            Vw, Fw, UVw, atlas_w, Cw = _web_mesh(mesh, V, cfg, warnings)
            export.write_web_glb(tmp / "mesh.glb", Vw, Fw, UVw, atlas_w, Cw)
            if mesh.uv is not None and mesh.atlas is not None:
                from PIL import Image

                Image.fromarray(mesh.atlas).save(tmp / "texture.png", compress_level=3)
                export.write_obj(tmp / "mesh.obj", V, mesh.uv, mesh.F,
                                 header=f"Fortezza, imported from {cfg.mesh}, site frame")  # fmt: skip
            n_full, n_web = len(mesh.F), len(Fw)
        else:
            for n in ("mesh_full.ply", "mesh.glb", "mesh.obj", "mesh.mtl", "texture.png"):
                if (old / n).is_file():
                    shutil.copy2(old / n, tmp / n)
            n_full = export.ply_counts(old / "mesh_full.ply")[1]
            n_web = n_full
            w = "no mesh imported: the site's mesh kept, placed as its old cameras were"
            logger.warning(w)
            warnings.append(w)
        info = ImportInfo(
            sparse=str(cfg.sparse) if cfg.sparse else None,
            mesh=str(cfg.mesh) if cfg.mesh else None,
            frame=frame,
            scale=float(T.scale),
            R=np.asarray(T.R).tolist(),
            t=np.asarray(T.t).tolist(),
            source=str(body["source"]),
            gcp_residuals_m=resid,
            textured=bool(mesh is not None and mesh.uv is not None),
            faces_full=n_full,
            faces_web=n_web,
            warnings=warnings,
            refine_median_m=refined,
            textured_from_photos=from_photos,
        )
        write_import_info(tmp / IMPORT_JSON, info)
    site.cache.store(CACHE_KEY, imported_fingerprint(site.model_dir))
    _write_reconstruct_report(site, info, rec, mesh, T, n_web)
    report = site.write_report(
        "import-model",
        {
            "sparse": info.sparse,
            "mesh": info.mesh,
            "frame": frame,
            "source": info.source,
            "scale": info.scale,
            "gcp_residual_median": float(np.median(resid)) if resid else None,
            "gcp_residual_max": max(resid) if resid else None,
            "images_registered": rec.num_reg_images() if rec is not None else None,
            "points": rec.num_points3D() if rec is not None else None,
            "textured": info.textured,
            "faces_full": n_full,
            "faces_web": n_web,
            "warnings": warnings,
        },
    )
    logger.info(
        "imported %s into %s, placed by %s (%s)",
        " + ".join(x for x in (info.sparse, info.mesh) if x), site.model_dir, frame, info.source,
    )  # fmt: skip
    return ImportResult(report=report, info=info, model_dir=site.model_dir)


def _write_reconstruct_report(
    site: SiteFolder,
    info: ImportInfo,
    rec: pycolmap.Reconstruction | None,
    mesh: _Mesh | None,
    T: SiteTransform,
    n_web: int,
) -> None:
    """reports/reconstruct.json for the imported model, as the later steps and
    `fortezza evaluate` read it (what reconstruct did not do says "imported")."""
    import dataclasses

    if rec is None and (site.model_dir / "sparse" / "images.bin").is_file():
        rec = pycolmap.Reconstruction(site.model_dir / "sparse")
    epoch = site.reference_epoch()
    edge_m = 0.0
    if mesh is not None:
        e = mesh.V[mesh.F[:, [1, 2, 0]]] - mesh.V[mesh.F]
        edge_m = float(np.median(np.linalg.norm(e, axis=2))) * T.scale
    summary = ReconstructReport(
        epoch=epoch,
        images_total=len(site.epoch_photos(epoch)),
        images_readable=rec.num_reg_images() if rec is not None else 0,
        images_registered=rec.num_reg_images() if rec is not None else 0,
        images_skipped=[],
        images_unregistered=[],
        working_size_px=0,
        matching="imported",
        mapper="imported",
        n_models=1 if rec is not None else 0,
        intrinsics_source=["imported"],
        mean_reprojection_px=(
            float(rec.compute_mean_reprojection_error()) if rec is not None else None
        ),
        points=rec.num_points3D() if rec is not None else 0,
        dense_method="imported",
        voxel_m=edge_m,
        mesh_faces_full=info.faces_full,
        mesh_faces=n_web,
        texture_px=[0, 0],
        texture_charts=0,
        textured_fraction=1.0 if info.textured else 0.0,
        scale_source=info.source,
        scale_error_pct=T.scale_error_pct,
        scale_markers=[m.id for m in T.markers],
        notes=[f"imported by fortezza import-model ({info.frame})", *T.notes, *info.warnings],
        ran=["import-model"],
        seconds={},
    )
    site.write_report("reconstruct", dataclasses.asdict(summary))


def imported(site: SiteFolder) -> ImportInfo | None:
    """The record of the import that made `site`'s model/, when model/ is still as that
    import left it (else None: reconstruct made it, or it was changed since)."""
    path = site.model_dir / IMPORT_JSON
    if not path.is_file():
        return None
    if not site.cache.is_fresh(CACHE_KEY, imported_fingerprint(site.model_dir)):
        return None
    return load_import_info(path)
