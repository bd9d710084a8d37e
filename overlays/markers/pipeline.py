"""`fortezza markers`: marker map and crack measures of every epoch.

For each epoch under photos/ (the reference epoch first): detect the site's markers
in every photo (`observe.py`), build the marker-only map (`maps.py`), bring it into
the site frame (`register.py`) and measure every pair (`measures.py`), writing
`markers/<epoch>.json` and `reports/markers.json`.

Why a marker-only map at every epoch, the reference one included, by default: the
reference epoch is also triangulated from the SfM poses of model/sparse
(`sfm_map.py`, written as a cross-check, or used with reference_map="sfm"), but the
SfM cameras are less precise than the edge-fitted marker corners, and a reference
made by another estimator than the later epochs' does not cancel its systematic
effects in the changes; the table comparing the two is in docs/markers.md
("Reference map from the SfM poses"). The SfM model puts the reference map into the
site frame when no marker is surveyed.

Unchanged epochs are skipped (StepCache keyed on the photos, site.toml, the
calibration files, model/sparse for the reference, and the reference epoch's result
for the others); an epoch that fails is written as "n.a." and does not touch the
others.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from fortezza.config import SiteConfig
from fortezza.engine import SiteFiles, map_tasks, shipped_task, ships_inputs
from fortezza.errors import UserError
from fortezza.formats import FormatError
from fortezza.io import Timer, fingerprint
from fortezza.site import SiteFolder, writes_site
from overlays.markers.cameras import CameraResolver, camera_files
from overlays.markers.choices import ReferenceMap
from overlays.markers.epoch import (
    SiteMap,
    measure_epoch,
    site_map_from_record,
)
from overlays.markers.io import EpochMarkers, epoch_path, read_epoch, tone_entries, write_epoch
from overlays.markers.observe import observe_epoch

logger = logging.getLogger(__name__)

ALGORITHM_VERSION = "markers-11"
"""Bumped when results would change for the same inputs (invalidates the cache)."""


@dataclass(frozen=True, kw_only=True)
class MarkersConfig:
    """Options of the step (the markers themselves are declared in site.toml)."""

    reference_map: ReferenceMap = "markers"
    """How the reference epoch is mapped: "markers" (marker-only map, as every later
    epoch) or "sfm" (triangulated from the SfM poses of model/sparse); see
    `epoch.measure_epoch` and the module docstring."""


@dataclass(frozen=True, kw_only=True)
class MarkersResult:
    report: Path
    """reports/markers.json."""
    epochs: dict[str, str] = field(default_factory=dict)
    """Epoch → "ok" | "n.a." | "unchanged"."""
    outputs: tuple[Path, ...] = ()
    """markers/<epoch>.json of every epoch measured or unchanged."""
    nothing_to_do: str | None = None
    """Why the step had nothing to measure (no marker declared, no epoch), else None."""


def _inputs(site: SiteFolder, epoch: str, is_reference: bool) -> list[Path]:
    """The files an epoch's measure reads (its fingerprint; what a shipped task carries)."""
    files = list(site.epoch_photos(epoch)) + [site.config_path]
    files += camera_files(site, site.load_config())
    files = [f for f in files if f.is_file()]
    sparse = site.model_dir / "sparse"
    # only the reference epoch uses model/sparse; later ones follow via its fingerprint
    if is_reference and sparse.is_dir():
        files += sorted(p for p in sparse.rglob("*") if p.is_file())
    return files


@writes_site("markers")
def run(
    site: SiteFolder,
    *,
    config: MarkersConfig | None = None,
    force: bool = False,
    show_progress: bool = True,
) -> MarkersResult:
    """Marker maps and pair measures of every epoch of `site` (see the module docstring).

    A site without declared markers (or without epochs) has nothing to measure: the
    report says so and the step returns, so that `fortezza process` goes on.
    """
    reference_map = (config or MarkersConfig()).reference_map
    cfg = site.load_config()
    epochs = site.epochs()
    timer = Timer()
    nothing = (
        f"no [[markers.list]] in {site.config_path.name}: nothing to measure "
        "(declare each marker's id and size_m to measure pairs)"
        if not cfg.markers.list
        else "no epoch folders under photos/"
        if not epochs
        else None
    )
    if nothing is not None:
        logger.info("markers: %s", nothing)
        report = site.write_report(
            "markers", {"seconds": {}, "epochs": {}, "status": "nothing to do", "note": nothing}
        )
        return MarkersResult(report=report, nothing_to_do=nothing)
    try:
        ref = site.reference_epoch(cfg)
    except UserError:
        ref = epochs[0]
    order = [ref] + [e for e in epochs if e != ref]
    resolver = CameraResolver(site, cfg)
    cache = site.cache
    results: dict[str, str] = {}
    records: dict[str, EpochMarkers] = {}
    reference: SiteMap | None = None
    ref_fp = ""
    ref_tone: dict[str, dict] = {}
    outputs = []
    fps: dict[str, str] = {}
    # the reference first, then every other epoch: independent tasks given the
    # reference (fortezza.engine: here, or on a Dask cluster); results come back and
    # are written here, atomically, as each finishes
    for group in ([ref], order[1:]):
        jobs = []
        for epoch in group:
            is_ref = epoch == ref
            out_path = epoch_path(site, epoch)
            fps[epoch] = fingerprint(
                files=_inputs(site, epoch, is_ref),
                options={
                    "v": ALGORITHM_VERSION,
                    "epoch": epoch,
                    "ref": ref,
                    "ref_fp": ref_fp,
                    "reference_map": reference_map,
                },
            )
            if not force and cache.is_fresh(f"markers/{epoch}", fps[epoch], [out_path]):
                try:
                    records[epoch] = read_epoch(out_path)
                    results[epoch] = "unchanged"
                    continue
                except FormatError as e:
                    logger.warning("%s: measuring the epoch again", e)
            jobs.append(
                _EpochJob(
                    site=site,
                    cfg=cfg,
                    epoch=epoch,
                    resolver=resolver,
                    reference=reference,
                    is_reference=is_ref,
                    tone_reference=ref_tone,
                    reference_map=reference_map,
                    show_progress=show_progress,
                    files=_shipped(site, epoch) if ships_inputs() else None,
                )
            )
        for job, (rec, seconds) in map_tasks(_run_job, jobs):
            for name, sec in seconds.items():
                timer.seconds[name] = timer.seconds.get(name, 0.0) + sec
            write_epoch(site, rec)
            cache.store(f"markers/{job.epoch}", fps[job.epoch])
            results[job.epoch] = rec.status
            records[job.epoch] = rec
        for epoch in group:
            rec = records[epoch]
            for w in rec.warnings:
                logger.warning("%s: %s", epoch, w)
            if rec.status != "ok":
                logger.warning("epoch %s: n.a. (%s)", epoch, rec.reason)
            if epoch == ref:
                reference = site_map_from_record(rec)
                ref_fp = fps[epoch]
                ref_tone = rec.tone or {}
            outputs.append(epoch_path(site, epoch))
    latest = next((records[e] for e in reversed(epochs) if records[e].status == "ok"), None)
    headline = {}
    if latest is not None:
        ops = [p.opening_mm for p in latest.pairs if p.opening_mm is not None]
        headline = {
            "latest_epoch": latest.epoch,
            "max_abs_opening_mm": max((abs(o) for o in ops), default=None),
        }
    report = site.write_report(
        "markers",
        {
            "seconds": {k: round(v, 2) for k, v in timer.seconds.items()},
            "reference_epoch": ref,
            "epochs": {e: _summary(records[e]) for e in epochs},
            **headline,
        },
    )
    return MarkersResult(report=report, epochs=results, outputs=tuple(outputs))


@dataclass(frozen=True, kw_only=True)
class _EpochJob:
    """One epoch to measure: a task of `fortezza.engine.map_tasks` (it pickles)."""

    site: SiteFolder
    cfg: SiteConfig
    epoch: str
    resolver: CameraResolver
    reference: SiteMap | None
    is_reference: bool
    tone_reference: dict[str, dict]
    reference_map: ReferenceMap
    show_progress: bool
    files: SiteFiles | None = None
    """The site files the task reads, when the workers do not see the site folder
    (`fortezza process --ship-inputs`); None: read from `site`."""

    def on_site(self, site: SiteFolder) -> _EpochJob:
        """This job on `site`, a copy of its files (`fortezza.engine.shipped_task`)."""
        return replace(self, site=site, resolver=CameraResolver(site, self.cfg), files=None)


def _shipped(site: SiteFolder, epoch: str) -> SiteFiles:
    """What a task measuring `epoch` reads, packed (model/sparse too: the cameras'
    SfM self-calibration and the reference epoch's cross-check read it)."""
    files = _inputs(site, epoch, is_reference=True)
    packed = SiteFiles.pack(site.root, files)
    logger.info(
        "epoch %s: %d files, %.1f MB shipped", epoch, len(packed.files), packed.nbytes / 1e6
    )
    return packed


@shipped_task
def _run_job(job: _EpochJob) -> tuple[EpochMarkers, dict[str, float]]:
    """`_measure` of one job, with its own timer: (the record, its timings).

    A job carrying its files measures a copy of them, unpacked in a temporary folder.
    """
    timer = Timer()
    rec = _measure(
        job.site,
        job.cfg,
        job.epoch,
        resolver=job.resolver,
        timer=timer,
        reference=job.reference,
        is_reference=job.is_reference,
        tone_reference=job.tone_reference,
        reference_map=job.reference_map,
        show_progress=job.show_progress,
    )
    return rec, timer.seconds


def _measure(
    site: SiteFolder,
    cfg: SiteConfig,
    epoch: str,
    *,
    resolver: CameraResolver,
    timer: Timer,
    reference: SiteMap | None,
    is_reference: bool,
    tone_reference: dict[str, dict],
    reference_map: ReferenceMap,
    show_progress: bool,
) -> EpochMarkers:
    """One epoch measured; an unexpected failure gives an "n.a." record (one epoch's
    failure must not stop the others)."""
    t0 = time.perf_counter()
    with timer(f"epoch {epoch}"):
        try:
            with timer("detection"):
                obs = observe_epoch(
                    site,
                    cfg,
                    epoch,
                    resolver=resolver,
                    show_progress=show_progress,
                    tone_reference=tone_reference,
                )
            with timer("maps and measures"):
                rec, _ = measure_epoch(
                    site,
                    cfg,
                    obs,
                    reference=reference,
                    is_reference=is_reference,
                    ref_source=None if reference is None else reference.source,
                    reference_map=reference_map,
                )
        except UserError:
            raise
        except Exception as e:  # one epoch's failure must not stop the others
            logger.exception("epoch %s failed", epoch)
            rec = EpochMarkers.not_available(epoch, f"failed: {type(e).__name__}: {e}")
        else:
            rec = replace(rec, tone=tone_entries(obs.tone))
    return replace(rec, seconds=round(time.perf_counter() - t0, 2))


def _summary(e: EpochMarkers) -> dict:
    """An epoch's line of reports/markers.json."""
    reg = e.registration
    return {
        "status": e.status,
        "reason": e.reason,
        "n_images": e.n_images,
        "n_images_used": e.n_images_used,
        "n_markers": len(e.markers),
        "registration": None if reg is None else reg.source,
        "registration_residual_mm": None if reg is None else reg.residual_mm,
        "sigma0": e.sigma0,
        "seconds": e.seconds,
        "n_warnings": len(e.warnings),
    }
