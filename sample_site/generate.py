"""`generate_site`: write the sample site folder (photos, sensors, site.toml) and its
ground truth.

The site is built in a temporary folder beside OUT and renamed into place when
complete, so an interrupted run never leaves a half site that looks finished; a
finished site with the same preset, seed and generator version is returned at
once (`ground_truth/manifest.json`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import logging
import math
import os
import resource
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fortezza import __version__
from fortezza.config import SiteConfig
from fortezza.errors import UserError
from fortezza.io import Timer, atomic_path, atomic_write_bytes, read_json
from fortezza.progress import track
from fortezza.site import SiteFolder
from sample_site import geometry as geo
from sample_site import truth
from sample_site.camera import Intrinsics, Shot, plan_shots
from sample_site.closeups import write_closeups
from sample_site.layout import (
    ORIGIN_ALT_M,
    ORIGIN_LAT_DEG,
    ORIGIN_LON_DEG,
    Layout,
    Preset,
    make_layout,
)
from sample_site.motion import (
    T_site_moving,
    Weather,
    make_weather,
    sun_direction,
    write_sensor_csvs,
)
from sample_site.photo import contact_sheet, develop, encode_photo, exif_bytes, photo_path
from sample_site.render import EpochScene, Lighting, Renderer
from sample_site.siteconfig import DICTIONARY, _r3, build_config
from sample_site.texture import Atlas, WallTexture, ground_atlas, load_atlas, save_atlas
from sample_site.workers import ray_threads, spawn_pool

logger = logging.getLogger(__name__)


def cpu_now() -> float:
    """CPU seconds of this process and of its finished (joined) child processes."""
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


class CpuTimer(Timer):
    """A Timer that also sums CPU seconds per name (this process + joined workers):
    the machines this runs on are shared, so wall time alone says little."""

    def __init__(self) -> None:
        super().__init__()
        self.cpu_seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        c0 = cpu_now()
        try:
            with super().__call__(name):
                yield
        finally:
            self.cpu_seconds[name] = self.cpu_seconds.get(name, 0.0) + cpu_now() - c0


@dataclass(frozen=True, kw_only=True)
class PresetSpec:
    monitor_scale: float
    """Monitoring photos' resolution as a fraction of 5184 x 3456 (same field of view)."""
    survey_scale: float
    """Survey photos' resolution (the camera's smaller JPEG size)."""
    texel_m: float
    """Finest texel of the masonry atlas, metres."""
    supersample: int
    """N: N x N rays per pixel where needed (edges, markers, crack)."""


PRESETS: dict[str, PresetSpec] = {
    # 0.1 m markers at 9 m span ~25 px at 0.4 (62 px at full resolution).
    "quick": PresetSpec(monitor_scale=0.4, survey_scale=0.25, texel_m=0.0025, supersample=4),
    "full": PresetSpec(monitor_scale=1.0, survey_scale=1.0, texel_m=0.0015, supersample=4),
    # A scaling test of the reconstruction, not of texture: 829 x 553 survey photos
    # (9 mm/px at 8 m: the 0.2 m markers span ~22 px, the 0.1 m ones ~11 px, too
    # few to decode), a 4 mm atlas (100 m of wall in ~130 MB), 2 x 2 supersampling;
    # the monitoring photos as in quick.
    "large": PresetSpec(monitor_scale=0.4, survey_scale=0.16, texel_m=0.004, supersample=2),
}


@dataclass
class SceneModel:
    """Everything needed to render any photo of the site (deterministic per seed)."""

    layout: Layout
    spec: PresetSpec
    parts: list[geo.Part]
    poses: list[geo.MarkerPose]
    weather: Weather
    renderer: Renderer
    shots: list[Shot]
    cameras: list[tuple[str, Intrinsics]]
    seconds: dict[str, float]
    cpu_seconds: dict[str, float]

    def T_moving(self, epoch_index: int) -> np.ndarray:
        return T_site_moving(self.layout, self.weather, self.layout.epochs[epoch_index].start)

    def lighting(self, epoch_index: int) -> Lighting:
        ep = self.layout.epochs[epoch_index]
        k = ep.sun_strength
        sun = sun_direction(ep.start, ORIGIN_LAT_DEG, ORIGIN_LON_DEG)
        clear_sky = np.array([0.55, 0.72, 1.05])
        overcast = np.array([1.45, 1.45, 1.5])
        return Lighting(
            sun_dir=sun,
            sun=k * 4.2 * np.array([1.0, 0.93, 0.84]),
            sky=k * clear_sky + (1 - k) * overcast,
        )

    def epoch_scene(self, epoch_index: int, *, threads: int = 0) -> EpochScene:
        return EpochScene(self.parts, self.T_moving(epoch_index), threads=threads)


def build_scene(
    preset: Preset = "quick", seed: int = 0, *, workers: int = 1, wall_atlas: Atlas | None = None
) -> SceneModel:
    """Geometry, textures, weather and the shot list; no rendering. `wall_atlas`:
    an already baked masonry atlas of the same preset and seed."""
    if preset not in PRESETS:
        raise UserError(f"unknown preset {preset!r}: use 'quick', 'full' or 'large'")
    timer = CpuTimer()
    spec = PRESETS[preset]
    with timer("layout_geometry"):
        layout = make_layout(preset, seed)
        walls = geo.wall_parts(layout)
        poses = geo.place_markers(layout)
        parts = walls + geo.plate_parts(poses) + geo.device_parts(layout) + geo.ground_parts(layout)
    with timer("textures"):
        wall = wall_atlas or WallTexture(layout).atlas(spec.texel_m, workers=workers)
        ground = ground_atlas(layout.noise_seed)
    with timer("weather"):
        weather = make_weather(layout)
    mon = Intrinsics.canon(spec.monitor_scale)
    if spec.survey_scale == spec.monitor_scale:
        cams = [("canon_eos_m", mon)]
        survey = cams[0]
    else:
        survey = ("canon_eos_m_survey", Intrinsics.canon(spec.survey_scale))
        cams = [("canon_eos_m", mon), survey]
    shots = plan_shots(layout, survey_cam=survey, monitor_cam=cams[0])
    renderer = Renderer(layout, wall=wall, ground=ground, markers=poses, dictionary=DICTIONARY)
    return SceneModel(
        layout=layout,
        spec=spec,
        parts=parts,
        poses=poses,
        weather=weather,
        renderer=renderer,
        shots=shots,
        cameras=cams,
        seconds=timer.seconds,
        cpu_seconds=timer.cpu_seconds,
    )


def enu_to_geodetic(p_site: np.ndarray) -> tuple[float, float, float]:
    """WGS84 (lat, lon, alt) of a site point (local tangent plane at the origin)."""
    a, e2 = 6378137.0, 6.69437999014e-3
    lat0 = math.radians(ORIGIN_LAT_DEG)
    s2 = math.sin(lat0) ** 2
    r_m = a * (1 - e2) / (1 - e2 * s2) ** 1.5
    r_n = a / math.sqrt(1 - e2 * s2)
    e, n, u = (float(v) for v in p_site)
    return (
        ORIGIN_LAT_DEG + math.degrees(n / r_m),
        ORIGIN_LON_DEG + math.degrees(e / (r_n * math.cos(lat0))),
        ORIGIN_ALT_M + u,
    )


def render_photo(
    model: SceneModel, shot: Shot, *, ideal: bool, scene: EpochScene | None = None
) -> tuple[np.ndarray, dict[str, float]]:
    """The developed photo (H, W, 3) uint8 RGB of one shot, and render counts and
    CPU seconds (`Renderer.render`, + develop_s)."""
    es = scene or model.epoch_scene(shot.epoch)
    rng = np.random.default_rng([shot.seed, 7])
    rad, info = model.renderer.render(
        es,
        shot.intrinsics,
        shot.T_site_camera,
        model.lighting(shot.epoch),
        rng=rng,
        ss=model.spec.supersample,
    )
    ep = model.layout.epochs[shot.epoch]
    c0 = time.process_time()
    rgb = develop(rad, shot, exposure_bias_ev=ep.exposure_bias_ev, ideal=ideal)
    info["develop_s"] = time.process_time() - c0
    return rgb, info


def _gps(shot: Shot) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """True and EXIF (noisy: a consumer GNSS, ~2 m / ~4 m) positions of the camera."""
    rng = np.random.default_rng([shot.seed, 11])
    p = shot.T_site_camera[:3, 3]
    noisy = (
        p + rng.normal(0, [1.5, 1.5, 3.0])
        if shot.group != "survey"
        else p + rng.normal(0, [0.8, 0.8, 1.5])
    )
    return enu_to_geodetic(p), enu_to_geodetic(noisy)


def _exposure_s(model: SceneModel, shot: Shot) -> float:
    k = model.layout.epochs[shot.epoch].sun_strength
    return 1.0 / max(30, int(round(320 * (0.25 + 0.75 * k) * shot.iso / 100 / 10)) * 10)


def _manifest_matches(out: Path, preset: str, seed: int, ideal: bool) -> bool:
    try:
        m = read_json(out / "ground_truth" / "manifest.json")
    except (FileNotFoundError, ValueError):
        return False
    return (
        bool(m.get("complete"))
        and m.get("preset") == preset
        and m.get("seed") == seed
        and m.get("ideal") == ideal
        and m.get("version") == truth.GENERATOR_VERSION
    )


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def generate_site(
    out: Path,
    *,
    preset: Preset = "quick",
    seed: int = 0,
    ideal: bool = False,
    show_progress: bool = True,
    workers: int | None = None,
) -> SiteFolder:
    """Write the sample site into `out` (see docs/site-folder.md) and return it.

    Idempotent: a finished site with the same preset, seed and options is returned
    at once. An existing folder that is not a sample site is never overwritten.
    `workers` processes render in parallel (default: 2, or fewer CPUs); they are
    spawned, so a script calling this needs the usual `if __name__ == "__main__":`
    guard (the `fortezza` command and pytest have it).
    """
    workers = default_workers() if workers is None else max(1, int(workers))
    out = Path(out)
    if _manifest_matches(out, preset, seed, ideal):
        logger.info("%s: sample site (preset %s, seed %d) already generated", out, preset, seed)
        return SiteFolder(out)
    if (
        out.exists()
        and any(out.iterdir())
        and not (out / "ground_truth" / "manifest.json").exists()
    ):
        raise UserError(f"{out} exists and is not a sample site: choose a new or empty folder")
    if out.exists() and any(out.iterdir()):
        logger.info("%s: regenerating (another preset, seed or generator version)", out)
    t_all = time.perf_counter()
    cpu0 = cpu_now()
    model = build_scene(preset, seed, workers=workers)
    timer = CpuTimer()
    timer.seconds.update(model.seconds)
    timer.cpu_seconds.update(model.cpu_seconds)
    with atomic_path(out) as tmp:
        tmp.mkdir(parents=True)
        site = SiteFolder(tmp)
        body = _write_everything(
            model,
            site,
            timer,
            preset=preset,
            seed=seed,
            ideal=ideal,
            show_progress=show_progress,
            workers=workers,
        )
        body["seconds"] = {k: round(v, 2) for k, v in timer.seconds.items()}
        body["seconds"]["total"] = round(time.perf_counter() - t_all, 2)
        body["cpu_seconds"] = round(cpu_now() - cpu0, 1)
        body["cpu_seconds_by_stage"] = {k: round(v, 2) for k, v in timer.cpu_seconds.items()}
        site.write_report("sample_site", body)
        truth.write_json(
            site.ground_truth_dir,
            "manifest.json",
            {
                "generator": "fortezza sample-site",
                "version": truth.GENERATOR_VERSION,
                "fortezza_version": __version__,
                "preset": preset,
                "seed": seed,
                "ideal": ideal,
                "epochs": [e.date for e in model.layout.epochs],
                "anomaly_epochs": [e.date for e in model.layout.epochs if e.anomaly],
                "created_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
                "complete": True,
            },
        )
    logger.info("sample site written to %s in %.0f s", out, time.perf_counter() - t_all)
    return SiteFolder(out)


def _write_everything(
    model: SceneModel,
    site: SiteFolder,
    timer: CpuTimer,
    *,
    preset: Preset,
    seed: int,
    ideal: bool,
    show_progress: bool,
    workers: int,
) -> dict[str, Any]:
    L = model.layout
    gt = site.ground_truth_dir
    gt.mkdir(parents=True, exist_ok=True)
    # Sensors (fixed on the reference-epoch structure).
    sc, w = L.crack_at(np.array([s.z_m for s in L.sensors]))
    pos = {}
    for s, c, ww in zip(L.sensors, sc, w, strict=True):
        s_m = float(c + ww / 2 + 0.06) if s.kind == "crackmeter" else s.s_m
        pos[s.id] = geo.surface_point(L, np.array(s.s_m), np.array(s.z_m))
        if s.kind == "crackmeter":
            pos["CM1_anchor"] = geo.surface_point(L, np.array(s_m), np.array(s.z_m))
    with timer("sensors"):
        site.sensors_dir.mkdir(parents=True, exist_ok=True)
        sensor_truth = write_sensor_csvs(
            L, model.weather, site.sensors_dir, {"CM1": pos["CM1_anchor"], "TL1": pos["TL1"]}
        )
    cfg = build_config(L, model.cameras, model.poses, pos)
    site.save_config(cfg)

    cam_truth, sheet, n_rays, n_ss, n_px = [], {}, 0.0, 0.0, 0.0
    photo_cpu: dict[str, float] = {}
    sheet_names = _sheet_shots(model.shots)
    per_epoch = {e.date: 0 for e in L.epochs}
    with timer("render"):
        jobs = _render_all(model, ideal=ideal, workers=workers, sheet_names=set(sheet_names))
        for shot, data, info, small in track(
            jobs, "rendering photos", total=len(model.shots), show=show_progress
        ):
            n_rays += info["rays"]
            for k, v in info.items():
                if k.endswith("_s"):
                    photo_cpu[k[:-2]] = photo_cpu.get(k[:-2], 0.0) + v
            n_ss += info["supersampled_px"]
            n_px += shot.intrinsics.width * shot.intrinsics.height
            date = L.epochs[shot.epoch].date
            path = photo_path(site.photos_dir / date, shot, ideal=ideal)
            atomic_write_bytes(path, data)
            gps_true, gps_exif = _gps(shot)
            rel = path.relative_to(site.root).as_posix()
            cam_truth.append(truth.camera_truth(shot, date, rel, gps_true, gps_exif))
            per_epoch[date] += 1
            if small is not None:
                sheet[shot.name] = (small, f"{date}  {shot.group}  {Path(shot.name).name}")
    with timer("closeups"):
        cfg = _closeups(
            site, cfg, L, preset=preset, seed=seed, ideal=ideal, show_progress=show_progress
        )
    site.save_config(cfg)
    with timer("ground_truth"):
        truth.write_all(model, site, cam_truth, sensor_truth, pos)
    with timer("contact_sheet"):
        contact_sheet(
            site.reports_dir / "sample_site.png", [sheet[n] for n in sheet_names if n in sheet]
        )
    return {
        "preset": preset,
        "seed": seed,
        "ideal": ideal,
        "n_images": len(cam_truth),
        "images_per_epoch": per_epoch,
        "cameras": {cid: [i.width, i.height] for cid, i in model.cameras},
        "rays_per_pixel": round(n_rays / max(n_px, 1), 3),
        "supersampled_fraction": round(n_ss / max(n_px, 1), 4),
        # Render stage CPU by part, summed over the photos (the rest of the stage's
        # CPU time: starting the workers, moving photos between processes, writing).
        "render_cpu_seconds": {k: round(v, 2) for k, v in photo_cpu.items()},
        "anomaly_epochs": [e.date for e in L.epochs if e.anomaly],
    }


_MODEL: SceneModel | None = None
_SCENE: tuple[int, EpochScene] | None = None


def _init_worker(preset: Preset, seed: int, atlas_dir: str) -> None:
    """Render worker (spawned): the same scene, the parent's atlas memory-mapped."""
    global _MODEL, _SCENE
    _MODEL = build_scene(preset, seed, wall_atlas=load_atlas(Path(atlas_dir)))
    _SCENE = None


def _encoded_photo(
    model: SceneModel, shot: Shot, *, ideal: bool, scene: EpochScene
) -> tuple[bytes, np.ndarray, dict[str, float]]:
    rgb, info = render_photo(model, shot, ideal=ideal, scene=scene)
    c0 = time.process_time()
    _, gps_exif = _gps(shot)
    exif = exif_bytes(shot, gps=gps_exif, exposure_s=_exposure_s(model, shot))
    data = encode_photo(rgb, exif, ideal=ideal)
    info["encode_s"] = time.process_time() - c0
    return data, rgb, info


def _job(args: tuple[int, bool, bool]) -> tuple[int, bytes, dict[str, float], np.ndarray | None]:
    """Worker: render shot i (the epoch's scene is built once per worker)."""
    global _SCENE
    i, ideal, keep = args
    assert _MODEL is not None
    shot = _MODEL.shots[i]
    c0 = time.process_time()
    if _SCENE is None or _SCENE[0] != shot.epoch:
        _SCENE = (shot.epoch, _MODEL.epoch_scene(shot.epoch, threads=ray_threads()))
    scene_s = time.process_time() - c0
    data, rgb, info = _encoded_photo(_MODEL, shot, ideal=ideal, scene=_SCENE[1])
    info["scene_s"] = scene_s
    small = (
        cv2.resize(
            rgb, (1200, int(1200 * rgb.shape[0] / rgb.shape[1])), interpolation=cv2.INTER_AREA
        )
        if keep
        else None
    )
    return i, data, info, small


def _render_all(model: SceneModel, *, ideal: bool, workers: int, sheet_names: set[str]):
    """Yield (shot, encoded photo, counts, small copy for the contact sheet) in order."""
    global _MODEL, _SCENE
    args = [(i, ideal, s.name in sheet_names) for i, s in enumerate(model.shots)]
    _MODEL, _SCENE = model, None
    try:
        if workers <= 1:
            results = map(_job, args)
            for i, data, info, small in results:
                yield model.shots[i], data, info, small
            return
        import tempfile

        L = model.layout
        with tempfile.TemporaryDirectory(prefix="fortezza-atlas-") as tmp:
            save_atlas(model.renderer.wall, Path(tmp))
            with spawn_pool(workers, _init_worker, (L.preset, L.seed, tmp)) as pool:
                for i, data, info, small in pool.imap(_job, args):
                    yield model.shots[i], data, info, small
    finally:
        _MODEL, _SCENE = None, None


def _sheet_shots(shots: list[Shot]) -> list[str]:
    """A survey oblique of the salient corner, then 3 m, 6.5 m, 9 m views of the crack."""
    ref = [s for s in shots if s.epoch == 0]
    survey = [s for s in ref if s.group == "survey"]
    names = [survey[min(20, len(survey) - 1)].name] if survey else []
    for group, k in (("d3m", 1), ("d6.5m", 2), ("d9m", 3)):
        g = [s for s in ref if s.group == group]
        if g:
            names.append(g[min(k, len(g) - 1)].name)
    return names


PANEL_FROM_CRACK_M = -1.45
"""Where the fine-crack panel sits on the wall: this far along it from the through
crack (on the stable block), at PANEL_Z_M."""
PANEL_Z_M = 1.3


def _panel_polyline(layout: Layout) -> tuple[tuple[float, float, float], ...]:
    """The hairline crack of the fine-crack panel on the wall, site frame, so that the
    viewer can label it and a reinspection flight can reach it."""
    from sample_site.closeup_scene import CRACK_SEGMENTS, CRACK_X_MM

    s_crack, _ = layout.crack_at(PANEL_Z_M)
    s = float(s_crack) + PANEL_FROM_CRACK_M + CRACK_X_MM / 1000.0
    y_mm = np.linspace(
        min(y0 for _, y0, _ in CRACK_SEGMENTS), max(y1 for *_, y1 in CRACK_SEGMENTS), 5
    )
    pts = geo.surface_point(layout, np.full(len(y_mm), s), PANEL_Z_M + y_mm / 1000.0)
    return tuple(_r3(p, 4) for p in pts)


def _closeups(
    site: SiteFolder,
    cfg: SiteConfig,
    layout: Layout,
    *,
    preset: Preset,
    seed: int,
    ideal: bool,
    show_progress: bool,
) -> SiteConfig:
    """`cfg` with the close-ups' cameras, reference markers and hairline crack added."""
    add = write_closeups(site, preset=preset, seed=seed, ideal=ideal, show_progress=show_progress)
    return dataclasses.replace(
        cfg,
        cameras=cfg.cameras + tuple(add.cameras),
        markers=dataclasses.replace(cfg.markers, list=cfg.markers.list + tuple(add.markers)),
        cracks=cfg.cracks
        + tuple(
            c if c.polyline else dataclasses.replace(c, polyline=_panel_polyline(layout))
            for c in add.cracks
        ),
        i18n={
            code: dataclasses.replace(tr, cracks={**tr.cracks, **add.crack_names.get(code, {})})
            for code, tr in cfg.i18n.items()
        },
    )
