"""Where a step's independent tasks run: in this process, or on a Dask cluster.

A step that has independent units of work (the markers step: every epoch once the
reference epoch is mapped) hands them to `map_tasks(fn, items)`. Without a
scheduler (the default) the tasks run here, one after another, exactly as a plain
loop. Inside `connect(address)` they run on that Dask distributed cluster: each
task's result is shipped back to the driver, which writes it atomically, so workers
read the site folder but never write to it (see docs/distributed.md).

Workers that do not see the driver's disk can still do the work: inside
`connect(address, ship_inputs=True)` (`fortezza process --ship-inputs`) each task
carries the site files it reads (`SiteFiles`: photos, site.toml, calibrations),
unpacked on the worker into a temporary folder that is deleted after the task.

`connect` checks, before any work starts, that the scheduler answers, that it has
workers, and that every worker imports this same Fortezza (version) and sees the
site folders (unless their inputs are shipped); each failure is a `UserError` with
one line saying what to do.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import logging
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, Self, TypeVar

import fortezza
from fortezza.errors import UserError
from fortezza.site import SiteFolder

if TYPE_CHECKING:
    from distributed import Client

logger = logging.getLogger(__name__)

SCHEDULER_ENV = "FORTEZZA_SCHEDULER"
"""Environment variable naming the scheduler when `--scheduler` is not given."""

CODE_PACKAGES = ("fortezza", "overlays", "reconstruct")
"""The packages whose source (every .py file) workers must share with the driver."""

CONNECT_TIMEOUT_S = 10.0
WORKERS_TIMEOUT_S = 30.0

_T = TypeVar("_T")
_R = TypeVar("_R")

_client: contextvars.ContextVar[Client | None] = contextvars.ContextVar(
    "fortezza_dask_client", default=None
)
_ship: contextvars.ContextVar[bool] = contextvars.ContextVar("fortezza_ship_inputs", default=False)


def scheduler_address(option: str | None) -> str | None:
    """The scheduler to use: `option`, else $FORTEZZA_SCHEDULER, else None (local)."""
    return option or os.environ.get(SCHEDULER_ENV) or None


def current_client() -> Client | None:
    """The Dask client `map_tasks` submits to (None: tasks run in this process)."""
    return _client.get()


def ships_inputs() -> bool:
    """Whether tasks must carry their input files (`SiteFiles`): inside
    `connect(..., ship_inputs=True)` on a cluster; never in this process."""
    return current_client() is not None and _ship.get()


@dataclass(frozen=True)
class SiteFiles:
    """Site-folder files a task carries to a worker that does not see the site.

    `pack` reads them on the driver (paths relative to the site root); on the worker,
    `unpacked()` writes them into a temporary site folder, yielded as its root and
    deleted afterwards, so the task reads the same bytes the driver would have read.
    """

    files: tuple[tuple[str, bytes], ...]
    """(path relative to the site root, POSIX; content)."""

    @classmethod
    def pack(cls, root: Path, paths: Iterable[Path]) -> SiteFiles:
        """The files `paths`, read now; a file outside `root` is a UserError (a task
        carries only site files, named relative to the site)."""
        root = root.resolve()
        seen: dict[str, bytes] = {}
        for p in paths:
            try:
                rel = p.resolve().relative_to(root).as_posix()
            except ValueError as e:
                raise UserError(
                    f"--ship-inputs: every file a task reads must be inside the site folder "
                    f"({e}); move the calibration / response files into it and name them "
                    "relative to it"
                ) from e
            if rel not in seen:
                seen[rel] = p.read_bytes()
        return cls(files=tuple(sorted(seen.items())))

    @property
    def nbytes(self) -> int:
        return sum(len(b) for _, b in self.files)

    @contextlib.contextmanager
    def unpacked(self) -> Iterator[Path]:
        tmp = Path(tempfile.mkdtemp(prefix="fortezza-task-"))
        try:
            for rel, data in self.files:
                dst = tmp / rel
                if not dst.resolve().is_relative_to(tmp.resolve()):
                    raise ValueError(f"{rel}: outside the site folder")
                dst.parent.mkdir(parents=True, exist_ok=True)
                dst.write_bytes(data)
            yield tmp
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


class ShippableTask(Protocol):
    """A step's task that may carry the site files it reads (`SiteFiles`)."""

    @property
    def files(self) -> SiteFiles | None: ...

    def on_site(self, site: SiteFolder) -> Self:
        """This task reading `site` (a copy of its own site's files), carrying none."""
        ...


_S = TypeVar("_S", bound=ShippableTask)


def shipped_task(fn: Callable[[_S], _R]) -> Callable[[_S], _R]:
    """`fn` for tasks that may carry their files: a task that does runs on a copy of
    them, unpacked in a temporary site folder (deleted afterwards) and handed to
    `fn` as `task.on_site(that folder)`; any other task is `fn(task)`."""

    @functools.wraps(fn)
    def run(task: _S) -> _R:
        if task.files is None:
            return fn(task)
        with task.files.unpacked() as root:
            return fn(task.on_site(SiteFolder(root)))

    return run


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

    with warnings.catch_warnings():
        if _ship.get():  # the tasks carry their files on purpose (logged by the step)
            warnings.filterwarnings("ignore", "Sending large graph", UserWarning)
        futures = client.map(fn, list(items), pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    try:
        for fut in as_completed(futures, loop=client.loop):
            yield items[index[fut.key]], fut.result()
    finally:
        for f in futures:
            f.release()


def _probe(paths: list[str], packages: tuple[str, ...] = CODE_PACKAGES) -> dict[str, Any]:
    """Run on every worker by `connect`: what Fortezza it imports, what it sees.

    Imports inside: the function travels by value (cloudpickle), so that a worker
    without Fortezza answers with the error instead of failing to unpickle it.
    """
    import hashlib
    import importlib
    import importlib.util
    import os.path
    import pathlib

    # a site folder is seen when its site.toml is (an empty mount point is not the site)
    out: dict[str, Any] = {
        "missing": [p for p in paths if not os.path.isfile(os.path.join(p, "site.toml"))]
    }
    try:
        mod = importlib.import_module("fortezza")
        importlib.import_module("overlays.markers.pipeline")
    except Exception as e:  # reported, one line per worker
        out["error"] = f"{type(e).__name__}: {e}"
        return out
    out["version"] = getattr(mod, "__version__", "?")
    # the code the tasks run, not only its version: an edited checkout is another code
    h = hashlib.sha256()
    for pkg in packages:
        spec = importlib.util.find_spec(pkg)
        for loc in (spec and spec.submodule_search_locations) or []:
            for f in sorted(pathlib.Path(loc).rglob("*.py")):
                h.update(f"{pkg}/{f.relative_to(loc).as_posix()}\0".encode())
                h.update(f.read_bytes())
    out["code"] = h.hexdigest()[:16]
    return out


def check_workers(client: Client, sites: Sequence[Path], *, ship_inputs: bool = False) -> int:
    """Refuse (UserError) workers that cannot run Fortezza's tasks; returns their count.

    With `ship_inputs` a worker that does not see a site folder is fine (its tasks
    carry their files), and it is said in the log.
    """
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
    here = _probe([])
    problems = []
    for worker, a in sorted(answers.items()):
        if "error" in a:
            problems.append(f"{worker} cannot import Fortezza ({a['error']})")
        elif a["version"] != fortezza.__version__:
            problems.append(
                f"{worker} runs Fortezza {a['version']}, this is {fortezza.__version__}"
            )
        elif a["code"] != here.get("code"):
            problems.append(
                f"{worker} runs other Fortezza code than this machine (same version "
                f"{fortezza.__version__}, different source files: an edited checkout?)"
            )
        if a["missing"] and ship_inputs:
            logger.info(
                "%s does not see %s: its tasks carry their input files",
                worker,
                ", ".join(a["missing"]),
            )
        elif a["missing"]:
            problems.append(f"{worker} does not see {', '.join(a['missing'])}")
    if problems:
        raise UserError(
            "the Dask workers cannot run this job: "
            + "; ".join(problems)
            + " (install the same Fortezza on every worker and put the site folders on a "
            "path they all see, or pass --ship-inputs to send each task its files: "
            "docs/distributed.md)"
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
def connect(
    address: str | None, sites: Sequence[Path] = (), *, ship_inputs: bool = False
) -> Iterator[Client | None]:
    """Within it, `map_tasks` runs on the cluster at `address` (None: in this process).

    Connects and checks the workers (`check_workers`) before yielding, so that a bad
    cluster fails before any work starts. `ship_inputs`: the tasks carry the site
    files they read (`SiteFiles`), for workers that do not see the driver's disk.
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
        n = check_workers(client, sites, ship_inputs=ship_inputs)
        logger.info(
            "running on the Dask cluster at %s (%d workers%s)",
            address,
            n,
            ", input files shipped with the tasks" if ship_inputs else "",
        )
        token = _client.set(client)
        ship = _ship.set(ship_inputs)
        try:
            yield client
        finally:
            _ship.reset(ship)
            _client.reset(token)
    finally:
        client.close()
