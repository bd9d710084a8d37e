"""Fine-crack widths: Fortezza vs Kye et al. (2021) on rendered close-ups, and
segmentation F1 on real crack images vs the Otsu baseline.

    python -m bench.cracks            # the study's grid (f = 50/100/135 mm, 0.3–2 m)
    python -m bench.cracks --quick    # f = 50 mm only (a few minutes)
    python -m bench.cracks --profiles # single real profiles only (docs/bench/cracks_profiles.md)
    python -m bench.cracks --segmentation  # real-image segmentation only (docs/bench/cracks_segmentation.md)
    python -m bench.cracks --facade [SITE ...]  # façade crack map on quick sample sites (docs/bench/cracks_facade.md)

Both methods run on the same photos in the same process. Close-ups come from
`sample_site.closeups.render_closeup` (analytic pixel coverage, lens PSF, noise,
JPEG); the real images from ../shared/data (masonry_cracks, crackforest).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from bench.harness import Table, main_guard, write_tables
from overlays.cracks.learned import MODEL_PATH
from overlays.cracks.train import f1_tolerant, real_sets

CANDIDATE_MODELS = {
    "learned, 3-stage cascade (not shipped)": MODEL_PATH.with_name("crack_mlp_cascade.npz"),
}
"""Models trained but not shipped, kept for the side-by-side table."""

#: The study's distances (Kye et al.: 0.2–2 m), from where the panel fits the frame,
#: continued to 4 m to find where each method's 10 % range ends.
GRID = {
    50.0: (0.45, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.5, 3.0, 3.5, 4.0),
    100.0: (0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.5, 3.0, 3.5, 4.0),
    135.0: (1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.5, 3.0, 3.5, 4.0),
}
TILTS_DEG = (0.0, 20.0, 35.0, 45.0)


def closeup_rows(
    grid: dict[float, tuple[float, ...]], tilts: tuple[float, ...]
) -> tuple[list[dict], list[float]]:
    from overlays.cracks.measure import measure_photo
    from overlays.cracks.pipeline import record
    from sample_site.closeups import render_closeup
    from sample_site.evaluate_cracks import score_image

    shots = [(f, d, 0.0) for f, ds in grid.items() for d in ds] + [
        (50.0, 1.0, t) for t in tilts if t
    ]
    rows, times = [], []
    for f, d, t in shots:
        try:
            image, truth = render_closeup(f, d, seed=0, tilt_deg=t)
        except ValueError as e:
            print(f"skip: {e}")
            continue
        t0 = time.perf_counter()
        try:
            m = measure_photo(image, marker_size_mm=40.0)
            rec = record(m, photo="", epoch="", crack="H1", limit_mm=0.3, overlay=None)
        except Exception as e:  # a failed photo is a row with no estimate
            print(f"f={f} d={d} tilt={t}: {e}")
            rec = None
        times.append(time.perf_counter() - t0)
        rows += score_image(image, truth, rec)
        print(
            f"f={f:g} mm, {d:g} m, tilt {t:g}°: {image.shape[1]}×{image.shape[0]} px, {times[-1]:.1f} s",
            flush=True,
        )
    return rows, times


def study_tables(rows: list[dict]) -> list[Table]:
    from sample_site.evaluate_cracks import STUDY_WIDTHS_MM

    tables = []
    for wmm in STUDY_WIDTHS_MM:
        t = Table(
            f"Crack {wmm} mm (fronto-parallel): Fortezza vs Kye et al. 2021",
            [
                "f mm",
                "distance m",
                "GSD mm/px",
                "pixels",
                "Fortezza mm",
                "error %",
                "Kye mm",
                "Kye px",
                "Kye error %",
            ],
        )
        for r in sorted(
            (r for r in rows if r["width_mm"] == wmm and r["tilt_deg"] == 0),
            key=lambda r: (r["focal_mm"], r["distance_m"]),
        ):
            t.add(r["focal_mm"], r["distance_m"], r["gsd_mm_per_px"], r["width_px"], r["estimate_mm"],
                  r["error_pct"], r["baseline_mm"], r["baseline_px"], r["baseline_error_pct"])  # fmt: skip
        tables.append(t)
    return tables


def summary_tables(rows: list[dict], times: list[float]) -> list[Table]:
    from sample_site.evaluate_cracks import STUDY_WIDTHS_MM, summarise

    fronto = [r for r in rows if r["tilt_deg"] == 0]
    s = summarise(fronto)
    t = Table(
        "Effective distance (every shot within 10 % up to it), m",
        ["focal / width", "Fortezza", "Kye et al.", "ratio"],
    )
    for k, v in s["effective_distance_m"].items():
        b = s["baseline_effective_distance_m"][k]
        t.add(k, v, b, v / b if np.isfinite(v) and np.isfinite(b) and b > 0 else float("nan"))
    t.note = "distances tried: " + "; ".join(
        f"f = {f:g} mm: {ds[0]:g}–{ds[-1]:g} m" for f, ds in GRID.items()
    )
    w = Table(
        "Worst |error| by pixels across the crack (all segments, fronto-parallel)",
        ["distances", "pixels across", "Fortezza %", "missed", "Kye et al. %", "Kye missed"],
    )
    for label, sel in (
        ("study, ≤ 2 m", [r for r in fronto if r["distance_m"] <= 2.0]),
        ("all, ≤ 4 m", fronto),
    ):
        for lo, hi in ((3.0, np.inf), (1.5, 3.0), (1.0, 1.5)):
            rs = [r for r in sel if lo <= r["width_px"] < hi]
            if not rs:
                continue

            def worst(k, rs=rs):
                v = [abs(r[k]) for r in rs if np.isfinite(r[k])]
                return max(v) if v else float("nan")

            def missed(k, rs=rs):
                return sum(1 for r in rs if not np.isfinite(r[k]))

            w.add(label, f"{lo:g}–{hi:g}" if np.isfinite(hi) else f"≥ {lo:g}", worst("error_pct"), missed("error_pct"),
                  worst("baseline_error_pct"), missed("baseline_error_pct"))  # fmt: skip
    w.note = (
        f"median measuring time per close-up {np.median(times):.1f} s (Fortezza, whole crack, shared 2-core machine); "
        "missed: segments with no estimate (not found, or the photo refused)"
    )
    o = Table(
        "Oblique photos (f = 50 mm, 1 m): widths on the wall via the marker's homography",
        ["tilt °", "width mm", "pixels", "Fortezza mm", "error %", "Kye mm", "Kye error %"],
    )
    for r in sorted(
        (
            r
            for r in rows
            if r["focal_mm"] == 50.0 and r["distance_m"] == 1.0 and r["width_mm"] in STUDY_WIDTHS_MM
        ),
        key=lambda r: (r["tilt_deg"], r["width_mm"]),
    ):
        o.add(
            r["tilt_deg"],
            r["width_mm"],
            r["width_px"],
            r["estimate_mm"],
            r["error_pct"],
            r["baseline_mm"],
            r["baseline_error_pct"],
        )
    return [t, w, o]


# --- widths on other seeds of the sample site ---------------------------------------

SEED_DISTANCES_M = (1.2, 2.0, 2.5)
SEEDS_DEV = (0, 1, 3)
"""Seeds the local background was developed on (seed 3 showed the bias)."""
SEEDS_HELD_OUT = (2,)
"""Not looked at while fixing."""


def seed_tables() -> list[Table]:
    """Close-up widths (f = 50 mm) per seed of the sample site's panel, the background
    of the whole profile (before) and the background beside the edges (now), on the
    same photos in the same run."""
    import dataclasses

    from fortezza.errors import UserError
    from overlays.cracks.measure import MeasureParams, measure_photo
    from overlays.cracks.pipeline import record
    from sample_site.closeups import render_closeup
    from sample_site.evaluate_cracks import score_image

    now = MeasureParams()
    variants = {"before": dataclasses.replace(now, local_background_px=None), "now": now}
    errs: dict[tuple[str, int, float, float], float] = {}
    px: dict[tuple[float, float], float] = {}
    seeds = SEEDS_DEV + SEEDS_HELD_OUT
    for seed in seeds:
        for d in SEED_DISTANCES_M:
            image, truth = render_closeup(50.0, d, seed=seed)
            for label, params in variants.items():
                try:
                    m = measure_photo(image, marker_size_mm=40.0, params=params)
                    rec = record(m, photo="", epoch="", crack="H1", limit_mm=0.3, overlay=None)
                except UserError as e:
                    print(f"seed {seed}, {d:g} m, {label}: {e}")
                    rec = None
                for r in score_image(image, truth, rec):
                    errs[(label, seed, d, r["width_mm"])] = r["error_pct"]
                    px[(d, r["width_mm"])] = r["width_px"]
            print(f"seed {seed}, {d:g} m done", flush=True)
    widths = sorted({k[3] for k in errs})
    dist = " / ".join(f"{d:g}" for d in SEED_DISTANCES_M)
    t = Table(
        f"Close-up width error % per seed, f = 50 mm at {dist} m: before → now",
        ["width mm", "pixels", *(f"seed {s}" + (" (held out)" if s in SEEDS_HELD_OUT else "")
                                 for s in seeds)],
    )  # fmt: skip

    def cell(label: str, s: int, w: float) -> str:
        v = [errs.get((label, s, d, w), float("nan")) for d in SEED_DISTANCES_M]
        return " / ".join("n.a." if not np.isfinite(e) else f"{e:+.1f}" for e in v)

    for w in widths:
        pix = " / ".join(f"{px.get((d, w), float('nan')):.2f}" for d in SEED_DISTANCES_M)
        t.add(w, pix, *(f"{cell('before', s, w)} → {cell('now', s, w)}" for s in seeds))
    worst = Table(
        "Worst |error| % by pixels across, all seeds and distances",
        ["seeds", "pixels across", "before", "now", "target"],
    )
    for name, group in (("development " + ", ".join(map(str, SEEDS_DEV)), SEEDS_DEV),
                        ("held out " + ", ".join(map(str, SEEDS_HELD_OUT)), SEEDS_HELD_OUT)):  # fmt: skip
        for lo, hi, target in ((3.0, np.inf, "≤ 5"), (1.5, 3.0, "≤ 10")):
            row = []
            for label in variants:
                v = [abs(e) for (lb, s, d, w), e in errs.items() if lb == label and s in group
                     and lo <= px[(d, w)] < hi and np.isfinite(e)]  # fmt: skip
                row.append(max(v) if v else float("nan"))
            worst.add(name, f"≥ {lo:g}" if not np.isfinite(hi) else f"{lo:g}–{hi:g}", *row, target)
    t.note = (
        "before: the bar fitted over the whole profile (MeasureParams.local_background_px=None); "
        "now: refitted on the bar and 3 px beyond 3σ of its edges (the default); classical "
        "segmentation; n.a.: no estimate (the marker not found at 2.5 m on seed 1)"
    )
    return [t, worst]


# --- widths on real single profiles --------------------------------------------------


def _area_deficit_px(values: np.ndarray) -> float:
    """The area-deficit baseline: deficit below a line through the outer quarters,
    divided by the depth of a floor assumed at 10 % of the background."""
    n = values.size
    x = np.arange(n, dtype=float)
    k = max(2, n // 4)
    b1, b0 = np.polyfit(np.r_[x[:k], x[-k:]], np.r_[values[:k], values[-k:]], 1)
    deficit = b0 + b1 * x - values
    c = k + int(np.argmax(deficit[k : n - k]))
    return float(np.sum(deficit[k : n - k]) / (0.9 * (b0 + b1 * c)))


def real_profile_tables() -> list[Table]:
    """The calibrated single-profile model vs the current `bar_width` and the
    area-deficit baseline on the real profiles, held-out split (and development)."""
    from overlays.cracks.calibrate_profiles import is_development, load_profiles
    from overlays.cracks.profile import bar_width
    from overlays.cracks.single import crack_width, load_calibration
    from overlays.cracks.train import default_data_dir

    root = default_data_dir() / "crack_width_profiles"
    if not root.is_dir():
        print(f"skip real profiles: {root} is absent")
        return []
    profiles = load_profiles(root)
    cal = load_calibration()
    t = Table("Crack width on single real profiles (gauge widths, Benz & Rodehorst 2021 data)",
              ["split", "method", "profiles", "answered %", "MAE px", "MAE mm", "within 0.1 mm %",
               "median error px", "±2σ covers gauge %", "ms/profile"])  # fmt: skip
    bands = Table("Calibrated model on the held-out split, by gauge width",
                  ["gauge px", "profiles", "answered %", "MAE px", "median error px", "within 0.1 mm %",
                   "±2σ covers %"])  # fmt: skip

    def stats(est: np.ndarray, sig: np.ndarray, truth: np.ndarray, mmpx: np.ndarray) -> list[float]:
        ok = np.isfinite(est)
        e = (est - truth)[ok]
        cover = (
            float(np.mean(np.abs(e) <= 2 * sig[ok]) * 100)
            if np.isfinite(sig[ok]).any()
            else float("nan")
        )
        return [100 * ok.mean(), np.mean(np.abs(e)), np.mean(np.abs(e) * mmpx[ok]),
                100 * np.mean(np.abs(e) * mmpx[ok] <= 0.1), np.median(e), cover]  # fmt: skip

    for split_name, dev in (("held-out", False), ("development", True)):
        sel = [p for p in profiles if is_development(p.name) == dev]
        truth = np.array([p.width_px for p in sel])
        mmpx = np.array([p.mm_per_px for p in sel])
        methods = {
            "Fortezza calibrated (crack_width)": lambda v: crack_width(v, calibration=cal),
            "current bar_width (floor fitted)": lambda v: bar_width(v),
            "bar_width, background beside the edges": lambda v: bar_width(
                v, local_background_px=3.0
            ),
        }
        for label, fn in methods.items():
            t0 = time.perf_counter()
            res = [fn(p.values) for p in sel]
            ms = 1000 * (time.perf_counter() - t0) / len(sel)
            est = np.array([r.width_px if r.ok else np.nan for r in res])
            sig = np.array([r.sigma_px if r.ok else np.nan for r in res])
            a, mae, mae_mm, within, med, cover = stats(est, sig, truth, mmpx)
            t.add(split_name, label, len(sel), a, mae, mae_mm, within, med, cover, ms)
            if dev or not label.startswith("Fortezza"):
                continue
            for lo, hi in ((0, 0.5), (0.5, 1), (1, 2), (2, 4), (4, 99)):
                m = (truth >= lo) & (truth < hi)
                a, mae, _, within, med, cover = stats(est[m], sig[m], truth[m], mmpx[m])
                bands.add(
                    f"{lo}–{hi}" if hi < 99 else f"≥ {lo}", int(m.sum()), a, mae, med, within, cover
                )
        t0 = time.perf_counter()
        est = np.array([_area_deficit_px(p.values) for p in sel])
        ms = 1000 * (time.perf_counter() - t0) / len(sel)
        a, mae, mae_mm, within, med, _ = stats(est, np.full(len(sel), np.nan), truth, mmpx)
        t.add(split_name, "area deficit, floor at 10 % (baseline)", len(sel), a, mae, mae_mm, within, med,
              "n.a.", ms)  # fmt: skip
    t.note = (
        "split: development when the first byte of SHA-1('<folder>/<file>') is < 128 "
        "(overlays/cracks/calibrate_profiles.py fits the model's priors on those only); "
        f"calibration: {cal.source}; MAE over the answered profiles; σ is the reported 1-σ uncertainty"
    )
    return [t, bands]


# --- segmentation on real images ----------------------------------------------------


def segmentation_table(limit: int | None = None) -> Table | None:
    """Otsu baseline, classical ridge method and the learned classifier, on the
    images held out from the learned model's training (`overlays.cracks.train`)."""
    from overlays.cracks.learned import load_model, segment_learned
    from overlays.cracks.segment import otsu_baseline, segment_cracks
    from overlays.cracks.train import load_pair, split

    sets = real_sets()
    if not sets:
        return None
    model = load_model()
    candidates = {label: load_model(path) for label, path in CANDIDATE_MODELS.items()}
    t = Table("Crack segmentation on real images, held-out half (2 px tolerance, one parameter set)",
              ["data set", "images", "method", "precision", "recall", "F1", "ms/image"])  # fmt: skip
    for name, pairs in sets.items():
        pairs = split(pairs, training=False)
        pairs = pairs[:limit] if limit else pairs
        loaded = [load_pair(pair) for pair in pairs]
        imgs = [im for im, _ in loaded]
        gts = [gt for _, gt in loaded]
        methods = [
            ("Otsu (Kye et al.)", otsu_baseline),
            ("Fortezza ridge (classical)", lambda im: segment_cracks(im).mask),
        ]
        if model is not None:
            methods.append(
                ("Fortezza learned (shipped)", lambda im: segment_learned(im, model).mask)
            )
        for label, m in candidates.items():
            if m is not None:
                methods.append((label, lambda im, m=m: segment_learned(im, m).mask))
        for label, fn in methods:
            t0 = time.perf_counter()
            preds = [fn(im) for im in imgs]
            ms = 1000 * (time.perf_counter() - t0) / len(imgs)
            p, r, f = f1_tolerant(preds, gts)
            t.add(name, len(imgs), label, p, r, f, ms)
    t.note = (
        "held-out images only: those whose SHA-1 of the file name starts with a byte ≥ 128, and uav75's val_img/ "
        "(overlays/cracks/train.py trains on the others); shipped: the one-stage MLP (model/crack_mlp.npz); "
        "cascade: model/crack_mlp_cascade.npz, made by `python -m overlays.cracks.train --out "
        "overlays/cracks/model/crack_mlp_cascade.npz`"
    )
    return t


# --- façade crack map -------------------------------------------------------------------

FACADE_SEEDS = (0, 2)
"""Quick sample sites the façade bench builds when given none (seed 0: development)."""


def facade_sites(paths: list[str]) -> list[Path]:
    """The given sample-site folders, else quick sites of FACADE_SEEDS built (and
    reconstructed) under bench/work/facade (tens of minutes each on 2 cores)."""
    if paths:
        return [Path(p) for p in paths]
    from fortezza.pipeline import StepName, process_site
    from sample_site.generate import generate_site

    out = []
    for seed in FACADE_SEEDS:
        site = generate_site(Path("bench/work/facade") / f"quick-seed{seed}", preset="quick",
                             seed=seed, show_progress=True)  # fmt: skip
        process_site(site, only=[StepName.reconstruct])
        out.append(site.root)
    return out


def facade_table(paths: list[str]) -> Table:
    """The map against the through crack, per site, with the same segmented photos
    merged without the photos' vote (one photo suffices) and without the crease test."""
    import dataclasses

    from fortezza.site import SiteFolder
    from overlays.cracks.crackmap import CrackMap, build_map, run, segment_site
    from overlays.cracks.mapping import CrackMapConfig, MeshRays
    from overlays.missions.safety import load_site_mesh
    from sample_site.evaluate_crackmap import TOLERANCE_M, score, through_crack

    t = Table(
        "Façade crack map vs the through crack (quick sample site)",
        ["site", "merging", "recall of the crack's length", "false m per 10 m²", "mapped m",
         "covered wall m²", "width / true median", "photos", "s"],
    )  # fmt: skip
    base = CrackMapConfig()
    variants = [
        ("Fortezza: ≥ 3 photos agree, off creases and lines along them", base),
        ("before: no test of lines along creases", dataclasses.replace(base, shadow_m=0.0)),
        ("one photo suffices (no vote)", dataclasses.replace(base, min_views=1, min_agreement=0.0)),
        ("vote, no crease tests", dataclasses.replace(base, crease_deg=90.0)),
    ]
    for root in facade_sites(paths):
        site = SiteFolder(root)
        t0 = time.perf_counter()
        run(site, show_progress=False)
        first = time.perf_counter() - t0
        seg = segment_site(site, base, show_progress=False)
        V, F, _ = load_site_mesh(site)
        mesh = MeshRays(V, F)
        truth, gap = through_crack(site)
        label = f"{root.name}"
        for name, cfg in variants:
            t1 = time.perf_counter()
            b = build_map(seg.views, seg.posed, mesh, cfg)
            cmap = CrackMap(epoch=seg.epoch, segmentation="", cracks=b.cracks,
                            photos=tuple(v.name for v in seg.views), covered_wall_m2=b.covered_wall_m2,
                            n_dropped_straight=b.n_dropped_straight)  # fmt: skip
            r = score(cmap, truth, gap)
            secs = first if cfg is base else time.perf_counter() - t1
            t.add(label, name, r["recall_through_crack"], r["false_m_per_10m2"], r["mapped_m"],
                  r["covered_wall_m2"], r["width_ratio_median"], len(seg.views), secs)  # fmt: skip
    t.note = (
        f"tolerance {TOLERANCE_M * 100:g} cm (3D); targets: recall ≥ 0.80, ≤ 0.5 m of false crack per "
        "10 m² of covered wall (wall seen by ≥ 3 photos, the vote's minimum); the through crack's truth "
        "stops at the wall's top (6.5 m); the rows of a site merge the same "
        "segmented photos (learned model); s: the step's wall time (segmentation included when not "
        "cached) for the first row, the merging alone for the others; seed 0 is the development site "
        "(the options were chosen on it, shadow_m = 0.5 m among them), seed 2 is held out"
    )
    return t


def main() -> None:
    main_guard("cracks")
    if "--facade" in sys.argv:
        paths = [a for a in sys.argv[1:] if not a.startswith("--")]
        write_tables("cracks_facade", [facade_table(paths)],
                     command="python -m bench.cracks --facade " + " ".join(paths),
                     intro="Façade crack map on quick sample sites, against the through crack.")  # fmt: skip
        return
    if "--segmentation" in sys.argv:
        seg = segmentation_table()
        write_tables("cracks_segmentation", [seg] if seg else [], command="python -m bench.cracks --segmentation",
                     intro="Crack segmentation on real images, held-out images only.")  # fmt: skip
        return
    if "--seeds" in sys.argv:
        write_tables("cracks_seeds", seed_tables(), command="python -m bench.cracks --seeds",
                     intro="Close-up widths on other seeds of the sample site's panel.")  # fmt: skip
        return
    if "--profiles" in sys.argv:
        write_tables("cracks_profiles", real_profile_tables(), command="python -m bench.cracks --profiles",
                     intro="Crack widths on single real grey-value profiles (crack_width_profiles).")  # fmt: skip
        return
    quick = "--quick" in sys.argv
    grid = {50.0: GRID[50.0]} if quick else GRID
    seg = segmentation_table()
    if seg is not None:
        seg.print()
    rows, times = closeup_rows(grid, TILTS_DEG)
    tables = study_tables(rows) + summary_tables(rows, times)
    if seg is not None:
        tables.append(seg)
    cmd = "python -m bench.cracks" + (" --quick" if quick else "")
    write_tables("cracks", tables, command=cmd, intro=(__doc__ or "").split("\n\n")[0])


if __name__ == "__main__":
    main()
