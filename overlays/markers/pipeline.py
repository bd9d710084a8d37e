"""`fortezza markers`: marker map and crack measures of every epoch.

For each epoch under photos/ (the reference epoch first): detect the site's markers
in every photo (`observe.py`), build the marker-only map (`maps.py`), bring it into
the site frame (`register.py`) and measure every pair (`measures.py`), writing
`markers/<epoch>.json` and `reports/markers.json`.

Why a marker-only map at every epoch, the reference one included, by default: the
reference epoch is also triangulated from the SfM poses of model/sparse
(`sfm_map.py`, written as a cross-check, or used with reference_map="sfm"), but
measured on the sample site the SfM cameras (~0.3 px) disagree with the edge-fitted
corners (~0.03 px) by σ0 ≈ 2, and a reference made by another estimator than the
later epochs' does not cancel its systematic effects in the changes (opening-change
RMSE 0.106 mm vs 0.017 mm). The SfM model puts the reference map into the site
frame when no marker is surveyed. docs/markers.md has the measurements.

Unchanged epochs are skipped (StepCache keyed on the photos, site.toml, the
calibration files, model/sparse for the reference, and the reference epoch's result
for the others); an epoch that fails is written as "n.a." and does not touch the
others.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from fortezza.errors import UserError
from fortezza.io import Timer, atomic_write_json, fingerprint, read_json
from fortezza.site import SiteFolder, writes_site
from overlays.markers.cameras import CameraResolver
from overlays.markers.choices import ReferenceMap
from overlays.markers.epoch import (
    SiteMap,
    measure_epoch,
    na_epoch,
    site_map_from_json,
)
from overlays.markers.io import epoch_path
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
    files = list(site.epoch_photos(epoch)) + [site.config_path]
    cfg = site.load_config()
    files += [site.root / c.calibration for c in cfg.cameras if c.calibration]
    files = [f for f in files if f.exists()]
    sparse = site.model_dir / "sparse"
    # only the reference epoch uses model/sparse; later ones follow via its fingerprint
    if is_reference and sparse.is_dir():
        files += sorted(p for p in sparse.rglob("*") if p.is_file())
    return files


def _json_tone(tone: dict[str, dict]) -> dict[str, dict]:
    def clean(v):
        return None if isinstance(v, float) and not math.isfinite(v) else v

    return {cam: {k: clean(v) for k, v in t.items()} for cam, t in tone.items()}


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
    summary: dict[str, dict] = {}
    reference: SiteMap | None = None
    ref_fp = ""
    ref_tone: dict[str, dict] = {}
    outputs = []
    for epoch in order:
        is_ref = epoch == ref
        out_path = epoch_path(site, epoch)
        fp = fingerprint(
            files=_inputs(site, epoch, is_ref),
            options={
                "v": ALGORITHM_VERSION,
                "epoch": epoch,
                "ref": ref,
                "ref_fp": ref_fp,
                "reference_map": reference_map,
            },
        )
        key = f"markers/{epoch}"
        if not force and cache.is_fresh(key, fp, [out_path]):
            data = read_json(out_path)
            results[epoch] = "unchanged"
        else:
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
                            tone_reference=ref_tone,
                        )
                    with timer("maps and measures"):
                        data, _ = measure_epoch(
                            site,
                            cfg,
                            obs,
                            reference=reference,
                            is_reference=is_ref,
                            ref_source=None if reference is None else reference.source,
                            reference_map=reference_map,
                        )
                except UserError:
                    raise
                except Exception as e:  # one epoch's failure must not stop the others
                    logger.exception("epoch %s failed", epoch)
                    data = na_epoch(epoch, None, f"failed: {type(e).__name__}: {e}", 0)
                else:
                    data["tone"] = _json_tone(obs.tone)
            data["seconds"] = round(time.perf_counter() - t0, 2)
            atomic_write_json(out_path, data)
            cache.store(key, fp)
            results[epoch] = data["status"]
        for w in data.get("warnings", []):
            logger.warning("%s: %s", epoch, w)
        if data["status"] != "ok":
            logger.warning("epoch %s: n.a. (%s)", epoch, data.get("reason"))
        if is_ref:
            reference = site_map_from_json(data)
            ref_fp = fp
            ref_tone = data.get("tone") or {}
        outputs.append(out_path)
        summary[epoch] = {
            "status": data["status"],
            "reason": data.get("reason"),
            "n_images": data.get("n_images"),
            "n_images_used": data.get("n_images_used"),
            "n_markers": len(data.get("markers", [])),
            "registration": (data.get("registration") or {}).get("source"),
            "registration_residual_mm": (data.get("registration") or {}).get("residual_mm"),
            "sigma0": data.get("sigma0"),
            "seconds": data.get("seconds"),
            "n_warnings": len(data.get("warnings", [])),
        }
    latest = next(
        (read_json(epoch_path(site, e)) for e in reversed(epochs) if summary[e]["status"] == "ok"),
        None,
    )
    headline = {}
    if latest is not None:
        ops = [p["opening_mm"] for p in latest["pairs"] if p.get("opening_mm") is not None]
        headline = {
            "latest_epoch": latest["epoch"],
            "max_abs_opening_mm": max((abs(o) for o in ops), default=None),
        }
    report = site.write_report(
        "markers",
        {
            "seconds": {k: round(v, 2) for k, v in timer.seconds.items()},
            "reference_epoch": ref,
            "epochs": {e: summary[e] for e in epochs},
            **headline,
        },
    )
    return MarkersResult(report=report, epochs=results, outputs=tuple(outputs))
