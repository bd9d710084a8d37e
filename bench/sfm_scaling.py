"""How the sparse step grows with the number of photos: Fortezza's defaults against
COLMAP's (exhaustive matching, incremental mapping), on the first N survey photos
of the sample site's large preset (flight order: N photos = the survey of a
shorter stretch of the wall).

Each run is a fresh spawned process (its peak memory is its own), one after
another: wall and CPU seconds of the SfM (features + matching + mapping; reading
the photos and the scale are outside the timing), peak resident memory,
registered photos, models, verified pairs, and the scale from the markers
(`reconstruct.scale.estimate_transform`, as the pipeline does) against the true
scale (a similarity of the registered camera centres onto the generator's true
ones). The growth exponent is the least-squares slope of log time against log N
over the sizes measured, nothing extrapolated.

Run: `python -m bench.sfm_scaling --site SITE [--sizes 50,100,200,400]
[--colmap-sizes 50,100] [--work DIR] [--table-only]` (SITE: a generated
`fortezza sample-site --preset large` folder, or its unfinished temporary folder
while the generator is still writing later photos). Each run's figures are kept
in `DIR/<method>-<N>.json`; a run whose file exists is not redone, so the sizes
can be measured in several invocations and `--table-only` writes the table from
what is there.
"""

from __future__ import annotations

# isort: off
import open3d  # noqa: F401  (before pycolmap/cv2, see reconstruct/pipeline.py)

# isort: on
import argparse
import json
import logging
import multiprocessing as mp
import os
import resource
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.harness import Table, main_guard, write_tables
from sample_site.choices import Preset

logger = logging.getLogger("bench.sfm_scaling")

METHODS = ("fortezza", "colmap")


def _survey_names(site: Path, epoch: str, n: int) -> list[str]:
    names = sorted(
        p.relative_to(site / "photos" / epoch).as_posix()
        for p in (site / "photos" / epoch / "survey").glob("*.JPG")
    )
    if len(names) < n:
        raise SystemExit(f"{site}: only {len(names)} survey photos written, {n} wanted")
    return names[:n]


def _true_centres(preset: Preset, seed: int) -> dict[str, np.ndarray]:
    """name under photos/<epoch>/ -> true camera centre (site frame), from the
    generator's own plan (no rendering)."""
    from sample_site.camera import Intrinsics, plan_shots
    from sample_site.generate import PRESETS
    from sample_site.layout import make_layout

    spec = PRESETS[preset]
    shots = plan_shots(
        make_layout(preset, seed),
        survey_cam=("s", Intrinsics.canon(spec.survey_scale)),
        monitor_cam=("m", Intrinsics.canon(spec.monitor_scale)),
    )
    return {s.name: s.T_site_camera[:3, 3] for s in shots if s.epoch == 0}


def _child(
    method: str, site_s: str, work_s: str, n: int, truth: tuple[Preset, int], q: Any
) -> None:
    """One SfM run in its own process; puts its figures on `q`."""
    try:
        q.put(_run(method, Path(site_s), Path(work_s), n, truth))
    except BaseException as e:  # noqa: BLE001  (the parent reports it)
        q.put({"error": f"{type(e).__name__}: {e}"})


def _cpu() -> float:
    return time.process_time()


def _run(
    method: str, site: Path, work: Path, n: int, truth_of: tuple[Preset, int]
) -> dict[str, Any]:
    import pycolmap

    from fortezza.site import SiteFolder
    from reconstruct.images import ImagesConfig, initial_intrinsics, read_photos
    from reconstruct.pipeline import _to_full_resolution
    from reconstruct.scale import ScaleConfig, estimate_transform, umeyama
    from reconstruct.sfm import SfmConfig, run_sfm

    sf = SiteFolder(site)
    cfg = sf.load_config()
    epoch = sf.reference_epoch(cfg)
    photo_dir = site / "photos" / epoch
    names = _survey_names(site, epoch, n)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    res = read_photos(
        [photo_dir / m for m in names], photo_dir, work / "img", ImagesConfig(), show_progress=False
    )
    photos = res.photos
    out: dict[str, Any] = {"method": method, "n": n}
    c0, t0 = _cpu(), time.perf_counter()
    if method == "fortezza":
        K = {p.name: initial_intrinsics(cfg, p) for p in photos}
        r = run_sfm(work, work / "img", photos, K, SfmConfig(), show_progress=False)
        rec = r.reconstruction
        out.update(
            matching=r.matching,
            pairs=r.pairs_verified,
            models=r.n_models,
            split_s={k: round(v, 1) for k, v in r.seconds.items()},
        )
    else:
        db = work / "colmap.db"
        pycolmap.extract_features(db, photo_dir, image_names=names, device=pycolmap.Device.cpu)
        t1 = time.perf_counter()
        pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
        t2 = time.perf_counter()
        (work / "sparse").mkdir()
        models = pycolmap.incremental_mapping(db, photo_dir, work / "sparse")
        t3 = time.perf_counter()
        rec = max(models.values(), key=lambda m: m.num_reg_images())
        d = pycolmap.Database.open(db)
        try:
            pairs = d.num_verified_image_pairs()
        finally:
            d.close()
        out.update(
            matching="exhaustive",
            pairs=pairs,
            models=len(models),
            split_s={
                "features": round(t1 - t0, 1),
                "matching": round(t2 - t1, 1),
                "mapping": round(t3 - t2, 1),
            },
        )
    out["wall_s"] = time.perf_counter() - t0
    out["cpu_s"] = _cpu() - c0
    out["peak_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["registered"] = rec.num_reg_images()
    out["reproj_px"] = rec.compute_mean_reprojection_error()
    # Scale from the markers, as the pipeline's scale step finds it.
    if method == "fortezza":
        _to_full_resolution(rec, {p.name: p for p in photos})
    T = estimate_transform(rec, photo_dir, photos, cfg, ScaleConfig(), show_progress=False)
    truth = _true_centres(*truth_of)
    reg = [rec.image(i) for i in rec.reg_image_ids()]
    src = np.array([im.projection_center() for im in reg])
    dst = np.array([truth[im.name] for im in reg])
    s_true, R, t = umeyama(src, dst, with_scale=True)
    resid = np.linalg.norm(s_true * src @ R.T + t - dst, axis=1)
    out.update(
        scale_source=T.source,
        scale_markers=[m.id for m in T.markers],
        scale_error_pct=100 * (T.scale / s_true - 1),
        scale_sigma_pct=T.scale_error_pct,
        camera_rms_m=float(np.sqrt(np.mean(resid**2))),
    )
    return out


def measure(
    method: str, site: Path, work: Path, n: int, truth: tuple[Preset, int]
) -> dict[str, Any]:
    path = work / f"{method}-{n}.json"
    if path.is_file():
        return json.loads(path.read_text())
    logger.info("%s, %d photos ...", method, n)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(
        target=_child, args=(method, str(site), str(work / f"{method}-{n}"), n, truth, q)
    )
    p.start()
    got = q.get()
    p.join()
    if "error" in got:
        raise SystemExit(f"{method} at {n} photos failed: {got['error']}")
    path.write_text(json.dumps(got, indent=1))
    shutil.rmtree(work / f"{method}-{n}", ignore_errors=True)
    logger.info("%s", got)
    return got


def exponent(rows: list[dict[str, Any]], key: str) -> float | None:
    """Least-squares slope of log(key) on log(n) over the rows (None with < 2)."""
    if len(rows) < 2:
        return None
    x = np.log([r["n"] for r in rows])
    y = np.log([r[key] for r in rows])
    return float(np.polyfit(x, y, 1)[0])


def table(results: dict[str, list[dict[str, Any]]], sizes: list[int]) -> list[Table]:
    t = Table(
        "Sparse SfM against the number of photos (large preset, first N survey photos)",
        [
            "photos",
            "method",
            "matching",
            "wall s",
            "CPU s",
            "× COLMAP CPU",
            "peak GB",
            "registered",
            "models",
            "verified pairs",
            "scale error %",
            "camera RMS mm",
        ],
        note="Scale error: the markers' scale (`estimate_transform`) against the true one "
        "(similarity of the registered camera centres onto the generator's); camera RMS: "
        "residual of that similarity. Times on the shared 2-core machine under other "
        "engineers' load: CPU seconds are the steadier figure.",
    )
    col = {r["n"]: r for r in results.get("colmap", [])}
    for n in sizes:
        for m in METHODS:
            r = next((r for r in results.get(m, []) if r["n"] == n), None)
            if r is None:
                t.add(n, _label(m), "not run", *([None] * 9))
                continue
            base = col.get(n)
            t.add(
                n,
                _label(m),
                r["matching"],
                r["wall_s"],
                r["cpu_s"],
                r["cpu_s"] / base["cpu_s"] if base else None,
                r["peak_mb"] / 1024,
                f"{r['registered']}/{n}",
                r["models"],
                r["pairs"],
                r["scale_error_pct"],
                1000 * r["camera_rms_m"],
            )
    fit = Table(
        "Growth exponent: time ∝ N^k (least squares over the sizes measured)",
        ["method", "sizes measured", "k (CPU s)", "k (wall s)", "k (matching s)", "k (mapping s)"],
    )
    for m in METHODS:
        rows = sorted(results.get(m, []), key=lambda r: r["n"])
        split = [
            {"n": r["n"], "matching": r["split_s"]["matching"], "mapping": r["split_s"]["mapping"]}
            for r in rows
        ]
        fit.add(
            _label(m),
            ", ".join(str(r["n"]) for r in rows) or "none",
            exponent(rows, "cpu_s"),
            exponent(rows, "wall_s"),
            exponent(split, "matching"),
            exponent(split, "mapping"),
        )
    return [t, fit]


def _label(method: str) -> str:
    return "Fortezza" if method == "fortezza" else "COLMAP defaults"


def main() -> None:
    main_guard("sfm_scaling")
    ap = argparse.ArgumentParser()
    ap.add_argument("--site", type=Path, required=True)
    ap.add_argument("--sizes", default="50,100,200,400")
    ap.add_argument("--colmap-sizes", default="50,100")
    ap.add_argument("--work", type=Path, default=Path("/tmp/fortezza-sfm-scaling"))
    ap.add_argument("--preset", default="large", help="the site's sample-site preset")
    ap.add_argument("--seed", type=int, default=0, help="the site's sample-site seed")
    ap.add_argument("--table-only", action="store_true")
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    a.work.mkdir(parents=True, exist_ok=True)
    sizes = [int(v) for v in a.sizes.split(",") if v]
    colmap_sizes = [int(v) for v in a.colmap_sizes.split(",") if v]
    results: dict[str, list[dict[str, Any]]] = {m: [] for m in METHODS}
    for n in sorted(set(sizes) | set(colmap_sizes)):
        for m in METHODS:
            if (m == "fortezza" and n not in sizes) or (m == "colmap" and n not in colmap_sizes):
                continue
            path = a.work / f"{m}-{n}.json"
            if a.table_only:
                if path.is_file():
                    results[m].append(json.loads(path.read_text()))
                continue
            results[m].append(measure(m, a.site, a.work, n, (a.preset, a.seed)))
    cmd = "python -m bench.sfm_scaling " + " ".join(sys.argv[1:])
    write_tables(
        "sfm_scaling",
        table(results, sorted(set(sizes) | set(colmap_sizes))),
        command=cmd,
        intro=f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}; "
        "see docs/reconstruct.md (matching by set size) for what the figures mean.",
    )


if __name__ == "__main__":
    main()
