"""The monitor on processed sample sites of several seeds, against their ground truth.

    fortezza sample-site S --preset quick --seed N && fortezza process S   # per seed
    # (the monitor needs only: fortezza process S --only markers --only monitor)
    python -m bench.monitoring_sites S0 S1 ... [--development 0,1]

For each site (a copy without photos, so the site itself is left as it is), the monitor
step is run again under the rule of docs/monitoring.md and, side by side in the same
process, under the rule it replaced (`AlertRule.previous()`, with its seasonal limit
of 3 σ), and `sample_site.evaluate_monitoring` compares the alerts with the truth: the
pairs flagged at the anomalous epoch, false pair alerts (any other epoch, except a
first crossing after the jump of a limit the truth exceeds), the crackmeter's and
tiltmeter's alerts away from the true jump, rate alerts on a series whose true rate is
below the limit, and the creep scenario built from the site's own crackmeter series.
`--development` names the seeds the rule was developed on; the others are held out.
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from unittest import mock

from bench.harness import Table, write_tables
from fortezza.site import SiteFolder
from overlays.monitoring import pipeline
from overlays.monitoring.verdicts import AlertRule, assess
from sample_site import evaluate_monitoring

#: What the monitor reads; photos, close-ups and the model are left behind.
KEEP = ("site.toml", "markers", "cracks", "sensors", "ground_truth")


@contextmanager
def _rule(rule: AlertRule | None) -> Iterator[None]:
    """Run the monitor (and the creep scenario) under `rule`; None: the default."""
    if rule is None:
        yield
        return

    def previous(*args: Any, **kw: Any) -> Any:
        kw["rule"] = rule
        kw["thresholds"] = dataclasses.replace(kw["thresholds"], seasonal_sigma=3.0)
        return assess(*args, **kw)

    with (
        mock.patch.object(pipeline, "assess", previous),
        mock.patch.object(evaluate_monitoring, "assess", previous),
    ):
        yield


def _copy(site: Path, dst: Path) -> SiteFolder:
    dst.mkdir(parents=True)
    for name in KEEP:
        src = site / name
        if src.is_dir():
            shutil.copytree(src, dst / name)
        elif src.is_file():
            shutil.copy2(src, dst / name)
    return SiteFolder(dst)


def _seed(site: Path) -> str:
    """The generator's seed, from its report (ground truth is the evaluation's only)."""
    report = SiteFolder(site).read_report("sample_site") or {}
    return str(report.get("seed", "?"))


def main() -> None:
    args = sys.argv[1:]
    dev: set[str] = set()
    if "--development" in args:
        i = args.index("--development")
        dev = set(args[i + 1].split(","))
        del args[i : i + 2]
    sites = [Path(a) for a in args if not a.startswith("-")]
    if not sites or "--help" in sys.argv:
        print(__doc__)
        sys.exit(0 if "--help" in sys.argv else 2)
    table = Table(
        "Quick sample sites: the injected anomaly and false alarms",
        [
            "seed", "split", "rule", "pairs flagged at the anomaly", "false pair alerts",
            "late pair alerts", "CM1 / TL1 jump alert h from truth", "false sensor alerts",
            "false rate alerts", "creep: rate alert days after start",
            "creep: alerts before it",
        ],
        note="Target: every pair flagged at the anomalous epoch, 0 false alarms. "
        "Late: a first crossing, after the jump, of a limit the true state exceeds.",
    )  # fmt: skip
    details: list[str] = []
    with tempfile.TemporaryDirectory(prefix="fortezza-bench-sites-") as tmp:
        for i, site in enumerate(sites):
            seed = _seed(site)
            for name, rule in (("previous (baseline)", AlertRule.previous()), ("this", None)):
                copy = _copy(site, Path(tmp) / f"{i}-{name.split()[0]}")
                with _rule(rule):
                    pipeline.run(copy, force=True, show_progress=False)
                    r = evaluate_monitoring.evaluate(copy)
                sensors = r.get("sensors", {})
                jump = " / ".join(
                    "–" if (v := sensors.get(k, {}).get("alert_time_error_h")) is None else f"{v:g}"
                    for k in ("CM1.opening", "TL1.tilt_y")
                )
                creep = r.get("creep_scenario", {})
                table.add(
                    seed, "development" if seed in dev else "held out", name,
                    f"{r['pairs_flagged_at_anomaly']} / {r['pairs']}",
                    r["false_pair_alerts"], r["late_pair_alerts"], jump,
                    r["false_sensor_alerts"], r["false_rate_alerts"],
                    creep.get("rate_alert_days_after_start"), creep.get("alerts_before_creep"),
                )  # fmt: skip
                for row in r.get("false_pair_alert_list", []):
                    details.append(
                        f"- seed {seed}, {name} rule: pair {row['pair']} {row['quantity']} "
                        f"at {row['epoch']}: {row['message']}"
                    )
                print(f"seed {seed} {name}: done", flush=True)
    if details:
        table.note += "\n\nFalse pair alerts:\n\n" + "\n".join(details)
    write_tables(
        "monitoring_sites",
        [table],
        command="python -m bench.monitoring_sites "
        + " ".join(str(s) for s in sites)
        + (f" --development {','.join(sorted(dev))}" if dev else ""),
        intro=(__doc__ or "").split("\n\n")[2].strip(),
    )


if __name__ == "__main__":
    main()
