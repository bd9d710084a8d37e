"""Tables for benchmarks: printed to the terminal and written as Markdown.

    table = Table("Sparse SfM: Fortezza vs COLMAP defaults", ["method", "time s", "registered"])
    table.add("COLMAP defaults", 81.2, 11)
    table.add("Fortezza", 30.4, 11)
    write_tables("reconstruct", [table], command="python -m bench.reconstruct")

Machines are shared and noisy: report medians over repeats (`median_time`) and
ratios against the baseline rather than absolute seconds.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table as RichTable

DOCS_BENCH = Path(__file__).resolve().parents[1] / "docs" / "bench"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if v != v:
            return "n.a."
        a = abs(v)
        if a == 0:
            return "0"
        if a >= 100:
            return f"{v:.0f}"
        if a >= 1:
            return f"{v:.2f}"
        return f"{v:.3g}"
    if v is None:
        return "n.a."
    return str(v)


@dataclass
class Table:
    title: str
    columns: Sequence[str]
    rows: list[list[Any]] = field(default_factory=list)
    note: str = ""

    def add(self, *values: Any) -> None:
        if len(values) != len(self.columns):
            raise ValueError(f"{self.title}: {len(values)} values for {len(self.columns)} columns")
        self.rows.append(list(values))

    def markdown(self) -> str:
        head = "| " + " | ".join(self.columns) + " |"
        sep = "|" + "|".join("---" for _ in self.columns) + "|"
        body = ["| " + " | ".join(_fmt(v) for v in r) + " |" for r in self.rows]
        text = "\n".join([f"### {self.title}", "", head, sep, *body])
        return text + (f"\n\n{self.note}" if self.note else "")

    def print(self, console: Console | None = None) -> None:
        t = RichTable(title=self.title, caption=self.note or None)
        for c in self.columns:
            t.add_column(c)
        for r in self.rows:
            t.add_row(*(_fmt(v) for v in r))
        (console or Console()).print(t)


def machine_line() -> str:
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, {dt.date.today().isoformat()}"
    )


def write_tables(topic: str, tables: Sequence[Table], *, command: str, intro: str = "") -> Path:
    """Print `tables` and write them to docs/bench/<topic>.md with the command that made them."""
    for t in tables:
        t.print()
    DOCS_BENCH.mkdir(parents=True, exist_ok=True)
    path = DOCS_BENCH / f"{topic}.md"
    parts = [
        f"# Benchmark: {topic}",
        "",
        intro,
        "",
        f"Made by `{command}` on {machine_line()}.",
        "",
        *(t.markdown() + "\n" for t in tables),
    ]
    path.write_text("\n".join(parts).replace("\n\n\n", "\n\n"), encoding="utf-8")
    return path


def median_time(fn: Callable[[], Any], *, repeat: int = 3) -> tuple[float, Any]:
    """Median wall time of `repeat` calls of `fn`, and the last result."""
    times = []
    result = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main_guard(topic: str) -> None:
    if "--help" in sys.argv:
        print(
            f"python -m bench.{topic}: prints the {topic} tables and writes docs/bench/{topic}.md"
        )
        sys.exit(0)
