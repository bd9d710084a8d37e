"""Close the loop: fly the planned reinspection on the sample site and re-measure.

1. `fortezza mission`'s planner (`overlays.missions.pipeline.plan_mission`) plans the
   reinspection of the pairs the monitoring store has in alert, for the site's
   monitoring camera (``canon_eos_m``), and of the hairline crack for the close-up
   camera (the finest, ``sony_a7r4_50mm``);
2. the sample-site renderer renders every planned pair shot with its camera model
   (`sample_site.camera.Intrinsics`: focal, principal point, distortion, blur, noise,
   JPEG) and the blocks where they are at the epoch in alert (`SceneModel.T_moving`),
   into ``photos/<alert date + 1 day>/mission/``; the close-up renderer renders
   each planned crack shot at its distance and angle into
   ``closeups/<that date>/``;
3. `fortezza markers` and `fortezza cracks` measure that new epoch like any other;
4. each alerted pair's opening change is compared with the truth of the epoch in
   alert (``ground_truth/markers.json``), and the crack's width with the close-up
   renderer's truth — side by side with what the site's own hand-held photos of the
   epoch in alert gave.

Only `sample_site/` knows the truth; the planner and the steps are the pipeline's.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fortezza.errors import UserError
from fortezza.io import atomic_write_bytes, atomic_write_json, read_json
from fortezza.site import SiteFolder
from overlays.cracks.io import load_record, record_path
from overlays.missions.pipeline import MissionConfig, plan_mission
from overlays.missions.viewpoints import Viewpoint, ViewpointConfig, statuses_from_store
from sample_site import closeups
from sample_site.camera import Shot, look_at
from sample_site.evaluate_cracks import score_image
from sample_site.evaluate_markers import evaluate_against, load_truth
from sample_site.generate import _exposure_s, _gps, build_scene, render_photo
from sample_site.photo import encode_photo, exif_bytes

logger = logging.getLogger(__name__)

PAIR_CAMERA = "canon_eos_m"
"""The sample site's monitoring camera (its photos of pairs at 3 / 6.5 / 9 m)."""
OPENING_TOL_MM = 0.2
WIDTH_TOL_PCT = 10.0


def _manifest(site: SiteFolder) -> dict[str, Any]:
    path = site.ground_truth_dir / "manifest.json"
    if not path.is_file():
        raise UserError(f"{site.root}: not a sample site (no ground_truth/manifest.json)")
    return read_json(path)


def plan(
    site: SiteFolder, *, pairs: list[str] | None = None, crack: bool = True
) -> tuple[list[Viewpoint], list[Viewpoint]]:
    """(pair shots, crack shots) the planner gives for what the store has in alert
    (or the named `pairs`)."""
    known = statuses_from_store(site)
    alerted = [sid for (k, sid), (st, _) in known.items() if k == "pair" and st == "alert"]
    chosen = sorted(alerted if pairs is None else pairs)
    if not chosen:
        raise UserError("no pair in alert in the monitoring store: run `fortezza monitor` first")
    pair_plan = plan_mission(
        site,
        config=MissionConfig(viewpoints=ViewpointConfig(camera_id=PAIR_CAMERA)),
        statuses={("pair", p): "alert" for p in chosen},
    )
    crack_shots: list[Viewpoint] = []
    if crack:
        hair = [
            sid for (k, sid), (st, _) in known.items() if k == "crack" and st in ("alert", "watch")
        ]
        if hair:
            crack_plan = plan_mission(
                site, config=MissionConfig(), statuses={("crack", h): "alert" for h in hair}
            )
            crack_shots = crack_plan.viewpoints
    return pair_plan.viewpoints, crack_shots


def render_pairs(
    site: SiteFolder, shots: list[Viewpoint], *, epoch_dir: Path, preset: str, seed: int
) -> list[Path]:
    """Render the pair shots at the epoch in alert into `epoch_dir`/mission/."""
    model = build_scene(preset, seed)  # type: ignore[arg-type]
    alert = _manifest(site)["anomaly_epochs"][-1]
    index = next(i for i, e in enumerate(model.layout.epochs) if e.date == alert)
    cam_id, intr = model.cameras[0]
    if cam_id != PAIR_CAMERA:
        raise UserError(f"the sample site's monitoring camera is {cam_id}, not {PAIR_CAMERA}")
    scene = model.epoch_scene(index)
    start = model.layout.epochs[index].start + dt.timedelta(days=1)
    out = []
    for i, v in enumerate(shots):
        rng = np.random.default_rng([seed, 1717, i])
        shot = Shot(
            name=f"mission/IMG_{5000 + i:04d}.JPG",
            epoch=index,
            camera_id=cam_id,
            intrinsics=intr,
            T_site_camera=look_at(np.asarray(v.position), np.asarray(v.look_at)),
            time=start + dt.timedelta(seconds=10 * i),
            group="d6.5m",
            distance_m=v.standoff_m,
            blur_sigma_px=float(rng.uniform(0.5, 0.8)),
            iso=100,
            seed=int(rng.integers(0, 2**31 - 1)),
        )
        rgb, _ = render_photo(model, shot, ideal=False, scene=scene)
        _, gps_exif = _gps(shot)
        data = encode_photo(
            rgb, exif_bytes(shot, gps=gps_exif, exposure_s=_exposure_s(model, shot)), ideal=False
        )
        path = epoch_dir / shot.name
        atomic_write_bytes(path, data)
        out.append(path)
    return out


def render_cracks(
    site: SiteFolder, shots: list[Viewpoint], *, epoch: str, seed: int
) -> dict[str, dict[str, Any]]:
    """Render the crack shots (distance, azimuth → tilt) with the close-up renderer
    into closeups/<epoch>/; returns {relative path: truth}."""
    cfg = site.load_config()
    truths = {}
    for v in shots:
        cam = next(c for c in cfg.cameras if c.id == v.camera_id)
        focal = float(cam.focal_length_mm or 50.0)
        az = float(np.degrees(np.arccos(np.clip(abs(np.dot(_unit(v), v.normal)), 0, 1))))
        image, truth = closeups.render_closeup(focal, v.standoff_m, seed=seed, tilt_deg=az)
        ok, jpg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])
        assert ok
        rel = f"closeups/{epoch}/{v.id.replace('/', '_').replace(',', '_')}.jpg"
        atomic_write_bytes(site.root / rel, jpg.tobytes())
        truth["epoch"] = epoch
        truths[rel] = truth
    return truths


def _unit(v: Viewpoint) -> np.ndarray:
    d = np.asarray(v.position) - np.asarray(v.look_at)
    return d / np.linalg.norm(d)


def run_loop(
    site: SiteFolder,
    *,
    pairs: list[str] | None = None,
    crack: bool = True,
    show_progress: bool = False,
) -> dict[str, Any]:
    """Plan, render, measure and compare (see the module doc); writes
    reports/reinspect.json and returns it."""
    from overlays.cracks.pipeline import run as cracks_run
    from overlays.markers.io import load_all, load_epoch
    from overlays.markers.pipeline import run as markers_run

    t0 = time.perf_counter()
    man = _manifest(site)
    alert = man["anomaly_epochs"][-1]
    new_epoch = (dt.date.fromisoformat(alert) + dt.timedelta(days=1)).isoformat()
    if (site.photos_dir / new_epoch).exists():
        raise UserError(f"{site.photos_dir / new_epoch} exists: run the loop on a fresh copy")
    t = time.perf_counter()
    pair_shots, crack_shots = plan(site, pairs=pairs, crack=crack)
    plan_s = time.perf_counter() - t
    chosen = sorted({v.subject_id for v in pair_shots})
    t = time.perf_counter()
    render_pairs(
        site,
        pair_shots,
        epoch_dir=site.photos_dir / new_epoch,
        preset=man["preset"],
        seed=man["seed"],
    )
    truths = (
        render_cracks(site, crack_shots, epoch=new_epoch, seed=man["seed"]) if crack_shots else {}
    )
    render_s = time.perf_counter() - t
    t = time.perf_counter()
    markers_run(site, show_progress=show_progress)
    if truths:
        cracks_run(site, show_progress=show_progress)
    measure_s = time.perf_counter() - t
    truth = load_truth(site)
    truth[new_epoch] = truth[alert]  # rendered with the blocks where they are in alert
    epochs = {e.epoch: e for e in load_all(site)}
    rows = []
    for name, epoch in (("planned reinspection", new_epoch), ("hand-held photos", alert)):
        e = epochs.get(epoch) or load_epoch(site, epoch)
        if e is None:
            continue
        ev = evaluate_against(site, truth, [e])
        for r in ev.get("rows", []):
            if r["pair"] in chosen and "opening_error_mm" in r:
                rows.append(
                    {
                        "photos": name,
                        "pair": r["pair"],
                        "n_images": e.n_images_used,
                        "true_opening_mm": r["true_opening_mm"],
                        "opening_error_mm": r["opening_error_mm"],
                    }
                )
    crack_rows = []
    for rel, tr in truths.items():
        photo = site.root / rel
        rec = load_record(record_path(site, new_epoch, photo))
        image = cv2.imread(str(photo), cv2.IMREAD_COLOR)
        if image is None:
            raise UserError(f"{photo}: close-up missing or unreadable")
        for r in score_image(image, tr, rec):
            crack_rows.append({"photo": rel, **r})
    report = {
        "alert_epoch": alert,
        "reinspection_epoch": new_epoch,
        "pairs": chosen,
        "n_pair_shots": len(pair_shots),
        "n_crack_shots": len(crack_shots),
        "opening": rows,
        "crack": crack_rows,
        "worst_opening_error_mm": max(
            (abs(r["opening_error_mm"]) for r in rows if r["photos"] == "planned reinspection"),
            default=None,
        ),
        "seconds": {
            "plan": round(plan_s, 1),
            "render": round(render_s, 1),
            "measure": round(measure_s, 1),
            "total": round(time.perf_counter() - t0, 1),
        },
    }
    atomic_write_json(site.report_path("reinspect"), report)
    return report


__all__ = ["OPENING_TOL_MM", "WIDTH_TOL_PCT", "plan", "run_loop"]


def main(
    site: Path,
    pairs: str | None = None,
    crack: bool = True,
) -> None:
    """Plan, render, re-measure and compare on a processed, monitored sample site
    (run it on a copy: it adds an epoch). Prints the table of docs/missions.md."""
    from rich.console import Console
    from rich.table import Table

    report = run_loop(
        SiteFolder(site), pairs=pairs.split(",") if pairs else None, crack=crack, show_progress=True
    )
    table = Table(title=f"opening change vs truth (epoch in alert {report['alert_epoch']})")
    for col in ("photos", "pair", "photos used", "true opening mm", "error mm"):
        table.add_column(col)
    for r in report["opening"]:
        table.add_row(
            r["photos"], r["pair"], str(r["n_images"]), f"{r['true_opening_mm']:+.3f}",
            f"{r['opening_error_mm']:+.3f}",
        )  # fmt: skip
    console = Console()
    console.print(table)
    for r in report["crack"]:
        console.print(
            f"crack {r['photo']}: {r['distance_m']:.2f} m, tilt {r['tilt_deg']:.0f}°, true "
            f"{r['width_mm']:.3f} mm ({r['width_px']:.1f} px), ours {r['estimate_mm']:.3f} mm "
            f"({r['error_pct']:+.1f} %)"
        )
    console.print(f"seconds: {report['seconds']}")


if __name__ == "__main__":
    import typer

    typer.run(main)
