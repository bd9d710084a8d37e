"""Progress bars for long steps, quiet in tests.

Library code takes ``show_progress: bool`` and uses `track` or `bar`; the bar is
drawn on stderr with rich, so that stdout stays clean for URLs and tables.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator, Sized
from typing import TypeVar

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

T = TypeVar("T")

_console = Console(stderr=True)


def _progress() -> Progress:
    return Progress(
        SpinnerColumn(),
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=_console,
        transient=False,
    )


def track(
    items: Iterable[T], description: str, *, total: int | None = None, show: bool = True
) -> Iterator[T]:
    """Iterate `items`, drawing a bar when `show` (and stderr is a terminal or CI log)."""
    if not show:
        yield from items
        return
    if total is None and isinstance(items, Sized):
        total = len(items)
    with _progress() as p:
        task = p.add_task(description, total=total)
        for item in items:
            yield item
            p.advance(task)


@contextlib.contextmanager
def bar(
    description: str, *, total: float | None, show: bool = True
) -> Iterator[Callable[..., None]]:
    """A bar driven by a callback: ``advance(n=1)`` or ``advance(completed=k)``.

    Suits callbacks from libraries (pycolmap's per-image callback, say).
    """
    if not show:
        yield lambda *a, **k: None
        return
    with _progress() as p:
        task = p.add_task(description, total=total)

        def advance(
            n: float = 1, *, completed: float | None = None, total: float | None = None
        ) -> None:
            if total is not None:
                p.update(task, total=total)
            if completed is not None:
                p.update(task, completed=completed)
            else:
                p.advance(task, n)

        yield advance
