"""Marker maps and crack measures: Fortezza vs the study-style baseline, on the sample site.

Baseline (measured in the same run, on the same photos): the reference study's
pipeline as commonly reproduced — OpenCV ArUco with CORNER_REFINE_SUBPIX, one IPPE
PnP per marker per photo with the calibrated camera, pair distance = distance of the
two marker centres in the camera frame, averaged over the photos (of each distance
group, for the per-distance table).

    python -m bench.markers [--site PATH]   (default: the quick sample site, seed 0)
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import cv2
import numpy as np

from bench.harness import Table, main_guard, write_tables
from fortezza.site import SiteFolder
from overlays.markers.cameras import CameraResolver
from overlays.markers.epoch import _groups
from overlays.markers.io import load_all
from overlays.markers.maps import square_corners
from overlays.markers.measures import crack_frame, true_measure
from overlays.markers.pipeline import run
from reconstruct.detect import detect_markers
from sample_site.evaluate_markers import NOMINAL_DISTANCES_M, evaluate_against, load_truth


def baseline_epoch(site: SiteFolder, epoch: str, resolver: CameraResolver) -> dict:
    """Naive per-photo PnP (SUBPIX corners): per pair, photo distances and camera ranges."""
    cfg = site.load_config()
    sizes = {m.id: m.size_m for m in cfg.markers.list}
    per_pair: dict[str, list[tuple[float, float, np.ndarray]]] = {p.id: [] for p in cfg.pairs}
    for path in site.epoch_photos(epoch):
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            continue
        cal = resolver.resolve(path, img.shape[1], img.shape[0])
        if isinstance(cal, str):
            continue
        poses = {}
        for d in detect_markers(img, cfg.markers.dictionary, refine="subpix"):
            if d.id not in sizes:
                continue
            ok, r, t = cv2.solvePnP(
                square_corners(sizes[d.id]),
                d.corners_px,
                cal.camera_matrix,
                cal.dist_coeffs,
                flags=cv2.SOLVEPNP_IPPE_SQUARE,
            )
            if ok:
                poses[d.id] = (cv2.Rodrigues(r)[0], t.ravel())
        for p in cfg.pairs:
            a, b = p.markers
            if a in poses and b in poses:
                (Ra, ta), (_, tb) = poses[a], poses[b]
                per_pair[p.id].append(
                    (
                        float(np.linalg.norm(tb - ta)) * 1e3,
                        0.5 * float(np.linalg.norm(ta) + np.linalg.norm(tb)),
                        Ra.T @ (tb - ta),
                    )
                )
    return per_pair


def main() -> None:
    main_guard("markers")
    ap = argparse.ArgumentParser()
    ap.add_argument("--site", type=Path, default=None)
    args = ap.parse_args()
    if args.site is None:
        from sample_site.generate import generate_site

        cache = Path(os.environ.get("FORTEZZA_TEST_SITE_CACHE", "/tmp/fortezza-site-cache"))
        site = generate_site(cache / "quick-seed0", preset="quick", seed=0, show_progress=True)
    else:
        site = SiteFolder(args.site)
    cfg = site.load_config()
    truth = load_truth(site)
    ref = site.reference_epoch(cfg)

    t0 = time.perf_counter()
    run(site, force=True, show_progress=False)
    t_ours = time.perf_counter() - t0
    epochs = load_all(site)
    ours = evaluate_against(site, truth, epochs)

    resolver = CameraResolver(site, cfg)
    t0 = time.perf_counter()
    base = {e.epoch: baseline_epoch(site, e.epoch, resolver) for e in epochs}
    t_base = time.perf_counter() - t0
    n_ep = max(len(epochs), 1)

    polylines = {c.id: c.polyline for c in cfg.cracks}
    b_err: dict[float | str, list[float]] = {}
    b_pair: dict[tuple[str, float | str], list[float]] = {}
    b_dd, b_open = [], []
    for e in epochs:
        if e.epoch not in truth:
            continue
        for p in cfg.pairs:
            a, b = p.markers
            obs = base[e.epoch][p.id]
            if not obs or a not in truth[e.epoch]:
                continue
            t_e, t_0 = truth[e.epoch], truth[ref]
            frame = crack_frame(t_0[a], t_0[b], polylines.get(p.crack, ()))
            tm = true_measure(t_e[a], t_e[b], t_0[a], t_0[b], frame)
            mean_all = float(np.mean([o[0] for o in obs]))
            b_err.setdefault("all", []).append(mean_all - tm[0])
            b_pair.setdefault((p.id, "all"), []).append(mean_all - tm[0])
            for g in _groups([(o[1], str(k)) for k, o in enumerate(obs)]):
                nom = min(
                    NOMINAL_DISTANCES_M, key=lambda d, g=g: abs(d - np.median([x for x, _ in g]))
                )
                val = float(np.mean([obs[int(k)][0] for _, k in g])) - tm[0]
                b_err.setdefault(nom, []).append(val)
                b_pair.setdefault((p.id, nom), []).append(val)
            if e.epoch != ref and base[ref][p.id]:
                d0 = float(np.mean([o[0] for o in base[ref][p.id]]))
                b_dd.append(mean_all - d0 - tm[1])
                R_c = frame.R_site_crack.T @ t_0[a][:3, :3]
                v = np.mean([o[2] for o in obs], axis=0) - np.mean(
                    [o[2] for o in base[ref][p.id]], axis=0
                )
                b_open.append(float((R_c @ v)[0] * 1e3 - tm[2]))

    def med(v):
        return float(np.median(np.abs(v))) if v else None

    t1 = Table(
        "Pair distance error by camera distance (|error| median over pairs × epochs, mm)",
        [
            "photos",
            "Fortezza",
            "Fortezza 95 % coverage",
            "baseline (SUBPIX + PnP)",
            "baseline mean error",
            "ratio",
        ],
    )
    for nom in NOMINAL_DISTANCES_M:
        o = ours["distance_by_camera_distance"][f"{nom:g}m"]
        bm = med(b_err.get(nom, []))
        t1.add(
            f"{nom:g} m",
            o["median_abs_error_mm"],
            o["coverage_95"],
            bm,
            float(np.mean(b_err[nom])) if b_err.get(nom) else None,
            (bm / o["median_abs_error_mm"]) if bm and o["median_abs_error_mm"] else None,
        )
    oa = ours["distance_all_photos"]["median_abs_error_mm"]
    ba = med(b_err.get("all", []))
    t1.add(
        "all",
        oa,
        None,
        ba,
        float(np.mean(b_err["all"])) if b_err.get("all") else None,
        (ba / oa) if ba and oa else None,
    )

    t2 = Table(
        "By pair: signed distance error (mm, median over epochs), Fortezza / baseline",
        ["pair", "true mm", *[f"{d:g} m" for d in NOMINAL_DISTANCES_M], "all photos"],
    )
    for p in cfg.pairs:
        rows = [r for r in ours["rows"] if r["pair"] == p.id]
        if not rows:
            continue
        cells = []
        for nom in NOMINAL_DISTANCES_M:
            ev = [g["error_mm"] for r in rows for g in r["by_distance"] if g["nominal_m"] == nom]
            bv = b_pair.get((p.id, nom), [])
            cells.append(f"{np.median(ev):+.2f} / {np.median(bv):+.2f}" if ev and bv else "n.a.")
        ev = [r["distance_error_mm"] for r in rows]
        bv = b_pair.get((p.id, "all"), [])
        cells.append(
            f"{np.median(ev):+.2f} / {np.median(bv):+.2f}" if bv else f"{np.median(ev):+.2f} / n.a."
        )
        t2.add(p.id, float(np.median([r["true_distance_mm"] for r in rows])), *cells)

    def rmse(v):
        return float(np.sqrt(np.mean(np.square(v)))) if v else None

    t3 = Table(
        "Changes against the reference epoch (all pairs × later epochs)",
        ["measure", "Fortezza", "baseline", "target"],
    )
    t3.add("Δ distance RMSE, mm", ours["delta_distance_rmse_mm"], rmse(b_dd), "")
    t3.add("opening change RMSE, mm", ours["opening_change_rmse_mm"], rmse(b_open), "≤ 0.2")
    t3.add("sliding change RMSE, mm", ours["sliding_change_rmse_mm"], None, "")
    t3.add("out-of-plane change RMSE, mm", ours["out_of_plane_change_rmse_mm"], None, "")
    t3.add("rotation error median, deg", ours["rotation_error_deg"]["median"], None, "≤ 0.05")
    t3.add("rotation error max, deg", ours["rotation_error_deg"]["max"], None, "")
    t3.add(
        "rotation about normal max, deg", ours["rotation_error_deg"]["about_normal_max"], None, ""
    )
    t3.add("95 % interval coverage", ours["coverage_95"], None, "≈ 0.95")
    t4 = Table("Time per epoch (s)", ["method", "s / epoch", "epochs"])
    t4.add("Fortezza (detect + BA + registration + measures + per-distance)", t_ours / n_ep, n_ep)
    t4.add("baseline (SUBPIX + PnP per photo)", t_base / n_ep, n_ep)
    write_tables(
        "markers",
        [t1, t2, t3, t4],
        command="python -m bench.markers",
        intro=(
            f"Site: {site.root.name} ({len(epochs)} epochs, reference {ref}); truth from "
            "ground_truth/ via sample_site/evaluate_markers.py. Baseline: SUBPIX corners + "
            "IPPE PnP per photo, averaged over photos (the study-style pipeline)."
        ),
    )


if __name__ == "__main__":
    main()
