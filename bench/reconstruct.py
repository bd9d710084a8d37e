"""Benchmark of `fortezza reconstruct`.

1. Sparse step on the Sceaux photos: pycolmap with COLMAP's default options
   (full resolution, exhaustive matching, incremental mapping) against
   Fortezza's sparse step at several working resolutions, same images, same run.
2. Texture: charts cut from the selected views and packed by xatlas, against
   xatlas computing its own charts (parametrize) on the same mesh.
3. The whole pipeline on the quick sample site (when it can be generated): each
   step's share; and the second, unchanged run.
4. Dense geometry side by side (`--dense`): SGBM + TSDF against the CPU
   PatchMatch MVS, dense + mesh each in its own process (seconds, peak memory);
   on Sceaux against OpenMVS's own refined mesh of the same photos (aligned by
   a similarity on the camera centres; precision = share of our surface within
   d of theirs, completeness = share of theirs within d of ours, d = 1/2/4
   voxels of 1/500 of the camera centres' bounding-box diagonal); on the quick
   sample site against the true mesh (wall within 2 cm, surface error).

Run: `python -m bench.reconstruct [--quick] [--no-site] [--dense] [--only-dense]
[--dense-size PX] [--no-dense-site] [--no-dense-sceaux] [--sceaux-site SITE] [--dense-all]` (the dense comparison alone is written to docs/bench/reconstruct-dense.md; --quick: fewer resolutions; --no-site: skip the
sample-site pipeline, ~30 min on a loaded machine; --only-dense: the dense
comparison alone; --dense-size: depth-map resolution of both methods, default
the step's 1000 px; the quick-site dense comparison reuses the processed site of
$FORTEZZA_TEST_SITE_CACHE; --sceaux-site: a Sceaux site already reconstructed, whose
sparse model is reused; --dense-all: both methods at both sizes on Sceaux).
"""

from __future__ import annotations

# isort: off
import open3d  # noqa: F401  (before pycolmap/cv2, see reconstruct/pipeline.py)

# isort: on
import dataclasses
import logging
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pycolmap

from bench.harness import Table, main_guard, write_tables
from fortezza.config import parse_config
from reconstruct.dense_types import MvsConfig

logger = logging.getLogger("bench.reconstruct")

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("FORTEZZA_SHARED_DATA", REPO.parent / "shared" / "data"))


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


def _dense_and_mesh(sparse: str, images: str, dense_cfg, out_ply: str, q) -> None:
    """Child process: dense + mesh of one method; reports seconds and peak RSS."""
    import resource

    from reconstruct.dense import run_dense
    from reconstruct.export import write_ply
    from reconstruct.mesh import MeshConfig, run_mesh

    t0 = time.perf_counter()
    rec = pycolmap.Reconstruction(sparse)
    d = run_dense(rec, Path(images), dense_cfg, show_progress=False)
    t1 = time.perf_counter()
    m = run_mesh(d.vertices, d.faces, d.colors, d.voxel_m, MeshConfig())
    t2 = time.perf_counter()
    write_ply(Path(out_ply), m.full_vertices, m.full_faces, m.full_colors)
    q.put(
        {
            "dense_s": t1 - t0,
            "mesh_s": t2 - t1,
            "peak_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
            "cpu_s": (lambda u: u.ru_utime + u.ru_stime)(resource.getrusage(resource.RUSAGE_SELF)),
            "raw_faces": len(d.faces),
            "faces": len(m.full_faces),
            "web_faces": len(m.web_faces),
            "holes": list(d.holes),
        }
    )


def run_dense_child(sparse: Path, images: Path, dense_cfg, out_ply: Path) -> dict:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(
        target=_dense_and_mesh, args=(str(sparse), str(images), dense_cfg, str(out_ply), q)
    )
    p.start()
    res = q.get()
    p.join()
    return res


def _sample(V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(F), n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return (
        (1 - s)[:, None] * tri[f, 0]
        + (s * (1 - r2))[:, None] * tri[f, 1]
        + (s * r2)[:, None] * tri[f, 2]
    )


def _distances(V: np.ndarray, F: np.ndarray, pts: np.ndarray) -> np.ndarray:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()


def compare_openmvs(ply: Path, sparse: Path) -> dict[str, float]:
    """Precision / completeness (%) at 1/2/4 voxels of our mesh against OpenMVS's."""
    import json

    import trimesh

    from reconstruct.export import read_ply

    ref_dir = DATA / "openmvs_sceaux"
    centres = json.loads((ref_dir / "camera_centres.json").read_text())["camera_centres"]
    rec = pycolmap.Reconstruction(sparse)
    ours, theirs = [], []
    for i in rec.reg_image_ids():
        img = rec.image(i)
        if img.name in centres:
            ours.append(img.projection_center())
            theirs.append(centres[img.name])
    sim = pycolmap.estimate_sim3d(np.array(ours), np.array(theirs))
    if sim is None:
        raise RuntimeError("no similarity between our cameras and OpenMVS's")
    T = sim.matrix()
    spread = np.array(theirs)
    voxel = float(np.linalg.norm(spread.max(0) - spread.min(0))) / 500
    V, F, _ = read_ply(ply)
    V = V @ T[:3, :3].T + T[:3, 3]
    ref = trimesh.load(ref_dir / "scene_mesh_refine.ply", process=False, force="mesh")
    Vr, Fr = np.asarray(ref.vertices, np.float64), np.asarray(ref.faces, np.int64)
    rng = np.random.default_rng(0)
    p_prec = _sample(V, F, 200_000, rng)
    p_comp = _sample(Vr, Fr, 200_000, rng)
    d_prec = _distances(Vr, Fr, p_prec)
    d_comp = _distances(V, F, p_comp)
    # development / held-out halves: split by the plane through the reference mesh's
    # median along its longest horizontal axis (parameters were tuned on "dev" only)
    axis = int(np.argmax(np.ptp(Vr[:, :2], axis=0)))
    cut = float(np.median(Vr[:, axis]))
    out = {"voxel": voxel}
    for part, sel_p, sel_c in (
        ("", slice(None), slice(None)),
        ("dev_", p_prec[:, axis] < cut, p_comp[:, axis] < cut),
        ("test_", p_prec[:, axis] >= cut, p_comp[:, axis] >= cut),
    ):
        for k in (1, 2, 4):
            out[f"{part}precision_{k}"] = 100 * float((d_prec[sel_p] < k * voxel).mean())
            out[f"{part}completeness_{k}"] = 100 * float((d_comp[sel_c] < k * voxel).mean())
    # the two SfM models' camera centres differ by ~1 voxel (median): a similarity
    # refined by ICP of our surface onto OpenMVS's separates the dense geometry's
    # error from the sparse models' disagreement (shape only, a diagnostic)
    T_icp = _icp_similarity(p_prec, p_comp, 4 * voxel)
    V2 = V @ T_icp[:3, :3].T + T_icp[:3, 3]
    rng = np.random.default_rng(1)
    p_prec2 = _sample(V2, F, 200_000, rng)
    d_prec = _distances(Vr, Fr, p_prec2)
    d_comp = _distances(V2, F, p_comp)
    for part, sel_p, sel_c in (
        ("icp_", slice(None), slice(None)),
        ("dev_icp_", p_prec2[:, axis] < cut, p_comp[:, axis] < cut),
        ("test_icp_", p_prec2[:, axis] >= cut, p_comp[:, axis] >= cut),
    ):
        for k in (1, 2, 4):
            out[f"{part}precision_{k}"] = 100 * float((d_prec[sel_p] < k * voxel).mean())
            out[f"{part}completeness_{k}"] = 100 * float((d_comp[sel_c] < k * voxel).mean())
    return out


def _icp_similarity(src: np.ndarray, dst: np.ndarray, max_dist: float) -> np.ndarray:
    """4×4 similarity taking points `src` onto `dst` (point-to-point ICP with scale)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst))
    r = reg.registration_icp(
        a,
        b,
        max_dist,
        np.eye(4),
        reg.TransformationEstimationPointToPoint(with_scaling=True),
        reg.ICPConvergenceCriteria(max_iteration=50),
    )
    return np.asarray(r.transformation)


DENSE_METHODS = ("sgbm", "patchmatch")

PATCHMATCH_BEFORE = MvsConfig(geom_iterations=1, prior_weight=0.0, mesh_cell_px=2.0)
"""The CPU PatchMatch's options as session 5 left them (the table's "before" row)."""


def bench_dense_sceaux(size: int, sceaux_site: Path | None) -> Table:
    import dataclasses

    from fortezza.site import SiteFolder
    from reconstruct.dense_types import DenseConfig
    from reconstruct.pipeline import ReconstructConfig, run
    from tests.reconstruct.conftest import SCEAUX_TOML, make_photo_site

    t = Table(
        "Dense + mesh, Sceaux (11 photos) against OpenMVS's refined mesh",
        [
            "method",
            "dense s",
            "mesh s",
            "× SGBM time",
            "CPU s",
            "peak GB",
            "full faces",
            "prec 1/2/4 vox %",
            "compl 1/2/4 vox %",
            "dev half prec / compl 2 vox %",
            "held-out half prec / compl 2 vox %",
            "after ICP: prec 1/2/4 ; compl 1/2/4 vox %",
        ],
        note="Each method in its own process on the same sparse model (Fortezza's, 1600 px "
        "SfM, K.txt fixed). OpenMVS: DensifyPointCloud + ReconstructMesh + RefineMesh of the "
        "same photos (openMVS_sample), aligned by a similarity on the camera centres; voxel = "
        "camera centres' bounding-box diagonal / 500.",
    )
    work = Path(tempfile.mkdtemp())
    try:
        site = sceaux_site
        if site is None:  # reconstruct the sparse model first
            site = make_photo_site(
                work / "site",
                sorted((DATA / "sceaux_castle" / "images").glob("*.JPG")),
                SCEAUX_TOML,
            )
            cfg = ReconstructConfig()
            cfg = dataclasses.replace(
                cfg, texture=dataclasses.replace(cfg.texture, max_atlas_px=1024)
            )
            run(SiteFolder(site), show_progress=False, config=cfg)
        sparse, images = site / "model" / "sparse", site / "model" / "work" / "images"
        # the new method first (the machine is shared: what finishes first is kept),
        # then today's default; ratios against the latter
        # PatchMatch as today and as the previous session left it (before), then SGBM
        runs = [("patchmatch", size, ""), ("patchmatch", size, "before"), ("sgbm", 1000, "")]
        if size != 1000 and "--dense-all" in sys.argv:
            runs += [("sgbm", size, ""), ("patchmatch", 1000, "")]
        rows = []
        for method, px, variant in runs:
            ply = work / f"{method}{px}{variant}.ply"
            dcfg = DenseConfig(method=method, max_size_px=px)  # type: ignore[arg-type]
            if variant == "before":
                dcfg = dataclasses.replace(dcfg, mvs=PATCHMATCH_BEFORE)
            r = run_dense_child(sparse, images, dcfg, ply)
            name = f"{method} {px} px" + (f" ({variant})" if variant else "")
            rows.append((name, r, compare_openmvs(ply, sparse)))
            logger.info("%s: %s %s", rows[-1][0], r, rows[-1][2])
        base = next(r["dense_s"] + r["mesh_s"] for n, r, _ in rows if n.startswith("sgbm"))
        for name, r, c in rows:
            t.add(
                name,
                r["dense_s"],
                r["mesh_s"],
                (r["dense_s"] + r["mesh_s"]) / base,
                r["cpu_s"],
                r["peak_gb"],
                r["faces"],
                " / ".join(f"{c[f'precision_{k}']:.1f}" for k in (1, 2, 4)),
                " / ".join(f"{c[f'completeness_{k}']:.1f}" for k in (1, 2, 4)),
                f"{c['dev_precision_2']:.1f} / {c['dev_completeness_2']:.1f}",
                f"{c['test_precision_2']:.1f} / {c['test_completeness_2']:.1f}",
                " / ".join(f"{c[f'icp_precision_{k}']:.1f}" for k in (1, 2, 4))
                + " ; "
                + " / ".join(f"{c[f'icp_completeness_{k}']:.1f}" for k in (1, 2, 4)),
            )
        import trimesh

        ref = trimesh.load(DATA / "openmvs_sceaux" / "scene_mesh_refine.ply", process=False)
        t.add(
            "OpenMVS refined mesh (reference)",
            *([None] * 5),
            len(ref.faces),
            *(["100"] * 5),
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return t


def _pipeline(site: str, dense_cfg, q) -> None:
    """Child process: `fortezza reconstruct` of a site with `dense_cfg`; report + peak RSS."""
    import dataclasses
    import resource

    from fortezza.site import SiteFolder
    from reconstruct.pipeline import ReconstructConfig, run

    cfg = dataclasses.replace(ReconstructConfig(), dense=dense_cfg)
    t0 = time.perf_counter()
    r = dataclasses.asdict(run(SiteFolder(Path(site)), show_progress=False, config=cfg).summary)
    r["wall_s"] = time.perf_counter() - t0
    r["peak_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    q.put(r)


def bench_dense_site(site_src: Path, size: int) -> Table:
    """SGBM vs PatchMatch on a processed quick sample site (its sparse model reused)."""
    import multiprocessing as mp

    from fortezza.site import SiteFolder
    from reconstruct.dense_types import DenseConfig
    from reconstruct.export import ply_counts
    from sample_site.evaluate_reconstruct import evaluate

    t = Table(
        "Dense + mesh, quick sample site (46 photos) against the true mesh",
        [
            "method",
            "dense s",
            "mesh s",
            "texture s",
            "× SGBM dense+mesh",
            "peak GB",
            "full faces",
            "wall within 2 cm %",
            "surface error median mm",
            "p95 mm",
            "textured %",
        ],
        note="`fortezza reconstruct` of a copy of the processed quick site (images, sfm and scale "
        "reused from it; dense, mesh and texture redone), each method in its own process, then "
        "`sample_site.evaluate_reconstruct` (what `fortezza evaluate` reports).",
    )
    work = Path(tempfile.mkdtemp())
    ctx = mp.get_context("spawn")
    try:
        # today's default (SGBM, 1000 px): the processed site as it is
        acc = evaluate(SiteFolder(site_src))
        r0 = SiteFolder(site_src).read_report("reconstruct")
        if r0 is None:
            raise SystemExit(f"{site_src}: no reports/reconstruct.json (process the site first)")
        sec = r0["seconds"]
        base = sec["dense"] + sec["mesh"]
        t.add(
            f"{r0['dense_method']} 1000 px (processed site)",
            sec["dense"],
            sec["mesh"],
            sec["texture"],
            1.0,
            None,
            r0["mesh_faces_full"],
            100 * acc.get("wall_completeness_2cm", float("nan")),
            1e3 * acc.get("mesh_full_surface_error_median_m", float("nan")),
            1e3 * acc.get("mesh_full_surface_error_p95_m", float("nan")),
            100 * r0["textured_fraction"],
        )
        methods = ["patchmatch"] + (["sgbm"] if size != 1000 and "--dense-all" in sys.argv else [])
        for method in methods:
            dst = work / method
            shutil.copytree(site_src, dst, symlinks=True)
            shutil.rmtree(
                dst / "model" / "dense", ignore_errors=True
            )  # dense, mesh, texture redone
            for f in ("mesh_full.ply", "mesh.glb"):
                (dst / "model" / f).unlink(missing_ok=True)
            q = ctx.Queue()
            p = ctx.Process(
                target=_pipeline, args=(str(dst), DenseConfig(method=method, max_size_px=size), q)
            )
            p.start()
            r = q.get()
            p.join()
            acc = evaluate(SiteFolder(dst))
            sec = r["seconds"]
            tot = sec["dense"] + sec["mesh"]
            t.add(
                f"{method} {size} px",
                sec["dense"],
                sec["mesh"],
                sec["texture"],
                tot / base,
                r["peak_gb"],
                ply_counts(dst / "model" / "mesh_full.ply")[1],
                100 * acc.get("wall_completeness_2cm", float("nan")),
                1e3 * acc.get("mesh_full_surface_error_median_m", float("nan")),
                1e3 * acc.get("mesh_full_surface_error_p95_m", float("nan")),
                100 * r["textured_fraction"],
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return t


def main() -> None:
    main_guard("reconstruct")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    quick = "--quick" in sys.argv
    only_dense = "--only-dense" in sys.argv
    tables = [] if only_dense else [bench_sparse(quick), bench_texture()]
    if "--no-site" not in sys.argv and not only_dense:
        tables += bench_sample_site()
    if "--dense" in sys.argv or only_dense:
        size = (
            int(sys.argv[sys.argv.index("--dense-size") + 1])
            if "--dense-size" in sys.argv
            else 1000
        )
        sceaux = (
            Path(sys.argv[sys.argv.index("--sceaux-site") + 1])
            if "--sceaux-site" in sys.argv
            else None
        )
        if "--no-dense-sceaux" not in sys.argv:
            tables.append(bench_dense_sceaux(size, sceaux))
        site = Path(os.environ.get("FORTEZZA_TEST_SITE_CACHE", "")) / "quick-seed0"
        if "--no-dense-site" not in sys.argv and (site / "model/sparse/images.bin").is_file():
            tables.append(bench_dense_site(site, size))
    # the dense comparison alone goes into its own page (the sparse tables stay as they were)
    write_tables(
        "reconstruct-dense" if only_dense else "reconstruct",
        tables,
        command="python -m bench.reconstruct " + " ".join(a for a in sys.argv[1:]),
        intro="Dense geometry: SGBM + TSDF against the CPU PatchMatch MVS and OpenMVS."
        if only_dense
        else "Sparse step against COLMAP's defaults, texture packing, whole pipeline.",
    )


if __name__ == "__main__":
    main()
