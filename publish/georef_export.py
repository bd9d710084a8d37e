"""`fortezza export-georef SITE OUT/`: the model in a projected CRS, in the formats
survey and GIS software read.

```
OUT/
  points.las, points.laz   the point cloud (LAS 1.4, point format 7: RGB), 1 mm
                           scale, offset = georef.json's offset, WKT CRS record
  points.e57               the same points (ASTM E57); each point relative to the
                           offset, the scan's pose translation = the offset, the
                           CRS's WKT in the root's coordinateMetadata
  mesh_full.ply            the full mesh with vertex colours, float32 minus the offset
  mesh.obj, mesh.mtl,      the textured mesh minus the offset, with its atlas
  texture.png
  *.prj                    the CRS as ESRI WKT beside each file (what GIS tools look for)
  georef.json              the site frame ↔ CRS transform (`publish.georef`)
  .fortezza-export         marks the folder as ours (a re-export replaces it)
```
Points: `dense` (the vertices of `model/mesh_full.ply`, coloured) or `sparse` (the
COLMAP points of `model/sparse`). Coordinates are easting, northing, WGS84 ellipsoidal
height, metres.
"""

from __future__ import annotations

import datetime as dt
import logging
import shutil
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

from fortezza.config import GeodeticOrigin
from fortezza.errors import UserError
from fortezza.io import atomic_path, fingerprint
from fortezza.progress import track
from fortezza.site import SiteFolder, writes_site
from publish.folders import MARK, check_free_space, check_out_folder
from publish.georef import (
    GeorefTransform,
    SiteCRS,
    crs_label,
    fit_transform,
    georeferenced_origin,
    parse_crs,
    write_transform,
)
from reconstruct.export import write_obj, write_ply

logger = logging.getLogger(__name__)

Format = Literal["las", "laz", "e57", "ply", "obj"]
FORMATS: tuple[Format, ...] = ("las", "laz", "e57", "ply", "obj")
_STEM: dict[Format, str] = {
    "las": "points",
    "laz": "points",
    "e57": "points",
    "ply": "mesh_full",
    "obj": "mesh",
}


@dataclass(frozen=True, kw_only=True)
class GeorefExportConfig:
    crs: str | None = None
    """EPSG code or WKT of a 2D projected CRS; None: the UTM zone of the site's origin."""
    formats: tuple[Format, ...] = FORMATS
    """Which files to write."""
    points: Literal["dense", "sparse"] = "dense"
    """Point cloud: the full mesh's vertices (dense) or the SfM points (sparse)."""


@dataclass(frozen=True, kw_only=True)
class GeorefExportResult:
    report: Path
    out: Path
    files: tuple[Path, ...]
    transform: GeorefTransform
    skipped: bool = False


def utm_crs(origin: GeodeticOrigin) -> str:
    """The WGS 84 / UTM zone code of a position, e.g. ``EPSG:32632``."""
    from pyproj.aoi import AreaOfInterest
    from pyproj.database import query_utm_crs_info

    info = query_utm_crs_info(
        datum_name="WGS 84",
        area_of_interest=AreaOfInterest(
            origin.lon_deg, origin.lat_deg, origin.lon_deg, origin.lat_deg
        ),
    )
    return f"EPSG:{info[0].code}"


def _load_points(site: SiteFolder, which: str) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) site-frame points, (N, 3) uint8 colours."""
    if which == "dense":
        from reconstruct.export import read_ply

        path = site.model_dir / "mesh_full.ply"
        if not path.is_file():
            raise UserError(f"{path}: missing; run `fortezza reconstruct {site.root}` first")
        V, _, C = read_ply(path)
        return V, C
    import pycolmap

    path = site.model_dir / "sparse"
    if not (path / "points3D.bin").is_file():
        raise UserError(f"{path}: no COLMAP model; run `fortezza reconstruct {site.root}` first")
    rec = pycolmap.Reconstruction(path)
    pts = list(rec.points3D.values())
    return (
        np.array([p.xyz for p in pts], np.float64).reshape(-1, 3),
        np.array([p.color for p in pts], np.uint8).reshape(-1, 3),
    )


def write_las(path: Path, Q: np.ndarray, C: np.ndarray, sc: SiteCRS, offset: np.ndarray) -> None:
    """LAS 1.4 point format 7 (or LAZ by the suffix, lazrs), 1 mm scale, WKT CRS."""
    import laspy

    header = laspy.LasHeader(point_format=7, version="1.4")
    header.offsets = offset
    header.scales = np.array([0.001, 0.001, 0.001])
    header.add_crs(sc.crs)
    header.generating_software = "Fortezza"
    las = laspy.LasData(header)
    las.x, las.y, las.z = Q[:, 0], Q[:, 1], Q[:, 2]
    c16 = C.astype(np.uint16) * 257
    las.red, las.green, las.blue = c16[:, 0], c16[:, 1], c16[:, 2]
    # laspy ignores do_compress when given a path (it goes by the suffix): a file object
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        las.write(f, do_compress=path.suffix.lower() == ".laz")


def read_las(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """(N, 3) CRS coordinates, (N, 3) uint8 colours, the CRS's WKT."""
    import laspy

    las = laspy.read(str(path))
    crs = las.header.parse_crs()
    Q = np.column_stack([las.x, las.y, las.z]).astype(np.float64)
    C = (np.column_stack([las.red, las.green, las.blue]) // 257).astype(np.uint8)
    return Q, C, crs.to_wkt() if crs is not None else ""


def write_e57(path: Path, Q: np.ndarray, C: np.ndarray, sc: SiteCRS, offset: np.ndarray) -> None:
    """One scan: points relative to `offset` (pye57 stores float32), the pose's
    translation = `offset`, the CRS's WKT in the root's `coordinateMetadata`."""
    import pye57
    from pye57 import libe57

    wkt = sc.crs.to_wkt()

    class _E57(pye57.E57):
        # pye57's default header leaves coordinateMetadata empty and E57 nodes cannot be
        # set twice: this one is ours, the fields ASTM E57 requires, with the CRS.
        def write_default_header(self) -> None:
            imf = self.image_file
            root = self.root
            imf.extensionsAdd("", libe57.E57_V1_0_URI)
            root.set("formatName", libe57.StringNode(imf, "ASTM E57 3D Imaging Data File"))
            root.set("guid", libe57.StringNode(imf, f"{{{uuid.uuid4()}}}"))
            root.set("versionMajor", libe57.IntegerNode(imf, libe57.E57_FORMAT_MAJOR))
            root.set("versionMinor", libe57.IntegerNode(imf, libe57.E57_FORMAT_MINOR))
            root.set("e57LibraryVersion", libe57.StringNode(imf, libe57.E57_LIBRARY_ID))
            root.set("coordinateMetadata", libe57.StringNode(imf, wkt))
            created = libe57.StructureNode(imf)
            gps_s = (
                dt.datetime.now(dt.UTC) - dt.datetime(1980, 1, 6, tzinfo=dt.UTC)
            ).total_seconds()
            created.set("dateTimeValue", libe57.FloatNode(imf, gps_s))
            created.set("isAtomicClockReferenced", libe57.IntegerNode(imf, 0))
            root.set("creationDateTime", created)
            root.set("data3D", libe57.VectorNode(imf, True))
            root.set("images2D", libe57.VectorNode(imf, True))

    local = Q - offset
    with atomic_path(path) as tmp:
        e57 = _E57(str(tmp), mode="w")
        try:
            e57.write_scan_raw(
                {
                    "cartesianX": local[:, 0],
                    "cartesianY": local[:, 1],
                    "cartesianZ": local[:, 2],
                    "colorRed": C[:, 0],
                    "colorGreen": C[:, 1],
                    "colorBlue": C[:, 2],
                },
                name="Fortezza model",
                rotation=np.array([1.0, 0.0, 0.0, 0.0]),
                translation=np.asarray(offset, np.float64),
            )
        finally:
            e57.close()


def read_e57(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """(N, 3) CRS coordinates (the pose applied), (N, 3) uint8 colours, the WKT."""
    import pye57
    from pye57 import libe57

    e57 = pye57.E57(str(path))
    try:
        d = e57.read_scan(0, colors=True, transform=True, ignore_missing_fields=True)
        wkt = libe57.StringNode(e57.root.get("coordinateMetadata")).value()
    finally:
        e57.close()
    Q = np.column_stack([d["cartesianX"], d["cartesianY"], d["cartesianZ"]])
    C = np.column_stack([d["colorRed"], d["colorGreen"], d["colorBlue"]]).astype(np.uint8)
    return Q, C, wkt


def _estimate_bytes(site: SiteFolder, n_points: int, formats: tuple[Format, ...]) -> int:
    from reconstruct.export import ply_counts

    per_point = {"las": 36, "laz": 14, "e57": 16}
    total = sum(per_point[f] * n_points for f in formats if f in per_point)
    if "ply" in formats:
        nv, nf = ply_counts(site.model_dir / "mesh_full.ply")
        total += 15 * nv + 13 * nf
    if "obj" in formats:
        total += 2 * (site.model_dir / "mesh.obj").stat().st_size
        total += (site.model_dir / "texture.png").stat().st_size
    return total


@writes_site("export_georef")
def run(
    site: SiteFolder,
    out: Path,
    *,
    config: GeorefExportConfig | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> GeorefExportResult:
    """Write the georeferenced exports of `site` into `out` (replaced as a whole, or
    left untouched on any error)."""
    cfg = config or GeorefExportConfig()
    bad = [f for f in cfg.formats if f not in FORMATS]
    if bad or not cfg.formats:
        raise UserError(f"--formats: {bad or 'none'}; choose among {', '.join(FORMATS)}")
    if cfg.points not in ("dense", "sparse"):
        raise UserError(f"--points: {cfg.points!r} is not dense or sparse")
    out = Path(out)
    check_out_folder(out)
    origin = georeferenced_origin(site)
    if cfg.crs is None:
        cfg = replace(cfg, crs=utm_crs(origin))
        logger.info("CRS: %s, the UTM zone of the site's origin", cfg.crs)
    assert cfg.crs is not None
    sc = SiteCRS(origin, parse_crs(cfg.crs))
    inputs = [site.config_path, site.model_dir / "transform.json"]
    inputs += [site.model_dir / n for n in ("mesh_full.ply", "mesh.obj", "texture.png")]
    inputs += sorted((site.model_dir / "sparse").glob("*.bin"))
    fp = fingerprint(
        files=[p for p in inputs if p.exists()],
        options={"cfg": cfg, "out": str(out.resolve())},
    )
    key = f"export_georef:{out.resolve()}"
    if not force and site.cache.is_fresh(key, fp, [out / "georef.json"]):
        logger.info("%s: up to date (use --force to write it again)", out)
        from publish.georef import load_transform

        return GeorefExportResult(
            report=site.report_path("export_georef"),
            out=out,
            files=tuple(sorted(p for p in out.iterdir() if p.name != MARK)),
            transform=load_transform(out / "georef.json"),
            skipped=True,
        )
    P, C = (
        _load_points(site, cfg.points)
        if {"las", "laz", "e57"} & set(cfg.formats)
        else (np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    )
    for f in ("ply", "obj"):
        need = site.model_dir / ("mesh_full.ply" if f == "ply" else "mesh.obj")
        if f in cfg.formats and not need.is_file():
            raise UserError(f"{need}: missing; run `fortezza reconstruct {site.root}` first")
    check_free_space(out, _estimate_bytes(site, len(P), cfg.formats))
    offset = sc.offset()
    extent = _extent(site, P)
    t = fit_transform(sc, extent, offset)
    prj = sc.crs.to_wkt("WKT1_ESRI")
    label = crs_label(sc.crs)
    head = f"{label} ({sc.crs.name}); heights WGS84 ellipsoidal; metres\noffset {offset[0]:.3f} {offset[1]:.3f} {offset[2]:.3f} (add it)"
    with atomic_path(out) as tmp:
        tmp.mkdir(parents=True)
        Q = sc.site_to_crs(P) if len(P) else P
        for f in track(cfg.formats, "georeferenced exports", show=show_progress):
            if f in ("las", "laz"):
                write_las(tmp / f"points.{f}", Q, C, sc, offset)
            elif f == "e57":
                write_e57(tmp / "points.e57", Q, C, sc, offset)
            elif f == "ply":
                from reconstruct.export import read_ply

                V, F, Cv = read_ply(site.model_dir / "mesh_full.ply")
                write_ply(
                    tmp / "mesh_full.ply",
                    sc.site_to_crs(V) - offset,
                    F,
                    Cv,
                    comment=head,
                    frame=label,
                )
            elif f == "obj":
                import trimesh

                m = trimesh.load(site.model_dir / "mesh.obj", process=False, force="mesh")
                assert isinstance(m, trimesh.Trimesh)
                uv = getattr(m.visual, "uv", None)
                if uv is None or len(uv) != len(m.vertices):
                    raise UserError(f"{site.model_dir / 'mesh.obj'}: no texture coordinates")
                write_obj(
                    tmp / "mesh.obj",
                    sc.site_to_crs(np.asarray(m.vertices)) - offset,
                    np.asarray(uv),
                    np.asarray(m.faces),
                    header=f"Fortezza textured mesh, {head}",
                )
                shutil.copyfile(site.model_dir / "texture.png", tmp / "texture.png")
            (tmp / f"{_STEM[f]}.prj").write_text(prj, encoding="utf-8")
        write_transform(tmp / "georef.json", t)
        (tmp / MARK).write_text("written by `fortezza export-georef`\n", encoding="utf-8")
    files = tuple(sorted(p for p in out.iterdir() if p.name != MARK))
    site.cache.store(key, fp)
    report = site.write_report(
        "export_georef",
        {
            "out": str(out),
            "crs": label,
            "points": cfg.points,
            "n_points": len(P),
            "formats": list(cfg.formats),
            "offset_crs_m": list(offset),
            "max_affine_error_m": t.max_affine_error_m,
            "scale_factor": t.scale_factor,
            "convergence_deg": t.convergence_deg,
            "files": {p.name: p.stat().st_size for p in files},
        },
    )
    logger.info("georeferenced exports (%s) written to %s", label, out)
    return GeorefExportResult(report=report, out=out, files=files, transform=t)


def _extent(site: SiteFolder, P: np.ndarray) -> np.ndarray:
    """(2, 3) site-frame box of the points, else of the web mesh."""
    if len(P):
        return np.array([P.min(0), P.max(0)])
    from reconstruct.export import read_ply

    path = site.model_dir / "mesh_full.ply"
    V = read_ply(path)[0] if path.is_file() else np.zeros((1, 3))
    return np.array([V.min(0), V.max(0)])
