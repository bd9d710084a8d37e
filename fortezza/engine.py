"""Where a step's independent tasks run: in this process, or on a Dask cluster.

A step that has independent units of work (the markers step: every epoch once the
reference epoch is mapped) hands them to `map_tasks(fn, items)`. Without a
scheduler (the default) the tasks run here, one after another, exactly as a plain
loop. Inside `connect(address)` they run on that Dask distributed cluster: each
task's result is shipped back to the driver, which writes it atomically, so workers
read the site folder but never write to it (see docs/distributed.md).

`connect` checks, before any work starts, that the scheduler answers, that it has
workers, and that every worker imports this same Fortezza (version) and sees the
site folders; each failure is a `UserError` with one line saying what to do.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import fortezza
from fortezza.errors import UserError

if TYPE_CHECKING:
    from distributed import Client

logger = logging.getLogger(__name__)

SCHEDULER_ENV = "FORTEZZA_SCHEDULER"
"""Environment variable naming the scheduler when `--scheduler` is not given."""

CONNECT_TIMEOUT_S = 10.0
WORKERS_TIMEOUT_S = 30.0

_T = TypeVar("_T")
_R = TypeVar("_R")

_client: contextvars.ContextVar[Client | None] = contextvars.ContextVar(
    "fortezza_dask_client", default=None
)


def scheduler_address(option: str | None) -> str | None:
    """The scheduler to use: `option`, else $FORTEZZA_SCHEDULER, else None (local)."""
    return option or os.environ.get(SCHEDULER_ENV) or None


def current_client() -> Client | None:
    """The Dask client `map_tasks` submits to (None: tasks run in this process)."""
    return _client.get()


def map_tasks(fn: Callable[[_T], _R], items: Sequence[_T]) -> Iterator[tuple[_T, _R]]:
    """(item, fn(item)) for every item, in the order the tasks finish.

    In this process (no `connect` around the call) that is the items' order. On a
    cluster, a task whose worker dies is run again on another worker (Dask's
    retries); a task that raises raises here. `fn` and the items must pickle.
    """
    client = current_client()
    if client is None or not items:
        for item in items:
            yield item, fn(item)
        return
    from distributed import as_completed

    futures = client.map(fn, list(items), pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    try:
        for fut in as_completed(futures, loop=client.loop):
            yield items[index[fut.key]], fut.result()
    finally:
        for f in futures:
            f.release()


def _probe(paths: list[str]) -> dict[str, Any]:
    """Run on every worker by `connect`: what Fortezza it imports, what it sees.

    Imports inside: the function travels by value (cloudpickle), so that a worker
    without Fortezza answers with the error instead of failing to unpickle it.
    """
    import importlib
    import os.path

    out: dict[str, Any] = {"missing": [p for p in paths if not os.path.isdir(p)]}
    try:
        mod = importlib.import_module("fortezza")
        importlib.import_module("overlays.markers.pipeline")
    except Exception as e:  # reported, one line per worker
        out["error"] = f"{type(e).__name__}: {e}"
        return out
    out["version"] = getattr(mod, "__version__", "?")
    return out


def check_workers(client: Client, sites: Sequence[Path]) -> int:
    """Refuse (UserError) workers that cannot run Fortezza's tasks; returns their count."""
    address = str(client.scheduler_info().get("address", "the scheduler's address"))
    try:
        client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
    except TimeoutError as e:
        raise UserError(
            f"the Dask scheduler at {address} has no worker after "
            f"{WORKERS_TIMEOUT_S:.0f} s: start some (`dask worker {address}`)"
        ) from e
    try:
        client.get_versions(check=True)
    except ValueError as e:
        first = str(e).strip().splitlines()[0]
        raise UserError(f"the Dask workers' packages differ from this machine's: {first}") from e
    answers = client.run(_by_value(_probe), [str(p.resolve()) for p in sites])
    problems = []
    for worker, a in sorted(answers.items()):
        if "error" in a:
            problems.append(f"{worker} cannot import Fortezza ({a['error']})")
        elif a["version"] != fortezza.__version__:
            problems.append(
                f"{worker} runs Fortezza {a['version']}, this is {fortezza.__version__}"
            )
        if a["missing"]:
            problems.append(f"{worker} does not see {', '.join(a['missing'])}")
    if problems:
        raise UserError(
            "the Dask workers cannot run this job: "
            + "; ".join(problems)
            + " (install the same Fortezza on every worker and put the site folders on a "
            "path they all see: docs/distributed.md)"
        )
    return len(answers)


def _by_value(fn: Callable[..., _R]) -> Callable[..., _R]:
    """`fn` re-made in `__main__`, which cloudpickle sends by value (not by its name)."""
    import types

    clone = types.FunctionType(
        fn.__code__, {"__builtins__": __builtins__}, fn.__name__, fn.__defaults__
    )
    clone.__qualname__ = f"<by value>.{fn.__name__}"
    clone.__module__ = "__main__"
    return clone


@contextlib.contextmanager
def connect(address: str | None, sites: Sequence[Path] = ()) -> Iterator[Client | None]:
    """Within it, `map_tasks` runs on the cluster at `address` (None: in this process).

    Connects and checks the workers (`check_workers`) before yielding, so that a bad
    cluster fails before any work starts.
    """
    if address is None:
        yield None
        return
    from distributed import Client

    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise UserError(
            f"cannot reach the Dask scheduler at {address} ({type(e).__name__}: {e}); "
            f"check the address, or leave out --scheduler / ${SCHEDULER_ENV} to run here"
        ) from e
    try:
        n = check_workers(client, sites)
        logger.info("running on the Dask cluster at %s (%d workers)", address, n)
        token = _client.set(client)
        try:
            yield client
        finally:
            _client.reset(token)
    finally:
        client.close()
