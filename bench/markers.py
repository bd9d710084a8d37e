"""Marker maps and crack measures: Fortezza vs the study-style baseline, on the sample site.

Baseline (measured in the same run, on the same photos): the reference study's
pipeline as commonly reproduced — OpenCV ArUco with CORNER_REFINE_SUBPIX, one IPPE
PnP per marker per photo with the calibrated camera, pair distance = distance of the
two marker centres in the camera frame, averaged over the photos (of each distance
group, for the per-distance table).

    python -m bench.markers [--site PATH]   (default: the quick sample site, seed 0)
    python -m bench.markers --renders 5     (independent exact renders, 5 seeds)

`--renders N` uses an independent scene instead of the sample site: the study's
geometry (Canon EOS M at half resolution, 2592×1728, f = 24 mm; three pairs of 0.1 m
markers; 6 photos each at 3, 6.5 and 9 m over ±30°), each photo drawn by the exact
renderer of tests/reconstruct/test_detect.py (area coverage 6×6, Gaussian blur
0.5–0.8 px, noise, sRGB, JPEG q92), so that the truth is exact.
"""

from __future__ import annotations

import argparse
import inspect
import os
import time
from pathlib import Path

import cv2
import numpy as np

from bench.harness import Table, main_guard, write_tables
from fortezza.site import SiteFolder
from overlays.markers.cameras import CameraResolver
from overlays.markers.epoch import distance_groups
from overlays.markers.io import load_all
from overlays.markers.maps import square_corners
from overlays.markers.measures import crack_frame, true_measure
from overlays.markers.pipeline import run
from reconstruct.detect import detect_markers
from sample_site.evaluate_markers import (
    NOMINAL_DISTANCES_M,
    detector_size_bias,
    evaluate_against,
    load_truth,
)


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


def render_study(seed: int) -> dict:
    """One seed of the independent render study: errors and σ, ours and baseline."""
    from overlays.markers.calibrate import from_colmap
    from overlays.markers.epoch import by_distance
    from overlays.markers.maps import build_map, make_T
    from overlays.markers.observe import ImageObservations
    from tests.reconstruct.test_detect import pose_homography, render_markers

    W, H = 2592, 1728
    f = 24 / 22.3 * W
    cal = from_colmap("PINHOLE", (f, f, W / 2, H / 2), W, H, "render")
    R_wall = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    centres = {
        27: (0, 1.5),
        20: (0.35, 1.55),
        38: (0.2, 2.2),
        23: (0.5, 2.15),
        3: (-0.3, 1.0),
        4: (0.05, 0.95),
    }

    def T_site_marker(mid):
        return make_T(R_wall, np.array([centres[mid][0], 0, centres[mid][1]]))

    rng = np.random.default_rng(seed)
    images, base = [], {}
    t_ours = t_base = 0.0
    for dist in NOMINAL_DISTANCES_M:
        for k in range(6):
            yaw = np.radians(np.linspace(-30, 30, 6)[k] + rng.uniform(-3, 3))
            tgt = np.array([0.1, 0, 1.6]) + rng.normal(0, 0.05, 3)
            c = np.array(
                [tgt[0] + dist * np.sin(yaw), -dist * np.cos(yaw), rng.uniform(1.45, 1.75)]
            )
            z = (tgt - c) / np.linalg.norm(tgt - c)
            x = np.cross(z, [0, 0, 1.0])
            x /= np.linalg.norm(x)
            R = np.array([x, np.cross(z, x), z])
            T = make_T(R, -R @ c)
            ms = [
                (
                    m,
                    pose_homography(
                        cal.camera_matrix,
                        (T @ T_site_marker(m))[:3, :3],
                        (T @ T_site_marker(m))[:3, 3],
                        0.1,
                    ),
                )
                for m in centres
            ]
            img = render_markers(
                (H, W),
                ms,
                ss=6,
                blur_px=rng.uniform(0.5, 0.8),
                noise=0.006,
                seed=int(rng.integers(1e9)),
                jpeg_quality=92,
                background=0.25,
            )
            t0 = time.perf_counter()
            dets = detect_markers(
                img, "DICT_4X4_50", camera_matrix=cal.camera_matrix, dist_coeffs=cal.dist_coeffs
            )
            images.append(
                ImageObservations(
                    name=f"{dist}_{k}", calib=cal, detections={d.id: d for d in dets if d.refined}
                )
            )
            t_ours += time.perf_counter() - t0
            t0 = time.perf_counter()
            poses = {}
            for d in detect_markers(img, "DICT_4X4_50", refine="subpix"):
                ok, r, t = cv2.solvePnP(
                    square_corners(0.1),
                    d.corners_px,
                    cal.camera_matrix,
                    cal.dist_coeffs,
                    flags=cv2.SOLVEPNP_IPPE_SQUARE,
                )
                poses[d.id] = t.ravel()
            base[(dist, k)] = poses
            t_base += time.perf_counter() - t0
    t0 = time.perf_counter()
    sizes = dict.fromkeys(centres, 0.1)
    mmap = build_map(images, sizes)
    rows = []
    for a, b in ((27, 20), (38, 23), (3, 4)):
        true = float(np.linalg.norm(T_site_marker(a)[:3, 3] - T_site_marker(b)[:3, 3])) * 1e3
        bd = by_distance(images, mmap, (a, b), sizes)
        for g in bd:
            if g["distance_mm"] is None:
                continue
            nom = min(NOMINAL_DISTANCES_M, key=lambda d, g=g: abs(d - g["distance_m"]))
            bl = [
                np.linalg.norm(p[a] - p[b]) * 1e3
                for (dd, _), p in base.items()
                if dd == nom and a in p and b in p
            ]
            rows.append(
                {
                    "pair": f"{a}-{b}",
                    "nominal": nom,
                    "err": g["distance_mm"] - true,
                    "z": (g["distance_mm"] - true) / g["distance_sigma_mm"],
                    "base_err": float(np.mean(bl)) - true if bl else None,
                }
            )
    t_ours += time.perf_counter() - t0
    return {"rows": rows, "t_ours": t_ours, "t_base": t_base}


def tone_table(n_images: int = 4) -> Table:
    """Size bias of the edge-fitted squares on exact renders through five tone
    curves (markers of 24–90 px), with sRGB alone and with the curve measured by
    `reconstruct.detect.estimate_response` on the same images."""
    from reconstruct.detect import aruco_dictionary, estimate_response
    from tests.reconstruct.test_detect import _size_ratio, true_corners
    from tests.reconstruct.test_detect_tone import CURVES, _srgb, _u8, _views

    curves = dict(CURVES)
    curves["srgb+contrast 0.08"] = lambda x: _u8(
        (lambda s: s + 0.08 * s * (1 - s) * (2 * s - 1))(_srgb(x))
    )
    curves["filmic (tanh)"] = lambda x: _u8(np.tanh(2.2 * _srgb(x) - 1.1) / np.tanh(1.1) / 2 + 0.5)
    t = Table(
        f"Exact renders ({n_images} images × 8 markers of 26–92 px, blur 0.6 px, JPEG q92): "
        "size bias of markers under 40 px (%) by the camera's tone curve",
        ["tone curve", "measured response", "edge shift left, px", "sRGB only", "measured curve"],
    )
    for name, enc in curves.items():
        views = _views(enc, n_images)
        dets = [(img, detect_markers(img, "DICT_4X4_50"), None, None) for img, _ in views]
        est = estimate_response(dets, aruco_dictionary("DICT_4X4_50"), edge_floor_px=0.045)
        bias = []
        for c in (0.0, est.response):
            e = []
            for img, truth in views:
                for d in detect_markers(img, "DICT_4X4_50", response=c):
                    tc = true_corners(truth[d.id])
                    if d.refined and np.linalg.norm(tc[1] - tc[0]) < 40:
                        e.append(_size_ratio(d.corners_px, tc) - 1)
            bias.append(100 * float(np.mean(e)))
        t.add(
            name,
            est.response.label,
            f"{est.edge_shift_px:+.4f} ± {est.edge_shift_se_px:.4f}",
            f"{bias[0]:+.3f}",
            f"{bias[1]:+.3f}",
        )
    return t


def main_renders(n: int) -> None:
    results = [render_study(seed) for seed in range(n)]
    rows = [r for res in results for r in res["rows"]]
    t = Table(
        f"Independent renders ({n} seeds × 3 pairs of 0.1 m markers): pair distance error by camera distance, mm",
        [
            "photos",
            "Fortezza |error| median",
            "Fortezza mean error",
            "95 % coverage",
            "baseline |error| median",
            "baseline mean error",
            "ratio",
        ],
    )
    for nom in NOMINAL_DISTANCES_M:
        sel = [r for r in rows if r["nominal"] == nom]
        e = [r["err"] for r in sel]
        b = [r["base_err"] for r in sel if r["base_err"] is not None]
        mo, mb = float(np.median(np.abs(e))), float(np.median(np.abs(b))) if b else None
        t.add(
            f"{nom:g} m",
            mo,
            float(np.mean(e)),
            float(np.mean([abs(r["z"]) < 1.96 for r in sel])),
            mb,
            float(np.mean(b)) if b else None,
            mb / mo if mb else None,
        )
    t2 = Table("Time per 18-photo epoch (s, detection + map)", ["method", "s / epoch"])
    t2.add("Fortezza (edges + BA + per-distance)", float(np.mean([r["t_ours"] for r in results])))
    t2.add("baseline (SUBPIX + PnP per photo)", float(np.mean([r["t_base"] for r in results])))
    write_tables(
        "markers_renders",
        [t, t2],
        command=f"python -m bench.markers --renders {n}",
        intro="Exact renders of the study's geometry (see bench/markers.py); no sample site needed.",
    )


WORLD_VARIANTS: dict[str, list[dict]] = {
    # reported (seed 0, never looked at while developing)
    "responses": [
        {"response": r}
        for r in ("linear", "srgb", "gamma 1.8", "gamma 2.6", "filmic", "srgb+contrast")
    ],
    "conditions": [
        {"psf": "soft"},
        {"psf": "defocus"},
        {"noise": 0.015},
        {"jpeg": 75},
        {"response": "linear", "jpeg": None},
        {"response": "linear", "declared": "linear"},
    ],
    "half resolution": [{"response": r, "scale": 0.5} for r in ("linear", "srgb", "filmic")],
    "geometry": [{"heights": (0.6, 3.0)}],
}
"""The plane-pair world's variants of `--world` (tests/overlays/markers/world.py), at
the study camera's resolution unless `scale`; "geometry": camera heights 0.6–3 m
instead of 1.4–1.8 m. Development uses seed 1 (`--only responses:1 geometry:0 'half
resolution:1' 'half resolution:2' --seed 1`, docs/bench/markers_world_s1.md); the
report is seed 0."""


def world_row(root: Path, spec: dict, seed: int) -> dict:
    """Render one variant, run the markers step and the per-photo PnP baseline on it."""
    from overlays.markers.measures import CHANGE_SIGMA_SCALE
    from tests.overlays.markers.world import DISTANCES_M, Variant, evaluate, make_world, nominal

    spec = dict(spec)
    declared = spec.pop("declared", None)
    v = Variant(seed=seed, **spec)
    t0 = time.perf_counter()
    world = make_world(root, v, response=declared)
    t_render = time.perf_counter() - t0
    t0 = time.perf_counter()
    run(world.site, force=True, show_progress=False)
    t_ours = time.perf_counter() - t0
    sc = evaluate(world)
    cfg = world.site.load_config()
    resolver = CameraResolver(world.site, cfg)
    t0 = time.perf_counter()
    base = {e: baseline_epoch(world.site, e, resolver) for e in world.truth}
    t_base = time.perf_counter() - t0
    from tests.overlays.markers.world import CRACK, EPOCHS

    ref = EPOCHS[0]
    b_dist: dict[float, list[float]] = {}
    b_open: list[float] = []
    t_0 = world.truth[ref]
    for e, per_pair in base.items():
        t_e = world.truth[e]
        for p in cfg.pairs:
            a, b = p.markers
            frame = crack_frame(t_0[a], t_0[b], CRACK)
            tm = true_measure(t_e[a], t_e[b], t_0[a], t_0[b], frame)
            obs = per_pair[p.id]
            for nom in DISTANCES_M:
                sel = [o[0] for o in obs if nominal(o[1]) == nom]
                if sel:
                    b_dist.setdefault(nom, []).append(float(np.mean(sel)) - tm[0])
            if e != ref and obs and base[ref][p.id]:
                R_c = frame.R_site_crack.T @ t_0[a][:3, :3]
                dv = np.mean([o[2] for o in obs], axis=0) - np.mean(
                    [o[2] for o in base[ref][p.id]], axis=0
                )
                b_open.append(float((R_c @ dv)[0] * 1e3 - tm[2]))
    from overlays.markers.io import load_all, load_epoch

    tone = load_epoch(world.site, ref).tone or {}
    # every change with its error, σ and the σ of the response's scale change, and
    # each epoch's edge shifts: what the σ model is checked (and fitted, on dev) with
    changes, tones = [], {}
    for rec in load_all(world.site):
        tones[rec.epoch] = {
            k: (rec.tone or {}).get("*", next(iter((rec.tone or {}).values()), {})).get(k)
            for k in ("label", "source", "edge_shift_px", "edge_shift_se_px",
                      "edge_shift_se_photos_px", "photo_spread_px", "edge_shift_se_mix_px",
                      "change_shift_sigma_px")
        }  # fmt: skip
        if rec.epoch == ref or rec.status != "ok":
            continue
        centers = {mk.id: mk.center_site_m for mk in rec.markers}
        for p in rec.pairs:
            if p.opening_mm is None or p.crack_frame is None:
                continue
            a, b = p.markers
            frame = crack_frame(t_0[a], t_0[b], CRACK)
            tm = true_measure(world.truth[rec.epoch][a], world.truth[rec.epoch][b], t_0[a], t_0[b], frame)  # fmt: skip
            got = [p.delta_distance_mm, p.opening_mm, p.sliding_mm, p.out_of_plane_mm,
                   *(p.rotation_deg or (np.nan,) * 3)]  # fmt: skip
            sig = [p.delta_distance_sigma_mm, *(p.displacement_sigma_mm or (np.nan,) * 3),
                   *(p.rotation_sigma_deg or (np.nan,) * 3)]  # fmt: skip
            R = np.column_stack(
                [p.crack_frame.opening, p.crack_frame.sliding, p.crack_frame.normal]
            )
            changes.append(
                {
                    "epoch": rec.epoch,
                    "pair": p.id,
                    "err": [float(g - t) for g, t in zip(got, tm[1:], strict=True)],
                    "sigma": [float(x) for x in sig],
                    "scale_sigma": p.scale_change_sigma or 0.0,
                    "distance_mm": p.distance_mm,
                    "v_crack_mm": [float(x) for x in R.T @ (centers[b] - centers[a]) * 1e3],
                }
            )
    sigma0 = [load_epoch(world.site, e).sigma0 or float("nan") for e in world.truth]
    t_ref = next(iter(tone.values()), {})
    rot = np.abs(np.array(sc.rotation_deg))
    size = np.array(sc.rotation_size)
    rz = np.abs(np.array(sc.change_z))
    # per pair-epoch: Δd, opening, sliding, out-of-plane, rotation about the same 3 axes
    cz = np.array(sc.change_z).reshape(-1, 7)
    rot_sigma = np.abs(np.array(sc.rotation_deg).reshape(-1, 3) / cz[:, 4:])
    return {
        "variant": v.name + (f", declared {declared}" if declared else ""),
        "dist": {n: float(np.median(np.abs(x))) for n, x in sc.distance_mm.items()},
        "dist_base": {n: float(np.median(np.abs(x))) for n, x in b_dist.items()},
        "cover_dist": float(np.mean(np.abs(np.concatenate(list(sc.distance_z.values()))) < 1.96)),
        "cover_change": float(np.mean(rz < 1.96)),
        "open": float(np.sqrt(np.mean(np.square(sc.opening_mm)))),
        "open_base": float(np.sqrt(np.mean(np.square(b_open)))) if b_open else None,
        "rot01": float(rot[size == 0.1].max()),
        "rot02": float(rot[size == 0.2].max()),
        "rot_deg": [float(x) for x in sc.rotation_deg],
        "rot_sigma_deg": [float(x) for x in rot_sigma.ravel()],
        "rot_size": [float(x) for x in sc.rotation_size],
        "change_z": [float(x) for x in sc.change_z],
        "distance_z": [float(x) for x in np.concatenate(list(sc.distance_z.values()))],
        "sigma0": [float(x) for x in sigma0],
        "change_sigma_scale": CHANGE_SIGMA_SCALE,
        "changes": changes,
        "tones": tones,
        "response": f"{t_ref.get('label', '?')} ({t_ref.get('source', '?')})",
        "warnings": sorted({w for w in sc.warnings if "response" in w or "fit" in w}),
        "t_render": t_render,
        "t_ours": t_ours / len(world.truth),
        "t_base": t_base / len(world.truth),
    }


def _world_row_path(workdir: Path, group: str, k: int, seed: int) -> Path:
    return workdir / f"row_{group.replace(' ', '_')}_{k}_s{seed}.json"


def main_world(
    groups: list[str],
    seed: int,
    workdir: Path,
    *,
    redo: bool = False,
    only: list[str] | None = None,
    suffix: str = "",
) -> None:
    """Run the variant groups, one variant after another (each variant's row kept as
    workdir/row_<group>_<k>_s<seed>.json, so an interrupted run resumes where it
    stopped unless `redo`), and write one table of every row found there, in
    WORLD_VARIANTS order. `only`: run just these variants ("group:k")."""
    import json
    import shutil

    workdir.mkdir(parents=True, exist_ok=True)
    for g in groups:
        for k, spec in enumerate(WORLD_VARIANTS[g]):
            out = _world_row_path(workdir, g, k, seed)
            if (out.is_file() and not redo) or (only and f"{g}:{k}" not in only):
                continue
            root = workdir / f"{g.replace(' ', '_')}_{k}_s{seed}"
            if root.exists():
                shutil.rmtree(root)
            r = world_row(root, spec, seed)
            r["group"] = g
            print({k: v for k, v in r.items() if not isinstance(v, list | dict)}, flush=True)  # noqa: T201
            out.write_text(json.dumps(r))
            shutil.rmtree(root)
    rows = []
    for g in WORLD_VARIANTS:
        for k in range(len(WORLD_VARIANTS[g])):
            f = _world_row_path(workdir, g, k, seed)
            if f.is_file():
                r = json.loads(f.read_text())
                r["dist"] = {float(k): v for k, v in r["dist"].items()}
                r["dist_base"] = {float(k): v for k, v in r["dist_base"].items()}
                rows.append(r)
    n_all = sum(len(v) for v in WORLD_VARIANTS.values())
    from overlays.markers.measures import CHANGE_SIGMA_SCALE

    t = Table(
        f"Plane-pair world (seed {seed}; 3 pairs × 4 epochs, 18 photos per epoch; "
        f"{len(rows)} of {n_all} variants): Fortezza / per-photo PnP (SUBPIX + IPPE) "
        "in the same run",
        [
            "variant",
            "response used (source)",
            "3 m |err| median, mm",
            "6.5 m",
            "9 m",
            "opening-change RMSE, mm",
            "95 % coverage: distances / changes",
            "rotation max 0.1 m pairs: in-plane / normal axis, °",
            "0.2 m pair, °",
            "0.1 m in-plane rotation: σ median / error RMS, °",
            "σ0",
            "targets missed",
            "s / epoch (ours / PnP)",
        ],
    )

    def pair(a: float | None, b: float | None) -> str:
        return f"{a:.3f} / {b:.2f}" if a is not None and b is not None else "n.a."

    for r in rows:
        cz = np.abs(np.array(r["change_z"]))
        # rows run before CHANGE_SIGMA_SCALE carry the unscaled σ (scale 1)
        run_scale = r.get("change_sigma_scale", 1.0)
        cover_now = float(np.mean(cz * run_scale / CHANGE_SIGMA_SCALE < 1.96))
        cover = f"{r['cover_dist']:.2f} / {r['cover_change']:.2f}"
        if run_scale != CHANGE_SIGMA_SCALE:
            cover += f" (σ × {CHANGE_SIGMA_SCALE:g}: {cover_now:.2f})"
        rot = np.abs(np.array(r["rot_deg"])).reshape(-1, 3)
        rsig = np.array(r["rot_sigma_deg"]).reshape(-1, 3) * CHANGE_SIGMA_SCALE / run_scale
        small = np.array(r["rot_size"]).reshape(-1, 3)[:, 0] == 0.1
        missed = [
            name
            for name, ok in (
                ("3 m", r["dist"].get(3.0, np.inf) <= 0.2),
                ("9 m", r["dist"].get(9.0, np.inf) <= 0.5),
                ("opening", r["open"] <= 0.2),
                ("coverage dist.", 0.90 <= r["cover_dist"] <= 0.98),
                ("coverage changes", 0.90 <= cover_now <= 0.98),
                (
                    "vs PnP",
                    all(
                        r["dist"].get(n, np.inf) < r["dist_base"].get(n, np.inf)
                        for n in (3.0, 6.5, 9.0)
                    )
                    and r["open"] < (r["open_base"] or np.inf),
                ),
                ("rotation 0.1 m", r["rot01"] <= 0.05),
                ("rotation 0.2 m", r["rot02"] <= 0.05),
            )
            if not ok
        ]
        t.add(
            r["variant"],
            r["response"],
            *(pair(r["dist"].get(n), r["dist_base"].get(n)) for n in (3.0, 6.5, 9.0)),
            pair(r["open"], r["open_base"]),
            cover,
            f"{rot[small, :2].max():.3f} / {rot[small, 2].max():.3f}",
            f"{r['rot02']:.3f}",
            f"{np.median(rsig[small, :2]):.3f} / {np.sqrt(np.mean(rot[small, :2] ** 2)):.3f}",
            f"{np.median(r['sigma0']):.2f}",
            ", ".join(missed) or "none",
            f"{r['t_ours']:.1f} / {r['t_base']:.1f}",
        )
    notes = Table("Warnings the step gave, by variant", ["variant", "warning"])
    for r in rows:
        for w in r["warnings"]:
            notes.add(r["variant"], w)
    write_tables(
        f"markers_world_s{seed}{suffix}",
        [t, notes] if notes.rows else [t],
        command=" ".join(
            [
                "python -m bench.markers --world",
                *(repr(g) for g in groups),
                f"--seed {seed}",
                *([f"--suffix {suffix}"] if suffix else []),
            ]
        ),
        intro=(
            "An independent plane-pair world (tests/overlays/markers/world.py): exact "
            "area-sampled renders of two 0.1 m and one 0.2 m ArUco pairs across one crack, "
            "known opening/sliding/rotation per epoch, the Canon EOS M at 24 mm "
            "(5184×3456, or half), through several camera responses, PSFs, noise levels "
            "and JPEG qualities. Each cell: Fortezza / per-photo PnP. Seed 1 is the "
            "development seed, seed 0 the report. A row run before the changes' σ was "
            "scaled (overlays.markers.measures.CHANGE_SIGMA_SCALE) shows the changes' "
            "coverage as run and, in brackets, the same errors over the scaled σ (what "
            "the code reports now); 'targets missed' judges the latter. The targets of "
            "issue #14 apply at the study's resolution (1×)."
        ),
    )


TILT_CORNER_SIGMA_PX = 0.041
"""Effective corner σ behind the tilt errors of the plane-pair world's dev seed (1):
the 0.1 m pairs' in-plane rotation-change errors (RMS 0.018°) over what 0.03 px
predicts for its geometry (0.0133°), × 0.03 px; the JPEG floor is 0.045 px."""


def tilt_sigma_deg(
    cams: list[np.ndarray], K: np.ndarray, T_site_marker: np.ndarray, size_m: float, sc: float
) -> np.ndarray:
    """σ (°) of one marker's rotation about its x (horizontal), y (vertical) and z
    (normal) axes from its four corners in these photos (T_cam_site, cameras held
    fixed, the marker's position free), corner σ `sc` px: the Fisher information of
    the 6-DoF pose."""
    from overlays.markers.maps import rodrigues

    X = square_corners(size_m)

    def proj(x: np.ndarray) -> np.ndarray:
        T = T_site_marker.copy()
        T[:3, :3] = T_site_marker[:3, :3] @ rodrigues(x[:3])[0]
        T[:3, 3] += x[3:]
        P = np.concatenate(
            [(Tc[:3, :3] @ (T[:3, :3] @ X.T + T[:3, 3:]) + Tc[:3, 3:]).T for Tc in cams]
        )
        uv = P @ K.T
        return (uv[:, :2] / uv[:, 2:]).ravel()

    J = np.empty((8 * len(cams), 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = 1e-7
        J[:, k] = (proj(e) - proj(-e)) / 2e-7
    return np.degrees(np.sqrt(np.diag(np.linalg.inv(J.T @ J))[:3])) * sc


def main_change_mc(trials: int, corner_sigma_px: float = 0.04) -> None:
    """Is the changes' σ propagated right? The plane-pair world's geometry (camera
    poses and noise drawn per trial, seeds 1000 + trial; 4 epochs of 18 photos),
    every corner drawn exactly from the covariance the adjustment is given
    (σ = corner_sigma_px·√(50/side) under 50 px; no rendering), each epoch measured
    by `measure_epoch` (per-distance maps left out); each change component's RMS
    error over its σ against the unit-weight covariance (the step reports
    (0.5·1.6·σ0)² of it): 1 when the propagation is right."""
    import overlays.markers.epoch as epoch_mod
    from fortezza.config import save_config
    from overlays.markers.calibrate import from_colmap
    from overlays.markers.maps import SIGMA0_INFLATION, project
    from overlays.markers.measures import CHANGE_SIGMA_SCALE
    from overlays.markers.observe import EpochObservations, ImageObservations
    from reconstruct.refine import MarkerDetection
    from tests.overlays.markers.world import (
        CRACK,
        EPOCHS,
        MARKERS,
        Variant,
        camera_matrix,
        camera_poses,
        marker_poses,
        site_config,
    )

    epoch_mod.by_distance = lambda *a, **k: ()  # type: ignore[assignment]
    root = Path("/tmp/fortezza-markers-change-mc")
    root.mkdir(parents=True, exist_ok=True)
    site = SiteFolder(root)
    v = Variant(scale=0.5)
    cfg = site_config(v)
    save_config(cfg, site.config_path)
    K, W, H = camera_matrix(v.scale)
    calib = from_colmap("PINHOLE", (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5), W, H, "exact")
    z: list[np.ndarray] = []
    for t in range(trials):
        ref_map = None
        truth0 = marker_poses(0)
        for e, ep in enumerate(EPOCHS):
            rng = np.random.default_rng([1000 + t, e])
            poses = marker_poses(e)
            ims = []
            for name, Tcs in camera_poses(rng, 6):
                dets = {}
                for mid, T in poses.items():
                    P = square_corners(MARKERS[mid][2]) @ T[:3, :3].T + T[:3, 3]
                    uv = project(P @ Tcs[:3, :3].T + Tcs[:3, 3], calib.camera_matrix, calib.dist_coeffs)  # fmt: skip
                    side = float(np.mean(np.linalg.norm(uv - np.roll(uv, -1, 0), axis=1)))
                    sig = corner_sigma_px * np.sqrt(max(1.0, 50.0 / side))
                    dets[mid] = MarkerDetection(
                        id=mid,
                        corners_px=uv + rng.normal(0, sig, uv.shape),
                        corners_cov8_px2=np.eye(8) * sig**2,
                        refined=True,
                    )
                ims.append(ImageObservations(name=name, calib=calib, detections=dets))
            obs = EpochObservations(epoch=ep, n_images=len(ims), images=ims)
            rec, smap = epoch_mod.measure_epoch(site, cfg, obs, reference=ref_map, is_reference=e == 0)  # fmt: skip
            if e == 0:
                ref_map = smap
                continue
            unit = CHANGE_SIGMA_SCALE * SIGMA0_INFLATION * float(rec.sigma0 or 1.0)
            for pr in rec.pairs:
                a, b = pr.markers
                frame = crack_frame(truth0[a], truth0[b], CRACK)
                tm = true_measure(poses[a], poses[b], truth0[a], truth0[b], frame)
                got = [pr.delta_distance_mm, pr.opening_mm, pr.sliding_mm, pr.out_of_plane_mm, *(pr.rotation_deg or ())]  # fmt: skip
                sig3 = [pr.delta_distance_sigma_mm, *(pr.displacement_sigma_mm or ()), *(pr.rotation_sigma_deg or ())]  # fmt: skip
                z.append((np.array(got, float) - tm[1:]) / np.array(sig3, float) * unit)
        print(f"trial {t + 1} of {trials}", flush=True)  # noqa: T201
    Z = np.array(z)
    tab = Table(
        f"Changes over their σ, exact Gaussian corners ({trials} trials × 9 changes): "
        "RMS z against the unit-weight covariance (1 = right)",
        ["Δ distance", "opening", "sliding", "out-of-plane", "rot. o", "rot. s", "rot. n"],
    )
    tab.add(*(f"{x:.2f}" for x in np.sqrt(np.mean(Z**2, axis=0))))
    write_tables(
        "markers_change_mc",
        [tab],
        command=f"python -m bench.markers --change-mc {trials}",
        intro=inspect.cleandoc(main_change_mc.__doc__ or ""),
    )


def main_tilt() -> None:
    """What a marker's tilt is worth: predicted σ of the change of rotation of a pair
    relative to the stable block (√2 × one marker's, two epochs) for the world's
    hand-held geometry (6 photos per distance over ±30° of yaw), against what the
    dev seed measured, and how many photos from 3 m the 0.05° target (1.96 σ) needs."""
    from tests.overlays.markers.world import camera_matrix, camera_poses, marker_poses

    sc = TILT_CORNER_SIGMA_PX
    T0 = marker_poses(0)[27]
    t = Table(
        f"Rotation-change σ of a pair (in-plane axis / wall normal), corner σ {sc} px",
        ["marker", "resolution", "photos", "side at 3 / 6.5 / 9 m, px", "σ in-plane, °",
         "σ normal, °", "in-plane 1.96σ ≤ 0.05°?"],
    )  # fmt: skip
    for size in (0.1, 0.2):
        for scale in (1.0, 0.5):
            K, _, _ = camera_matrix(scale)
            cams = [T for _, T in camera_poses(np.random.default_rng([1, 0]), 6)]
            groups = {
                "18 (6 at 3, 6.5, 9 m)": cams,
                "6 at 3 m": cams[:6],
                "12 at 3 m": cams[:6]
                + [T for _, T in camera_poses(np.random.default_rng([1, 1]), 6)][:6],
                "6 at 9 m": cams[12:],
            }
            for name, cs in groups.items():
                s3 = np.sqrt(2) * tilt_sigma_deg(cs, K, T0, size, sc)
                t.add(
                    f"{size:g} m",
                    f"{scale:g}×",
                    name,
                    " / ".join(f"{K[0, 0] * size / d:.0f}" for d in (3.0, 6.5, 9.0)),
                    f"{s3[:2].max():.4f}",
                    f"{s3[2]:.4f}",
                    "yes" if 1.96 * s3[:2].max() <= 0.05 else "no",
                )
    write_tables(
        "markers_tilt",
        [t],
        command="python -m bench.markers --tilt",
        intro=(
            "The tilt of a marker about an in-plane axis rests on how its square is "
            "sheared and foreshortened in oblique views: σ ≈ σc / √(Σ s² sin²β) rad "
            "(s: side in px, β: angle between the line of sight and the marker normal), "
            "4× the σ about the normal (σc / (s √(2N))). Computed from the Fisher "
            "information of the marker's 6-DoF pose, cameras fixed (the map knows "
            "them from all markers); corner σ measured on the dev seed."
        ),
    )


def main() -> None:
    main_guard("markers")
    ap = argparse.ArgumentParser()
    ap.add_argument("--site", type=Path, default=None)
    ap.add_argument("--renders", type=int, default=0, help="use N seeds of exact renders")
    ap.add_argument(
        "--world", nargs="*", default=None, choices=list(WORLD_VARIANTS),
        help="the plane-pair world's variant groups (none named: all)",
    )  # fmt: skip
    ap.add_argument("--seed", type=int, default=0, help="--world: seed (1 = development)")
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/fortezza-markers-world"))
    ap.add_argument(
        "--tables-only", action="store_true", help="--world: only the table of rows run before"
    )
    ap.add_argument("--tilt", action="store_true", help="the rotation σ analysis table")
    ap.add_argument(
        "--change-mc", type=int, default=0, help="Monte Carlo of the changes' σ: trials"
    )
    ap.add_argument("--redo", action="store_true", help="--world: run variants already done again")
    ap.add_argument("--only", nargs="*", default=None, help="--world: just these, as group:k")
    ap.add_argument(
        "--suffix", default="", help="--world: docs/bench/markers_world_s<seed><suffix>.md"
    )
    args = ap.parse_args()
    if args.tilt:
        main_tilt()
        return
    if args.change_mc:
        main_change_mc(args.change_mc)
        return
    if args.world is not None:
        groups = [] if args.tables_only else (args.world or list(WORLD_VARIANTS))
        main_world(
            groups, args.seed, args.workdir, redo=args.redo, only=args.only, suffix=args.suffix
        )
        return
    if args.renders:
        main_renders(args.renders)
        return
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
            for g in distance_groups([(o[1], str(k)) for k, o in enumerate(obs)]):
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
    t3.add("95 % interval coverage, all", ours["coverage_95"], None, "≈ 0.95")
    for kind, v in ours["coverage_95_by_kind"].items():
        t3.add(f"95 % interval coverage, {kind.replace('_', ' ')}", v, None, "≈ 0.95")
    ref_json = next((e for e in epochs if e.epoch == ref), None)
    tone = (ref_json.tone if ref_json is not None else None) or {}
    t_ref = next(iter(tone.values()), {})
    c_ref = float(t_ref.get("contrast") or 0.0)
    base = (
        "" if t_ref.get("gamma") is None else f"; its base gamma {t_ref['gamma']} not applied here"
    )
    t0b = Table(
        f"Detector size bias on the reference photos (detected / true perimeter − 1, %; "
        f"true corners projected with the true cameras): sRGB only vs the tone curve "
        f"measured on the markers ({t_ref.get('label', '?')}: contrast {c_ref:.3f} on sRGB{base})",
        ["photos", "marker", "side px", "n", "sRGB only", "measured curve", "± s.e."],
    )
    before = {(r["group"], r["size_m"]): r for r in detector_size_bias(site, ref, contrast=0.0)}
    for r in detector_size_bias(site, ref, contrast=c_ref):
        b = before.get((r["group"], r["size_m"]))
        t0b.add(
            r["group"],
            f"{r['size_m']:g} m",
            r["side_px"],
            r["n"],
            f"{100 * b['size_bias']:+.3f}" if b else "n.a.",
            f"{100 * r['size_bias']:+.3f}",
            f"{100 * (r['size_bias_se'] or 0):.3f}",
        )
    t0c = tone_table()
    sfm = ref_json.sfm_triangulation if ref_json is not None else None
    t0d = Table(
        "Reference epoch: marker-only map (used) vs triangulation from the SfM poses "
        "(cross-check), pair distance error against the truth, mm",
        ["pair", "marker-only map", "SfM triangulation", "SfM − marker-only"],
    )
    if sfm and ref_json is not None:
        rows_ref = {r["pair"]: r for r in ours["rows"] if r["epoch"] == ref}
        for pr in sfm["pairs"]:
            r = rows_ref.get(pr["id"])
            if r is None:
                continue
            t0d.add(
                pr["id"],
                r["distance_error_mm"],
                r["distance_error_mm"] + pr["minus_marker_map_mm"],
                pr["minus_marker_map_mm"],
            )
    t4 = Table("Time per epoch (s)", ["method", "s / epoch", "epochs"])
    gen = site.read_report("sample_site") or {}
    preset = gen.get("preset", "?")
    cam = next((c for c in cfg.cameras if c.id == "canon_eos_m"), cfg.cameras[0])
    t4.add("Fortezza (detect + BA + registration + measures + per-distance)", t_ours / n_ep, n_ep)
    t4.add("baseline (SUBPIX + PnP per photo)", t_base / n_ep, n_ep)
    write_tables(
        "markers" if preset == "full" else f"markers-{preset}",
        [t for t in (t1, t2, t3, t0b, t0c, t0d, t4) if t.rows],
        command="python -m bench.markers" + (f" --site {args.site}" if args.site else ""),
        intro=(
            f"Site: {cfg.site.name}, preset {preset} (monitoring photos {cam.width}×{cam.height}), "
            f"{site.root} ({len(epochs)} epochs, reference {ref}); truth from "
            "ground_truth/ via sample_site/evaluate_markers.py. Baseline: SUBPIX corners + "
            "IPPE PnP per photo, averaged over photos (the study-style pipeline)."
        ),
    )


if __name__ == "__main__":
    main()
