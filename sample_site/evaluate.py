"""`fortezza evaluate`: every topic's accuracy against the sample site's ground truth.

Each topic provides `sample_site/evaluate_<topic>.py` with `evaluate(site: SiteFolder)
-> dict` (headline figures first; nested dicts allowed). Topics whose module is not
there yet are reported as "not built"; a topic that fails reports its error, so
one broken evaluation never hides the others. Results go to `reports/accuracy.json`.
"""

from __future__ import annotations

import importlib
import logging
import time
from pathlib import Path
from typing import Any

from fortezza.errors import UserError
from fortezza.site import SiteFolder

logger = logging.getLogger(__name__)

TOPICS: tuple[str, ...] = ("reconstruct", "markers", "cracks", "crackmap", "monitoring")


def evaluate_site(root: Path | SiteFolder) -> dict[str, Any]:
    """Run every available topic evaluation; writes and returns reports/accuracy.json."""
    site = root if isinstance(root, SiteFolder) else SiteFolder(Path(root))
    if not site.root.is_dir():
        raise UserError(f"{site.root}: no such site folder")
    if not (site.ground_truth_dir / "manifest.json").is_file():
        raise UserError(
            f"{site.root} has no ground_truth/: only generated sample sites can be evaluated "
            "(make one with `fortezza sample-site OUT`)"
        )
    site.load_config()
    topics: dict[str, Any] = {}
    seconds: dict[str, float] = {}
    for topic in TOPICS:
        name = f"sample_site.evaluate_{topic}"
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:
                raise
            topics[topic] = {"status": "not built"}
            continue
        t0 = time.perf_counter()
        try:
            res = mod.evaluate(site)
            topics[topic] = {"status": "ok", **res}
        except UserError as e:
            topics[topic] = {"status": "n.a.", "reason": str(e)}
        except Exception as e:  # one topic's bug must not hide the others
            logger.exception("evaluation of %s failed", topic)
            topics[topic] = {"status": "failed", "reason": f"{type(e).__name__}: {e}"}
        seconds[topic] = round(time.perf_counter() - t0, 2)
    body = {"topics": topics, "seconds": seconds}
    site.write_report("accuracy", body)
    return body


def _flat(prefix: str, d: Any, out: list[tuple[str, str]]) -> None:
    if isinstance(d, dict):
        for k, v in d.items():
            _flat(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(d, float):
        out.append((prefix, f"{d:.4g}"))
    elif isinstance(d, int | str | bool) or d is None:
        out.append((prefix, str(d)))
    elif isinstance(d, list) and len(d) <= 4 and all(isinstance(x, int | float) for x in d):
        out.append((prefix, ", ".join(f"{x:.4g}" for x in d)))


def print_table(result: dict[str, Any]) -> None:
    """A rich table of the scalar figures of each topic (stdout)."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title="Accuracy against the ground truth")
    table.add_column("topic")
    table.add_column("figure", overflow="fold")
    table.add_column("value", justify="right")
    for topic, res in result["topics"].items():
        rows: list[tuple[str, str]] = []
        _flat("", res, rows)
        for i, (k, v) in enumerate(rows[:40]):
            table.add_row(topic if i == 0 else "", k, v)
    Console().print(table)
