"""`fortezza cracks map SITE`: the façade crack map, and the one owner of its files.

Reads the reference epoch's photos (`photos/<epoch>/`), their SfM poses
(`model/sparse/`) and the model (`model/mesh.glb`, else `mesh.obj` / `mesh_full.ply`);
writes

- `cracks/map.json` (`CrackMap`, format_version MAP_FORMAT_VERSION): the cracks found
  on the whole façade as polylines in the site frame (metres), each point with an
  approximate width (mm, from the photos' pixel footprint) and the number of photos
  that agree it is crack; the photos used and those skipped, with why; the wall area
  the map covers. Written by `write_map`, read by `read_map` / `load_map`.
- `cracks/map/<epoch>/<photo>.npz`: each photo's crack mask and centre-line pixels
  (`write_view` / `read_view`), so that an unchanged photo is not segmented again and
  an interrupted run resumes;
- `reports/crackmap.json`.

How (overlays/cracks/mapping.py): segmentation of each photo, ray casting of its
centre-line pixels onto the model, a vote of the photos that see each spot, and the
agreed spots chained into polylines. A photo without a pose, unreadable or saturated
is skipped with a warning in the report. These are *not* the cracks declared in
site.toml (those are the ones under watch); the viewer shows the map as its own layer.
"""

from __future__ import annotations

import io
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fortezza.errors import UserError
from fortezza.formats import FORMAT_KEY, FormatError, read_versioned_json
from fortezza.io import Timer, atomic_write_bytes, atomic_write_json, fingerprint
from fortezza.progress import track
from fortezza.site import SiteFolder, writes_site
from overlays.cracks import mapping
from overlays.cracks.learned import MODEL_PATH
from overlays.cracks.mapping import CrackMapConfig, MeshRays, PosedView, ViewCracks

logger = logging.getLogger(__name__)

MAP_FORMAT_VERSION = 1
"""Version of cracks/map.json (and of the per-photo .npz) this code writes and reads."""

REMEDY = "fortezza cracks map SITE --force"


# --- the record and its one write/read pair ----------------------------------------------


@dataclass(frozen=True, kw_only=True)
class MappedCrack:
    """One crack of the map: a polyline on the model."""

    id: str
    """"M1", "M2", … longest first (not a site.toml crack id)."""
    points_site_m: np.ndarray
    """(N, 3) float, metres, site frame, along the crack on the surface."""
    width_mm: np.ndarray
    """(N,) approximate width at each point (area deficit × pixel footprint), mm."""
    footprint_mm: np.ndarray
    """(N,) finest pixel footprint on the wall among the photos that saw it, mm."""
    n_views: np.ndarray
    """(N,) int, photos whose segmentation agrees the point is crack."""

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.points_site_m, axis=0), axis=1).sum())

    @property
    def median_width_mm(self) -> float:
        return float(np.median(self.width_mm)) if len(self.width_mm) else float("nan")


@dataclass(frozen=True, kw_only=True)
class CrackMap:
    """`cracks/map.json`: the cracks found on the façade."""

    epoch: str
    """The photos' epoch (the model's, site.reference_epoch)."""
    segmentation: str
    """"learned (<model file>)" or "classical"."""
    cracks: tuple[MappedCrack, ...]
    photos: tuple[str, ...]
    """Photos used, relative to the site folder."""
    skipped: dict[str, str] = field(default_factory=dict)
    """{photo: why it was not used}."""
    covered_wall_m2: float = 0.0
    """Wall area seen by at least `min_views` of the photos (unoccluded, facing them), m²."""
    n_dropped_straight: int = 0
    """Polylines dropped as ruler-straight (joints, shadow lines, model edges)."""
    n_along_crease: int = 0
    """Polylines with stretches cut out for running along a crease of the model (shadows
    and crusts under a cordon or the coping, the damp line at the foot)."""
    config: dict[str, Any] = field(default_factory=dict)
    """The `CrackMapConfig` it was made with."""
    path: Path | None = None
    """The file it was read from."""

    @property
    def length_m(self) -> float:
        return float(sum(c.length_m for c in self.cracks))


def map_path(site: SiteFolder) -> Path:
    return site.cracks_dir / "map.json"


def write_map(path: Path, m: CrackMap) -> None:
    """Write the map atomically to `path` (`map_path` in a site)."""
    atomic_write_json(
        path,
        {
            FORMAT_KEY: MAP_FORMAT_VERSION,
            "frame": "site frame, metres; widths mm",
            "epoch": m.epoch,
            "segmentation": m.segmentation,
            "covered_wall_m2": m.covered_wall_m2,
            "length_m": m.length_m,
            "n_dropped_straight": m.n_dropped_straight,
            "n_along_crease": m.n_along_crease,
            "cracks": [
                {
                    "id": c.id,
                    "length_m": c.length_m,
                    "median_width_mm": c.median_width_mm,
                    "points_site_m": np.round(c.points_site_m, 5),
                    "width_mm": np.round(c.width_mm, 3),
                    "footprint_mm": np.round(c.footprint_mm, 3),
                    "n_views": c.n_views.astype(int),
                }
                for c in m.cracks
            ],
            "photos": list(m.photos),
            "skipped": dict(m.skipped),
            "config": m.config,
        },
    )


def read_map(path: Path) -> CrackMap:
    """The map in `path`.

    Raises:
        FileNotFoundError: no such file.
        FormatError: unreadable, malformed, or of another format version.
    """
    path = Path(path)
    data = read_versioned_json(
        path, version=MAP_FORMAT_VERSION, what="the façade crack map", remedy=REMEDY
    )
    try:
        cracks = tuple(
            MappedCrack(
                id=str(c["id"]),
                points_site_m=np.asarray(c["points_site_m"], float).reshape(-1, 3),
                width_mm=np.asarray(c["width_mm"], float).ravel(),
                footprint_mm=np.asarray(c["footprint_mm"], float).ravel(),
                n_views=np.asarray(c["n_views"], int).ravel(),
            )
            for c in data["cracks"]
        )
        return CrackMap(
            epoch=str(data["epoch"]),
            segmentation=str(data["segmentation"]),
            cracks=cracks,
            photos=tuple(str(p) for p in data["photos"]),
            skipped={str(k): str(v) for k, v in (data.get("skipped") or {}).items()},
            covered_wall_m2=float(data["covered_wall_m2"]),
            n_dropped_straight=int(data.get("n_dropped_straight") or 0),
            n_along_crease=int(data.get("n_along_crease") or 0),
            config=dict(data.get("config") or {}),
            path=path,
        )
    except (KeyError, TypeError, ValueError) as e:
        raise FormatError(f"{path}: malformed crack map ({type(e).__name__}: {e})") from None


def load_map(site: SiteFolder) -> CrackMap | None:
    """The site's map, or None when there is none (or, with a warning, when unreadable)."""
    try:
        return read_map(map_path(site))
    except FileNotFoundError:
        return None
    except FormatError as e:
        logger.warning("%s; crack map not shown", e)
        return None


def view_path(site: SiteFolder, epoch: str, name: str) -> Path:
    return (site.cracks_dir / "map" / epoch / name).with_suffix(".npz")


def write_view(path: Path, v: ViewCracks) -> None:
    """One photo's segmentation (mask bit-packed), atomically."""
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        version=np.int32(MAP_FORMAT_VERSION),
        name=np.str_(v.name),
        shape=np.array(v.mask.shape, np.int32),
        mask=np.packbits(v.mask.ravel()),
        scale=np.float64(v.scale),
        centre_px=v.centre_px.astype(np.float32),
        width_px=v.width_px.astype(np.float32),
    )
    atomic_write_bytes(path, buf.getvalue())


def read_view(path: Path) -> ViewCracks | None:
    """One photo's segmentation, or None when missing, unreadable or of another version."""
    try:
        with np.load(path) as z:
            if int(z["version"]) != MAP_FORMAT_VERSION:
                return None
            shape = tuple(int(s) for s in z["shape"])
            mask = np.unpackbits(z["mask"])[: shape[0] * shape[1]].reshape(shape).astype(bool)
            return ViewCracks(
                name=str(z["name"]),
                mask=mask,
                scale=float(z["scale"]),
                centre_px=z["centre_px"].astype(float),
                width_px=z["width_px"].astype(float),
            )
    except (OSError, KeyError, ValueError):
        return None


# --- the step ----------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class CrackMapResult:
    report: Path
    """reports/crackmap.json."""
    map: Path | None
    """cracks/map.json (None when there was nothing to map)."""
    n_cracks: int
    length_m: float
    n_photos: int
    n_skipped: int


def posed_views(sparse_dir: Path) -> dict[str, PosedView]:
    """{image name: camera and pose} of the SfM model (site frame, full-size photos)."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(sparse_dir))
    out = {}
    for im in rec.images.values():
        if not im.has_pose:
            continue
        T = np.eye(4)
        T[:3, :4] = im.cam_from_world().matrix()
        out[im.name] = PosedView(
            name=im.name, camera=pycolmap.Camera(im.camera.todict()), T_cam_site=T
        )
    return out


def segmentation_name(method: str) -> str:
    if method != "classical" and MODEL_PATH.is_file():
        return f"learned ({MODEL_PATH.name})"
    return "classical"


@dataclass(frozen=True, kw_only=True)
class MapBuild:
    """What `build_map` makes of the segmented photos."""

    cracks: tuple[MappedCrack, ...]
    n_dropped_straight: int
    """Polylines with ruler-straight stretches cut out (joints, edges of the model)."""
    n_along_crease: int
    """Polylines with stretches cut out for running along a crease of the model."""
    covered_wall_m2: float


def build_map(
    views: list[ViewCracks],
    posed: list[PosedView],
    mesh: MeshRays,
    cfg: CrackMapConfig,
) -> MapBuild:
    """The map's polylines from segmented photos (`posed[i]` is `views[i]`'s camera)."""
    mapping.require_views(views, cfg)
    hits = mapping.project_views(views, posed, mesh, cfg)
    vox = mapping.vote(hits, views, posed, mesh, cfg)
    keep = np.nonzero(mapping.confirmed(vox, cfg))[0]
    paths, n_straight = mapping.chain(vox.points[keep], cfg)
    pieces: list[np.ndarray] = []
    n_crease = 0
    for path in paths:
        j = keep[path]
        flags = mapping.along_crease(mapping.smooth(vox.points[j]), vox.normals[j], mesh, cfg)
        n_crease += int(flags.any())
        pieces += [
            q
            for q in mapping.cut_out(path, flags)
            if mapping.polyline_length(vox.points[keep][q]) >= cfg.min_length_m
        ]
    cracks: list[MappedCrack] = []
    for path in sorted(pieces, key=lambda p: -mapping.polyline_length(vox.points[keep][p])):
        j = keep[path]
        cracks.append(
            MappedCrack(
                id=f"M{len(cracks) + 1}",
                points_site_m=mapping.smooth(vox.points[j]),
                width_mm=vox.width_mm[j],
                footprint_mm=vox.footprint_mm[j],
                n_views=vox.n_agree[j],
            )
        )
    return MapBuild(
        cracks=tuple(cracks),
        n_dropped_straight=n_straight,
        n_along_crease=n_crease,
        covered_wall_m2=mapping.covered_wall_m2(posed, mesh, cfg),
    )


def _no_map(site: SiteFolder, status: str) -> CrackMapResult:
    logger.info("crack map: %s: nothing to map", status)
    report = site.write_report("crackmap", {"status": status, "seconds": {}})
    return CrackMapResult(
        report=report, map=None, n_cracks=0, length_m=0.0, n_photos=0, n_skipped=0
    )


SEGMENTATION_FIELDS = ("method", "max_side_px", "saturated_fraction", "marker_card", "contrast")
"""The options a photo's segmentation depends on (its cache key); the others only merge."""


@dataclass(frozen=True, kw_only=True)
class SegmentedSite:
    """The reference epoch's photos, segmented, with their cameras."""

    epoch: str
    views: list[ViewCracks]
    posed: list[PosedView]
    """`posed[i]` is the camera of `views[i]`."""
    photos: list[Path]
    """Every photo of the epoch."""
    skipped: dict[str, str]
    """{photo relative to the site: why it was not used}."""


def segment_site(
    site: SiteFolder,
    cfg: CrackMapConfig,
    *,
    force: bool = False,
    show_progress: bool = True,
    timer: Timer | None = None,
) -> SegmentedSite:
    """Segment every posed photo of the reference epoch (unchanged ones read back from
    cracks/map/<epoch>/*.npz)."""
    site_cfg = site.load_config()
    timer = timer or Timer()
    epoch = site.reference_epoch(site_cfg)
    photo_dir = site.photos_dir / epoch
    posed = posed_views(site.model_dir / "sparse")
    photos = site.epoch_photos(epoch)
    skipped: dict[str, str] = {}
    model_files = [MODEL_PATH] if cfg.method != "classical" and MODEL_PATH.is_file() else []
    dictionary = site_cfg.markers.dictionary if site_cfg.markers.list else None
    options = {k: getattr(cfg, k) for k in SEGMENTATION_FIELDS}
    views: list[ViewCracks] = []
    used: list[PosedView] = []
    for photo in track(photos, "crack map: segmenting", show=show_progress):
        rel = photo.relative_to(site.root).as_posix()
        name = photo.relative_to(photo_dir).as_posix()
        if name not in posed:
            skipped[rel] = "no pose in model/sparse (the reconstruction did not register it)"
            continue
        out = view_path(site, epoch, name)
        fp = fingerprint(
            files=[photo, *model_files],
            options={"seg": options, "markers": dictionary, "v": MAP_FORMAT_VERSION},
        )
        key = f"crackmap:{rel}"
        v = read_view(out) if not force and site.cache.is_fresh(key, fp, [out]) else None
        if v is None:
            with timer("segment"):
                image = cv2.imread(str(photo), cv2.IMREAD_COLOR)
                if image is None:
                    skipped[rel] = "not a readable image"
                    continue
                if (image.shape[1], image.shape[0]) != posed[name].size:
                    skipped[rel] = (
                        f"{image.shape[1]}×{image.shape[0]} px, but the model's camera is "
                        f"{posed[name].size[0]}×{posed[name].size[1]}"
                    )
                    continue
                share = mapping.saturated_share(image)
                if share > cfg.saturated_fraction:
                    skipped[rel] = (
                        f"saturated ({100 * share:.1f} % of the pixels clipped, more than "
                        f"{100 * cfg.saturated_fraction:g} %): retake it exposed for the wall"
                    )
                    continue
                v = mapping.segment_view(name, image, cfg, dictionary=dictionary)
                write_view(out, v)
            site.cache.store(key, fp)
        views.append(v)
        used.append(posed[name])
    for rel, why in skipped.items():
        logger.warning("crack map: %s skipped: %s", rel, why)
    return SegmentedSite(epoch=epoch, views=views, posed=used, photos=photos, skipped=skipped)


@writes_site("crackmap")
def run(
    site: SiteFolder,
    *,
    config: CrackMapConfig | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> CrackMapResult:
    """Map the cracks of the whole façade (see the module docstring)."""
    from overlays.missions.safety import MESH_FILES, load_site_mesh

    cfg = config or CrackMapConfig()
    site.load_config()
    sparse = site.model_dir / "sparse"
    if not sparse.is_dir() or not any(sparse.iterdir()):
        return _no_map(site, "no model/sparse (run the reconstruct step first)")
    if not any((site.model_dir / n).is_file() for n in MESH_FILES):
        return _no_map(site, "no model mesh (run the reconstruct step first)")
    timer = Timer()
    seg = segment_site(site, cfg, force=force, show_progress=show_progress, timer=timer)
    epoch, views, skipped, photos = seg.epoch, seg.views, seg.skipped, seg.photos
    photo_dir = site.photos_dir / epoch
    with timer("mesh"):
        V, F, mesh_file = load_site_mesh(site)
        mesh = MeshRays(V, F)
    try:
        with timer("map"):
            built = build_map(views, seg.posed, mesh, cfg)
    except UserError as e:
        raise UserError(f"crack map: {e}") from None
    cmap = CrackMap(
        epoch=epoch,
        segmentation=segmentation_name(cfg.method),
        cracks=built.cracks,
        photos=tuple(f"{photo_dir.relative_to(site.root).as_posix()}/{v.name}" for v in views),
        skipped=skipped,
        covered_wall_m2=built.covered_wall_m2,
        n_dropped_straight=built.n_dropped_straight,
        n_along_crease=built.n_along_crease,
        config=asdict(cfg),
    )
    path = map_path(site)
    write_map(path, cmap)
    report = site.write_report(
        "crackmap",
        {
            "status": "ok",
            "seconds": timer.seconds,
            "epoch": epoch,
            "mesh": mesh_file.name,
            "segmentation": cmap.segmentation,
            "n_photos": len(photos),
            "n_used": len(views),
            "n_cracks": len(cmap.cracks),
            "length_m": cmap.length_m,
            "covered_wall_m2": cmap.covered_wall_m2,
            "n_dropped_straight": cmap.n_dropped_straight,
            "n_along_crease": cmap.n_along_crease,
            "warnings": [f"{rel} skipped: {why}" for rel, why in skipped.items()],
        },
    )
    logger.info(
        "crack map: %d crack(s), %.2f m, on %.1f m² of wall seen by ≥ %d of %d photos",
        len(cmap.cracks), cmap.length_m, cmap.covered_wall_m2, cfg.min_views, len(views),
    )  # fmt: skip
    return CrackMapResult(
        report=report,
        map=path,
        n_cracks=len(cmap.cracks),
        length_m=cmap.length_m,
        n_photos=len(photos),
        n_skipped=len(skipped),
    )
