"""`fortezza cracks SITE`: fine-crack widths of every close-up of a site.

Reads `closeups/<epoch>/*` (photos beside a reference marker listed in site.toml),
writes `cracks/<epoch>/<photo stem>.json` (width profile, max, mean, alert flag) and
`.png` (overlay), and `reports/cracks.json`. Photos whose file and options did not
change are skipped. A photo that cannot be measured (no marker, marker too small or
oblique, saturated, no crack) gets a "failed" record with the reason and no width.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fortezza.config import Crack, SiteConfig
from fortezza.engine import SiteFiles, map_tasks, shipped_task, ships_inputs
from fortezza.errors import UserError
from fortezza.io import Timer, atomic_write_bytes, fingerprint
from fortezza.progress import track
from fortezza.site import IMAGE_SUFFIXES, SiteFolder, is_epoch_name, writes_site
from overlays.cracks.io import (
    FORMAT_VERSION,
    CrackMeasurement,
    ReferenceEntry,
    WidthSample,
    load_record,
    record_path,
    write_record,
)
from overlays.cracks.measure import MeasureParams, PhotoMeasurement, draw_overlay, measure_photo
from overlays.markers.cameras import CameraResolver, camera_files

logger = logging.getLogger(__name__)

OVERLAY_MAX_PX = 2000


@dataclass(frozen=True, kw_only=True)
class CracksConfig:
    """Options of the step (the cracks and their limits are declared in site.toml)."""

    measure: MeasureParams = field(default_factory=MeasureParams)
    """How each close-up is measured (segmentation, width fit)."""


@dataclass(frozen=True, kw_only=True)
class CracksResult:
    report: Path
    """reports/cracks.json."""
    n_photos: int
    n_ok: int
    n_failed: int
    n_skipped: int
    records: tuple[Path, ...]


def closeup_photos(site: SiteFolder) -> dict[str, list[Path]]:
    """{epoch: [photos]} under closeups/<epoch>/."""
    out: dict[str, list[Path]] = {}
    if not site.closeups_dir.is_dir():
        return out
    for d in sorted(p for p in site.closeups_dir.iterdir() if p.is_dir() and is_epoch_name(p.name)):
        photos = sorted(
            p for p in d.rglob("*")
            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
        )  # fmt: skip
        if photos:
            out[d.name] = photos
    return out


def _crack_for(cfg: SiteConfig, photo: Path) -> Crack | None:
    """The hairline crack a close-up shows: one whose id appears in the photo's name
    or folders, else the site's only (or first) hairline crack."""
    hair = [c for c in cfg.cracks if c.kind == "hairline"] or list(cfg.cracks)
    tokens = {t.lower() for part in photo.parts for t in part.replace("-", "_").split("_")}
    for c in hair:
        if c.id.lower() in tokens or photo.stem.lower() == c.id.lower():
            return c
    return hair[0] if hair else None


def measure_with_site_marker(
    image: np.ndarray, cfg: SiteConfig, params: MeasureParams
) -> PhotoMeasurement:
    """Measure with whichever of the site's markers the photo shows (largest first)."""
    from reconstruct.detect import detect_markers

    dets = [d for d in detect_markers(image, cfg.markers.dictionary) if cfg.marker(d.id)]
    if not dets:
        raise UserError(
            f"no marker of site.toml ({cfg.markers.dictionary}) in the close-up: put the "
            "reference marker beside the crack, wholly in view"
        )
    det = max(dets, key=lambda d: cv2.contourArea(d.corners_px.astype(np.float32)))
    marker = cfg.marker(det.id)
    assert marker is not None
    return measure_photo(
        image,
        marker_size_mm=marker.size_m * 1000.0,
        dictionary=cfg.markers.dictionary,
        marker_id=det.id,
        params=params,
    )


def undistort_closeup(
    image: np.ndarray, photo: Path, resolver: CameraResolver
) -> tuple[np.ndarray, bool, str]:
    """(image, undistorted, note): the close-up with its lens distortion removed when
    its camera has a calibration with distortion (site.toml `calibration`/`params`,
    or the SfM model's camera), else the photo as it is and why. The camera matrix is
    kept, so pixels keep their scale and the marker's homography holds."""
    h, w = image.shape[:2]
    cal = resolver.resolve(photo, w, h)
    if isinstance(cal, str):
        return image, False, f"not undistorted: {cal}"
    if not np.any(cal.dist_coeffs):
        return image, False, f"not undistorted: no lens calibration ({cal.source})"
    K = cal.camera_matrix
    return (
        cv2.undistort(image, K, cal.dist_coeffs, newCameraMatrix=K),
        True,
        f"undistorted ({cal.source})",
    )


def record(
    m: PhotoMeasurement | None,
    *,
    photo: str,
    epoch: str,
    crack: str | None,
    limit_mm: float | None,
    overlay: str | None,
    reason: str = "",
    undistortion: str = "",
) -> CrackMeasurement:
    """The record of one close-up (failed when `m` is None)."""
    if m is None:
        return CrackMeasurement(
            photo=photo, epoch=epoch, crack=crack, status="failed", reason=reason,
            gsd_mm_per_px=None, width_profile=(), max_width_mm=None, max_at_px=None,
            mean_width_mm=None, exceeds_limit=None, limit_mm=limit_mm, overlay=None,
            undistortion=undistortion,
        )  # fmt: skip
    mx = m.max_station()
    ref = m.reference
    return CrackMeasurement(
        photo=photo,
        epoch=epoch,
        crack=crack,
        status="ok",
        reason="",
        gsd_mm_per_px=m.gsd_mm_per_px,
        width_profile=tuple(
            WidthSample(
                s_mm=s.s_mm,
                width_mm=s.width_mm,
                sigma_mm=s.sigma_mm,
                x_px=s.x_px,
                y_px=s.y_px,
                width_px=s.width_px,
            )
            for s in m.stations
        ),  # fmt: skip
        max_width_mm=mx.width_mm,
        max_sigma_mm=mx.sigma_mm,
        max_at_px=(mx.x_px, mx.y_px),
        mean_width_mm=float(np.mean(m.widths_mm)),
        exceeds_limit=bool(limit_mm is not None and mx.width_mm > limit_mm),
        limit_mm=limit_mm,
        overlay=overlay,
        marker=ReferenceEntry(
            kind=ref.kind,
            id=ref.marker_id,
            corners_px=ref.corners_px,
            side_px=ref.side_px,
            obliquity_deg=ref.obliquity_deg,
            H_plane_px=ref.H_plane_px,
        ),  # fmt: skip
        floor=m.floor,
        floor_from=m.floor_from,
        blur_px=m.blur_px,
        crack_length_mm=float(m.stations[-1].s_mm),
        undistortion=undistortion,
    )


def _overlay_png(image: np.ndarray, m: PhotoMeasurement, limit_mm: float | None) -> bytes:
    ov = draw_overlay(image, m, limit_mm=limit_mm)
    s = OVERLAY_MAX_PX / max(ov.shape[:2])
    if s < 1:
        ov = cv2.resize(ov, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", ov)
    return buf.tobytes()


@writes_site("cracks")
def run(
    site: SiteFolder,
    *,
    config: CracksConfig | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> CracksResult:
    """Measure every close-up of the site (see the module docstring)."""
    params = (config or CracksConfig()).measure
    cfg = site.load_config()
    timer = Timer()
    photos = closeup_photos(site)
    if not photos:
        logger.info("cracks: no close-ups under %s: nothing to measure", site.closeups_dir)
        report = site.write_report(
            "cracks", {"status": "no close-ups", "seconds": {}, "n_photos": 0}
        )
        return CracksResult(report=report, n_photos=0, n_ok=0, n_failed=0, n_skipped=0, records=())
    cache = site.cache
    resolver = CameraResolver(site, cfg)
    items = [(e, p) for e, ps in photos.items() for p in ps]
    ship = ships_inputs()
    n_ok = n_failed = n_skipped = 0
    written: dict[str, Path] = {}
    summary: dict[str, dict[str, Any]] = {}
    not_undistorted: dict[str, str] = {}
    fps: dict[str, str] = {}
    jobs: list[_CloseupJob] = []
    for epoch, photo in items:
        rel = photo.relative_to(site.root).as_posix()
        crack = _crack_for(cfg, photo)
        limit = (
            crack.width_limit_mm if crack and crack.width_limit_mm else None
        ) or cfg.thresholds.width_alert_mm
        out_json = record_path(site, epoch, photo)
        fps[rel] = fingerprint(
            files=[photo, *camera_files(site, cfg)],
            options={
                "params": params,
                "markers": cfg.markers,
                "crack": crack,
                "limit": limit,
                "v": FORMAT_VERSION,
                "cameras": cfg.cameras,
            },
        )
        if not force and cache.is_fresh(f"cracks:{rel}", fps[rel], [out_json]):
            n_skipped += 1
            written[rel] = out_json
            old = load_record(out_json)
            if old is not None:
                summary[rel] = {"photo": rel, "status": old.status, "max_width_mm": old.max_width_mm,
                                "reason": old.reason}  # fmt: skip
            continue
        jobs.append(
            _CloseupJob(
                site=site,
                cfg=cfg,
                params=params,
                epoch=epoch,
                photo=photo,
                crack=crack,
                limit_mm=limit,
                resolver=resolver,
                files=_shipped(site, cfg, photo) if ship else None,
            )  # fmt: skip
        )
    # every close-up is an independent task (fortezza.engine: here, or on a Dask
    # cluster); the results come back and are written here, atomically
    done = map_tasks(_measure_job, jobs)
    for job, res in track(done, "crack widths", total=len(jobs), show=show_progress):
        rel, rec = res.record.photo, res.record
        for name, sec in res.seconds.items():
            timer.seconds[name] = timer.seconds.get(name, 0.0) + sec
        out_json = record_path(site, job.epoch, job.photo)
        with timer("write"):
            if res.overlay_png is not None:
                atomic_write_bytes(out_json.with_suffix(".png"), res.overlay_png)
            write_record(out_json, rec)
        cache.store(f"cracks:{rel}", fps[rel])
        written[rel] = out_json
        if res.not_undistorted is not None:
            not_undistorted[rel] = res.not_undistorted
        if rec.status == "ok":
            n_ok += 1
        else:
            n_failed += 1
            logger.warning("cracks: %s: %s", rel, rec.reason)
        summary[rel] = {"photo": rel, "status": rec.status, "max_width_mm": rec.max_width_mm,
                        "reason": rec.reason}  # fmt: skip
    order = [p.relative_to(site.root).as_posix() for _, p in items]  # the report's order
    report = site.write_report(
        "cracks",
        {
            "status": "ok",
            "seconds": timer.seconds,
            "n_photos": len(items),
            "n_ok": n_ok,
            "n_failed": n_failed,
            "n_skipped": n_skipped,
            "photos": [summary[r] for r in order if r in summary],
            "not_undistorted": {r: not_undistorted[r] for r in order if r in not_undistorted},
        },
    )
    return CracksResult(
        report=report,
        n_photos=len(items),
        n_ok=n_ok,
        n_failed=n_failed,
        n_skipped=n_skipped,
        records=tuple(written[r] for r in order if r in written),
    )


@dataclass(frozen=True, kw_only=True)
class _CloseupJob:
    """One close-up to measure: a task of `fortezza.engine.map_tasks` (it pickles)."""

    site: SiteFolder
    cfg: SiteConfig
    params: MeasureParams
    epoch: str
    photo: Path
    crack: Crack | None
    limit_mm: float | None
    resolver: CameraResolver
    files: SiteFiles | None = None
    """The site files the task reads, when the workers do not see the site folder
    (`fortezza process --ship-inputs`); None: read from `site`."""

    def on_site(self, site: SiteFolder) -> _CloseupJob:
        """This job on `site`, a copy of its files (`fortezza.engine.shipped_task`)."""
        photo = site.root / self.photo.relative_to(self.site.root)
        resolver = CameraResolver(site, self.cfg)
        return replace(self, site=site, photo=photo, resolver=resolver, files=None)


@dataclass(frozen=True, kw_only=True)
class _CloseupResult:
    record: CrackMeasurement
    overlay_png: bytes | None
    """The overlay picture to write next to the record (None: no measurement)."""
    not_undistorted: str | None
    """Why the photo could not be undistorted (None: it was, or it was unreadable)."""
    seconds: dict[str, float]


def _shipped(site: SiteFolder, cfg: SiteConfig, photo: Path) -> SiteFiles:
    """What a task measuring `photo` reads, packed: the photo, site.toml, the cameras'
    files, and model/sparse (whose SfM self-calibration a camera may use)."""
    sparse = site.model_dir / "sparse"
    files = [photo, site.config_path, *camera_files(site, cfg)]
    files += sorted(p for p in sparse.rglob("*") if p.is_file()) if sparse.is_dir() else []
    return SiteFiles.pack(site.root, files)


@shipped_task
def _measure_job(job: _CloseupJob) -> _CloseupResult:
    """One close-up measured: its record and overlay picture, written by the caller.

    A job carrying its files measures a copy of them, unpacked in a temporary folder.
    """
    timer = Timer()
    rel = job.photo.relative_to(job.site.root).as_posix()
    not_undistorted = None
    with timer("measure"):
        image = cv2.imread(str(job.photo), cv2.IMREAD_COLOR)
        note = ""
        try:
            if image is None:
                raise UserError(f"{rel}: not a readable image")
            image, undistorted, note = undistort_closeup(image, job.photo, job.resolver)
            if not undistorted:
                not_undistorted = note
            m = measure_with_site_marker(image, job.cfg, job.params)
            reason = ""
        except UserError as e:
            m, reason = None, str(e)
    out_png = record_path(job.site, job.epoch, job.photo).with_suffix(".png")
    rec = record(m, photo=rel, epoch=job.epoch, crack=job.crack.id if job.crack else None,
                 limit_mm=job.limit_mm, overlay=out_png.relative_to(job.site.root).as_posix()
                 if m is not None else None, reason=reason, undistortion=note)  # fmt: skip
    png = None
    if m is not None and image is not None:
        with timer("overlay"):
            png = _overlay_png(image, m, job.limit_mm)
    return _CloseupResult(
        record=rec, overlay_png=png, not_undistorted=not_undistorted, seconds=timer.seconds
    )
