"""Distributed markers step: one Dask worker against two, and the local in-process run.

    OMP_NUM_THREADS=1 python -m bench.distributed --cache DIR [--preset full|quick]
        [--seed N] [--epochs N] [--only-generate]

The site: the sample site of the preset (default full: twelve monthly epochs of 18
monitoring photos at 5184×3456, and the reference epoch's survey), generated once into
DIR/<preset>-seed<N> (`--only-generate` stops there: the generation is the long part,
run it beforehand) and never modified: every run works on a copy whose photos are
links to it. Not processed by `fortezza process` (no model/sparse): the markers step
puts each epoch in the site frame by the surveyed markers, as it does with a model.

Three runs of the markers step from scratch (all epochs: the reference epoch first, one
task, then every later epoch, one task each, all at once), each in a fresh copy: in
this process (`local`), on a `distributed.LocalCluster` of one worker process, and of
two (one thread each; worker start-up outside the timed span). Then the same two
clusters on the later epochs alone (the reference epoch unchanged, cached), the part
that parallelises. CPU seconds over the timed span, per epoch measured: of the
worker processes (this process's children), and of this process (the driver). Every run's JSON
(`markers/<epoch>.json`, `reports/markers.json`, timings `seconds`, `finished_at`,
`host` left out) is compared with the local run's, byte for byte; differences are
listed.

The figures are only meaningful on an otherwise idle machine (2 cores: two workers
need both): run it in a quiet window.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psutil

from bench.harness import Table, main_guard, write_tables
from fortezza.engine import connect
from fortezza.io import dumps_json
from fortezza.site import SiteFolder
from overlays.markers.io import epoch_json, read_epoch

TIMING_KEYS = {"seconds", "finished_at", "host"}


def _args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m bench.distributed")
    ap.add_argument("--cache", type=Path, required=True, help="where the sample site is kept")
    ap.add_argument("--preset", default="full", choices=["full", "quick"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=0, help="the first N epochs only (0: all)")
    ap.add_argument("--only-generate", action="store_true", help="generate the site and stop")
    return ap.parse_args()


def _work_copy(src: SiteFolder, dst: Path, epochs: list[str]) -> SiteFolder:
    """`src`'s site.toml and `epochs`' photos (links), nothing else: a fresh site."""
    dst.mkdir(parents=True)
    shutil.copy2(src.config_path, dst / src.config_path.name)
    for e in epochs:
        for p in src.epoch_photos(e):
            link = dst / p.relative_to(src.root)
            link.parent.mkdir(parents=True, exist_ok=True)
            link.symlink_to(p.resolve())
    return SiteFolder(dst)


def without_timings(v: Any) -> Any:
    """A site file's JSON without its timings and host (which differ run to run)."""
    if isinstance(v, dict):
        return {k: without_timings(x) for k, x in v.items() if k not in TIMING_KEYS}
    if isinstance(v, list):
        return [without_timings(x) for x in v]
    return v


def _outputs(site: SiteFolder) -> dict[str, Any]:
    """{file: its record as written, without timings}, each read through its owner."""
    out: dict[str, Any] = {
        f.name: without_timings(epoch_json(read_epoch(f)))
        for f in sorted(site.markers_dir.glob("*.json"))
    }
    out["reports/markers.json"] = without_timings(site.read_report("markers"))
    return out


def _leaves(v: Any, path: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(v, dict):
        for k, x in v.items():
            yield from _leaves(x, f"{path}.{k}" if path else str(k))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            yield from _leaves(x, f"{path}[{i}]")
    else:
        yield path, v


def _differences(a: dict[str, Any], b: dict[str, Any], limit: int = 5) -> list[str]:
    """The values that differ between two runs' outputs (the first `limit`), and the
    largest relative difference of the numbers; [] when the JSON is the same."""
    if dumps_json(a) == dumps_json(b):
        return []
    la, lb = dict(_leaves(a)), dict(_leaves(b))
    out: list[str] = []
    worst, n = 0.0, 0
    for k in sorted(la.keys() | lb.keys()):
        x, y = la.get(k, "(absent)"), lb.get(k, "(absent)")
        if x == y:
            continue
        n += 1
        if isinstance(x, float) and isinstance(y, float):
            worst = max(worst, abs(x - y) / max(abs(x), abs(y), 1e-300))
        if len(out) < limit:
            out.append(f"{k}: {x!r} vs {y!r}")
    return [*out, f"{n} values differ, numbers by at most {worst:.1e} (relative)"]


def _cpu_s() -> tuple[float, float]:
    """CPU seconds of this process (the driver; with a LocalCluster, its scheduler too)
    and of its live children (the worker processes and their nannies)."""
    me = psutil.Process()
    kids = 0.0
    for c in me.children(recursive=True):
        with contextlib.suppress(psutil.NoSuchProcess):  # a worker that ended
            kids += sum(c.cpu_times()[:2])
    return sum(me.cpu_times()[:2]), kids


def _timed(site: SiteFolder, address: str | None) -> tuple[float, float, float, int]:
    """(wall s, driver CPU s, workers' CPU s, epochs measured) of the markers step."""
    from overlays.markers.pipeline import run as markers

    with connect(address, [site.root]):
        (d0, w0), t0 = _cpu_s(), time.perf_counter()
        result = markers(site, show_progress=False)
        wall = time.perf_counter() - t0
        d1, w1 = _cpu_s()
    bad = {e: s for e, s in result.epochs.items() if s not in ("ok", "unchanged")}
    if bad:
        raise SystemExit(f"epochs not measured: {bad}")
    return wall, d1 - d0, w1 - w0, sum(s != "unchanged" for s in result.epochs.values())


def main() -> None:
    main_guard("distributed")
    args = _args()
    from distributed import LocalCluster

    from sample_site.generate import generate_site

    os.environ.setdefault("OMP_NUM_THREADS", "1")  # inherited by the worker processes
    t0 = time.perf_counter()
    src = generate_site(args.cache / f"{args.preset}-seed{args.seed}", preset=args.preset,
                        seed=args.seed)  # fmt: skip
    gen = src.read_report("sample_site") or {}
    print(f"site {src.root}: ready in {time.perf_counter() - t0:.0f} s "
          f"(generated in {gen.get('seconds', {}).get('total', '?')} s, "
          f"{gen.get('cpu_seconds', '?')} CPU-s)", flush=True)  # fmt: skip
    if args.only_generate:
        return
    epochs = src.epochs()[: args.epochs or None]
    engines = {"local, in process": 0, "Dask, 1 worker": 1, "Dask, 2 workers": 2}
    rows: dict[tuple[str, str], tuple[float, float, float, int, str]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-distributed-") as tmp:
        local: dict[str, Any] = {}
        for name, workers in engines.items():
            for part in ("all epochs", "later epochs"):
                if part == "later epochs" and not workers:
                    continue  # the local run is the reference of the comparison
                site_dir = Path(tmp) / f"{workers}"
                if part == "all epochs":
                    site = _work_copy(src, site_dir, epochs)
                else:  # the same copy: reference cached, the later epochs measured again
                    site = SiteFolder(site_dir)
                    for e in epochs[1:]:
                        (site.markers_dir / f"{e}.json").unlink()
                if workers:
                    with LocalCluster(n_workers=workers, threads_per_worker=1,
                                      dashboard_address=":0") as cluster:  # fmt: skip
                        wall, cpu, cpu_w, n = _timed(site, cluster.scheduler_address)
                else:
                    wall, cpu, cpu_w, n = _timed(site, None)
                out = _outputs(site)
                if not workers:
                    local = out
                diff = _differences(local, out)
                same = "identical" if not diff else "; ".join(diff)
                rows[name, part] = (wall, cpu, cpu_w, n, same)
                print(f"{name}, {part}: {wall:.1f} s wall, CPU-s {cpu:.1f} here + "
                      f"{cpu_w:.1f} workers, {n} epochs", flush=True)  # fmt: skip
    tables = []
    for part in ("all epochs", "later epochs"):
        one = rows["Dask, 1 worker", part][0]
        what = (
            f"all {len(epochs)} epochs from scratch (the reference first)"
            if part == "all epochs"
            else f"the {len(epochs) - 1} later epochs (reference unchanged)"
        )
        t = Table(
            f"Markers step, preset {args.preset}: {what}",
            ["engine", "wall s", "speed-up vs 1 worker", "CPU s / epoch, workers",
             "CPU s / epoch, driver", "epochs measured", "JSON vs the local run"],
        )  # fmt: skip
        for name in engines:
            if (name, part) in rows:
                wall, cpu, cpu_w, n, same = rows[name, part]
                t.add(name, wall, one / wall, cpu_w / n, cpu / n, n, same)
        tables.append(t)
    load = os.getloadavg()
    tables[-1].note = (
        f"Load average at the end: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1, 5, 15 min) "
        f"on {os.cpu_count()} cores: wall times and the speed-up only mean something "
        "when nothing else ran. CPU s over the timed span, per epoch measured: the worker "
        "processes (and their nannies), and the driver (this process: the step's own "
        "work when local; with a LocalCluster also its scheduler and client, whose "
        "event loops cost CPU for every second the run lasts)."
    )
    write_tables(
        "distributed",
        tables,
        command="OMP_NUM_THREADS=1 python -m bench.distributed --cache DIR"
        + (f" --preset {args.preset}" if args.preset != "full" else "")
        + (f" --epochs {args.epochs}" if args.epochs else ""),
        intro=__doc__.split("\n\n", 2)[2] if __doc__ else "",
    )


if __name__ == "__main__":
    main()
