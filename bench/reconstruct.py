"""Benchmark of `fortezza reconstruct`.

1. Sparse step on the Sceaux photos: pycolmap with COLMAP's default options
   (full resolution, exhaustive matching, incremental mapping) against
   Fortezza's sparse step at several working resolutions, same images, same run.
2. Texture: charts cut from the selected views and packed by xatlas, against
   xatlas computing its own charts (parametrize) on the same mesh.
3. The whole pipeline on the quick sample site (when it can be generated): each
   step's share; and the second, unchanged run.

Run: `python -m bench.reconstruct [--quick] [--no-site]` (--quick: fewer
resolutions; --no-site: skip the sample-site pipeline, ~30 min on a loaded machine).
"""

from __future__ import annotations

# isort: off
import open3d  # noqa: F401  (before pycolmap/cv2, see reconstruct/pipeline.py)

# isort: on
import dataclasses
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pycolmap

from bench.harness import Table, main_guard, write_tables
from fortezza.config import parse_config

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def colmap_defaults(images: Path, work: Path) -> dict:
    db = work / "colmap.db"
    t0 = time.perf_counter()
    pycolmap.extract_features(db, images, device=pycolmap.Device.cpu)
    pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
    (work / "colmap_sparse").mkdir()
    models = pycolmap.incremental_mapping(db, images, work / "colmap_sparse")
    dt = time.perf_counter() - t0
    best = max(models.values(), key=lambda r: r.num_reg_images())
    return {
        "seconds": dt,
        "registered": best.num_reg_images(),
        "reproj_px": best.compute_mean_reprojection_error(),
        "points": best.num_points3D(),
    }


def fortezza_sparse(images: Path, work: Path, size: int, calibrated: bool) -> dict:
    from reconstruct.images import ImagesConfig, initial_intrinsics, read_photos
    from reconstruct.pipeline import _to_full_resolution
    from reconstruct.sfm import SfmConfig, run_sfm

    toml = {"site": {"name": "Sceaux"}}
    if calibrated:
        toml["cameras"] = [
            {
                "id": "kodak",
                "width": 2832,
                "height": 2128,
                "model": "PINHOLE",
                "params": [2905.88, 2905.88, 1416.0, 1064.0],
            }
        ]
    cfg = parse_config(toml)
    t0 = time.perf_counter()
    files = sorted(images.glob("*.JPG"))
    res = read_photos(
        files, images, work / "img", ImagesConfig(max_size_px=size), show_progress=False
    )
    K = {p.name: initial_intrinsics(cfg, p) for p in res.photos}
    r = run_sfm(work, work / "img", res.photos, K, SfmConfig(), show_progress=False)
    dt = time.perf_counter() - t0
    rec = r.reconstruction
    _to_full_resolution(rec, {p.name: p for p in res.photos})
    return {
        "seconds": dt,
        "registered": rec.num_reg_images(),
        "reproj_px": rec.compute_mean_reprojection_error(),
        "points": rec.num_points3D(),
        "split": r.seconds,
    }


def bench_sparse(quick: bool) -> Table:
    images = DATA / "sceaux_castle" / "images"
    t = Table(
        "Sparse SfM, Sceaux (11 photos 2832×2128), same run",
        [
            "method",
            "time s",
            "× of COLMAP defaults",
            "registered",
            "reproj px (full res)",
            "points",
        ],
        note="reprojection error in pixels of the full-resolution photos; times on the shared "
        "2-core machine (load from other work varies: compare ratios within one run).",
    )
    with tempfile.TemporaryDirectory() as tmp:
        w = Path(tmp) / "colmap"
        w.mkdir()
        base = colmap_defaults(images, w)
        t.add(
            "COLMAP defaults (full res, exhaustive)",
            base["seconds"],
            1.0,
            base["registered"],
            base["reproj_px"],
            base["points"],
        )
        runs = (
            [(1600, True), (1600, False)]
            if quick
            else [(800, True), (1600, True), (1600, False), (0, True)]
        )
        for size, calib in runs:
            w = Path(tmp) / f"f{size}{calib}"
            w.mkdir()
            r = fortezza_sparse(images, w, size, calib)
            label = f"Fortezza {size or 'full'} px" + (", calibrated" if calib else ", EXIF focal")
            t.add(
                label,
                r["seconds"],
                r["seconds"] / base["seconds"],
                r["registered"],
                r["reproj_px"],
                r["points"],
            )
    return t


def bench_texture() -> Table:
    import xatlas

    from reconstruct.texture import TextureConfig, bake_texture, load_views

    t = Table(
        "Texture atlas on the Sceaux web mesh", ["method", "faces", "time s", "atlas px", "charts"]
    )
    site = Path(tempfile.mkdtemp())
    try:
        import dataclasses

        from fortezza.site import SiteFolder
        from reconstruct.export import read_ply
        from reconstruct.pipeline import run
        from tests.reconstruct.configs import SMALL
        from tests.reconstruct.conftest import SCEAUX_TOML, make_photo_site

        make_photo_site(
            site, sorted((DATA / "sceaux_castle" / "images").glob("*.JPG")), SCEAUX_TOML
        )
        cfg = dataclasses.replace(SMALL, mesh=dataclasses.replace(SMALL.mesh, web_faces=100_000))
        run(SiteFolder(site), show_progress=False, config=cfg)
        V, F, _ = read_ply(site / "model" / "work" / "web.ply")
        rec = pycolmap.Reconstruction(site / "model" / "sparse")
        views = load_views(rec, site / "model" / "work" / "images")
        t0 = time.perf_counter()
        tm = bake_texture(V, F, views, TextureConfig(), show_progress=False)
        dt = time.perf_counter() - t0
        t.add(
            "view charts + xatlas pack (Fortezza)",
            len(F),
            dt,
            f"{tm.atlas.shape[1]}×{tm.atlas.shape[0]}",
            tm.n_charts,
        )
        t0 = time.perf_counter()
        atlas = xatlas.Atlas()
        atlas.add_mesh(V.astype(np.float32), F.astype(np.uint32))
        atlas.generate()
        dt = time.perf_counter() - t0
        t.add(
            "xatlas charts + pack (no baking)",
            len(F),
            dt,
            f"{atlas.width}×{atlas.height}",
            atlas.chart_count,
        )
    finally:
        shutil.rmtree(site, ignore_errors=True)
    return t


def bench_sample_site() -> list[Table]:
    try:
        from sample_site.generate import generate_site
    except ImportError:
        return []
    from fortezza.site import SiteFolder
    from reconstruct.pipeline import run

    cache = Path(tempfile.gettempdir()) / "fortezza-site-cache" / "quick-seed0"
    site = generate_site(cache, preset="quick", seed=0, show_progress=False)
    work = Path(tempfile.mkdtemp())
    try:
        dst = work / "site"
        shutil.copytree(
            site.root, dst, ignore=shutil.ignore_patterns("model", ".fortezza", "reports")
        )
        s = SiteFolder(dst)
        t0 = time.perf_counter()
        r = dataclasses.asdict(run(s, show_progress=False).summary)
        total = time.perf_counter() - t0
        t1 = time.perf_counter()
        run(s, show_progress=False)
        again = time.perf_counter() - t1
        from sample_site.evaluate_reconstruct import evaluate

        acc = evaluate(s)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    steps = Table("Whole pipeline, quick sample site", ["step", "seconds", "share %"])
    for k in ("images", "sfm", "scale", "dense", "mesh", "texture"):
        v = r["seconds"].get(k, 0.0)
        steps.add(k, v, 100 * v / total)
    steps.add("total", total, 100.0)
    steps.add("second run, nothing changed", again, 100 * again / total)
    a = Table("Accuracy, quick sample site (vs ground truth)", ["figure", "value", "target"])
    a.add("registered", f"{r['images_registered']}/{r['images_total']}", "all")
    a.add("mean reprojection px", r["mean_reprojection_px"], "< 1")
    a.add("scale error %", acc["scale_error_pct"], "< 0.1")
    a.add("camera position error median m", acc["camera_position_error_median_m"], "")
    a.add("surface error median m", acc.get("mesh_full_surface_error_median_m"), "< 0.005")
    a.add("surface error p95 m", acc.get("mesh_full_surface_error_p95_m"), "< 0.02")
    a.add("wall completeness (2 cm)", acc.get("wall_completeness_2cm"), "")
    return [steps, a]


def main() -> None:
    main_guard("reconstruct")
    quick = "--quick" in sys.argv
    tables = [bench_sparse(quick), bench_texture()]
    if "--no-site" not in sys.argv:
        tables += bench_sample_site()
    write_tables(
        "reconstruct",
        tables,
        command="python -m bench.reconstruct " + " ".join(a for a in sys.argv[1:]),
        intro="Sparse step against COLMAP's defaults, texture packing, whole pipeline.",
    )


if __name__ == "__main__":
    main()
