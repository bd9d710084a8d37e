"""Distributed markers step: one Dask worker against two, and the local in-process run.

    OMP_NUM_THREADS=1 python -m bench.distributed [--site PROCESSED_QUICK_SITE] [--epochs N]

The site: a copy of the processed quick site (default
$FORTEZZA_TEST_SITE_CACHE/quick-seed0) whose reference epoch stays unchanged (cached)
and whose later epochs are re-measured as the tasks: their d3m photos (6 each), the
two real later epochs repeated under new dates up to N (default 4) so that two
workers have more than one task each. Every timed run measures the later epochs
again in the same copy (their results deleted first); outputs are compared with those
of a first, untimed local run (which also maps the reference epoch), timings
(`seconds`, `finished_at`, `host`) left out. Worker start-up is outside the timed span.
"""

from __future__ import annotations

import datetime as dt
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bench.harness import Table, main_guard, write_tables
from fortezza.engine import connect
from fortezza.io import dumps_json
from fortezza.site import SiteFolder
from overlays.markers.io import epoch_json, read_epoch

TIMING_KEYS = {"seconds", "finished_at", "host"}


def _arg(name: str, default: str) -> str:
    return sys.argv[sys.argv.index(name) + 1] if name in sys.argv else default


def _prepare(src: Path, dst: Path, n_epochs: int) -> SiteFolder:
    shutil.copytree(src, dst, symlinks=True)
    site = SiteFolder(dst)
    ref, *later = site.epochs()
    for e in later:
        for d in (dst / "photos" / e).iterdir():
            if d.name != "d3m":
                shutil.rmtree(d)
        (dst / "markers" / f"{e}.json").unlink(missing_ok=True)
    last = dt.date.fromisoformat(later[-1])
    for i in range(n_epochs - len(later)):
        new = (last + dt.timedelta(days=30 * (i + 1))).isoformat()
        shutil.copytree(dst / "photos" / later[i % len(later)], dst / "photos" / new)
    return site


def _outputs(site: SiteFolder) -> str:
    def strip(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if k not in TIMING_KEYS}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v

    # each file read back through its owner, the record compared as it is written
    out = {f.name: epoch_json(read_epoch(f)) for f in sorted(site.markers_dir.glob("*.json"))}
    out["reports/markers.json"] = site.read_report("markers")
    return dumps_json(strip(out))


def _outputs_after(
    markers: Callable[..., Any], site: SiteFolder, address: str | None
) -> tuple[float, str, int]:
    """(wall s, outputs, epochs measured) of the markers step after forgetting the
    later epochs' results (the reference epoch stays cached)."""
    for e in site.epochs()[1:]:
        (site.root / "markers" / f"{e}.json").unlink(missing_ok=True)
    with connect(address, [site.root]):
        t0 = time.perf_counter()
        result = markers(site, show_progress=False)
        wall = time.perf_counter() - t0
    measured = sum(s != "unchanged" for s in result.epochs.values())
    return wall, _outputs(site), measured


def main() -> None:
    main_guard("distributed")
    from distributed import LocalCluster

    from overlays.markers.pipeline import run as markers

    src = Path(
        _arg("--site", str(Path(os.environ.get("FORTEZZA_TEST_SITE_CACHE", ".")) / "quick-seed0"))
    )
    n_epochs = int(_arg("--epochs", "4"))
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # inherited by the worker processes
    table = Table(
        f"Markers step, {n_epochs} later epochs as tasks (reference unchanged)",
        ["engine", "wall s", "speed-up vs 1 worker", "epochs measured", "JSON = local run"],
    )
    with tempfile.TemporaryDirectory(prefix="bench-distributed-") as tmp:
        site = _prepare(src, Path(tmp) / "site", n_epochs)
        # untimed: maps the reference epoch (the step cache keys on absolute paths, so a
        # copied site starts afresh); each timed run then measures the later epochs only
        reference = _outputs_after(markers, site, None)[1]
        runs: dict[str, tuple[float, str, int]] = {}
        for name, workers in (
            ("local, in process", 0),
            ("Dask, 1 worker", 1),
            ("Dask, 2 workers", 2),
        ):
            if not workers:
                runs[name] = _outputs_after(markers, site, None)
                continue
            with LocalCluster(
                n_workers=workers, threads_per_worker=1, dashboard_address=None
            ) as cluster:
                runs[name] = _outputs_after(markers, site, cluster.scheduler_address)
        one = runs["Dask, 1 worker"][0]
        for name, (wall, out, measured) in runs.items():
            table.add(name, wall, one / wall, measured, "yes" if out == reference else "NO")
    load = os.getloadavg()
    table.note = (
        f"Load average before the last run ended: {load[0]:.1f} on {os.cpu_count()} cores "
        "(the machine is shared with other engineers' jobs: wall times and the speed-up "
        "are noisy, one run each). Worker start-up is outside the timed span."
    )
    write_tables(
        "distributed",
        [table],
        command="OMP_NUM_THREADS=1 python -m bench.distributed --site "
        f"$FORTEZZA_TEST_SITE_CACHE/quick-seed0 --epochs {n_epochs}",
        intro=__doc__.split("\n\n", 2)[2] if __doc__ else "",
    )


if __name__ == "__main__":
    main()
