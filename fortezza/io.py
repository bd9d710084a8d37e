"""Atomic writes, step reports and the skip-unchanged-work cache.

Every step writes to a temporary name beside the target, then renames it, so an
interrupted run never leaves a half-written file that a later step would trust.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import json
import logging
import os
import shutil
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, dt.date | dt.datetime):
        return o.isoformat()
    if is_dataclass(o) and not isinstance(o, type):
        return asdict(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def dumps_json(obj: Any) -> str:
    return json.dumps(obj, indent=2, default=_json_default, allow_nan=True) + "\n"


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it replaces `path`.

    Works for files and for folders (the temporary folder is renamed over the
    old one, which is removed). On an exception nothing at `path` changes.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{time.monotonic_ns()}")
    try:
        yield tmp
        if tmp.is_dir():
            if path.exists():
                old = path.with_name(f".{path.name}.old-{os.getpid()}")
                path.rename(old)
                tmp.rename(path)
                shutil.rmtree(old, ignore_errors=True)
            else:
                tmp.rename(path)
        elif tmp.exists():
            os.replace(tmp, path)
        else:
            raise FileNotFoundError(f"atomic_path: nothing was written to {tmp}")
    finally:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        elif tmp.exists():
            tmp.unlink()


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Remove what interrupted `atomic_path(path)` runs left beside `path` (a killed
    process cannot clean up: `.<name>.tmp-<pid>-<ns>` and `.<name>.old-<pid>`), and
    return what was removed. Call it under the site lock, which guarantees that no
    other writer of `path` is running; each removal is logged."""
    path = Path(path)
    if not path.parent.is_dir():
        return []
    stale = sorted(
        p
        for pattern in (f".{path.name}.tmp-*", f".{path.name}.old-*")
        for p in path.parent.glob(pattern)
        if not p.name.startswith(f".{path.name}.tmp-{os.getpid()}-")
    )
    for p in stale:
        logger.warning("%s: left by an interrupted run, removed", p)
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    return stale


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp makes the file 0600; give it the permissions a plain open() would
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, dumps_json(obj))


def read_json(path: Path) -> Any:
    return json.loads(Path(path).read_text(encoding="utf-8"))


# --- fingerprints: skip unchanged work -------------------------------------------


SITE_MARKER = "site.toml"
"""The file that makes a folder a site folder (`fortezza.site.SiteFolder`)."""


def fingerprint(*, files: Iterable[Path] = (), options: Any = None) -> str:
    """Hash of input files (path, size, mtime) and options (JSON).

    Size+mtime rather than content keeps a re-run over thousands of photos in
    seconds; touching a file re-runs its step, as make does. A file inside a site
    folder is named relative to the site's root, so a site copied with its times
    (`cp -a`, `shutil.copytree`) or moved keeps its fingerprints and skips its work;
    a file outside any site (a vocabulary tree, say) by its absolute path.
    """
    h = hashlib.sha256()
    roots: dict[Path, Path | None] = {}
    for f in sorted(Path(p) for p in files):
        st = f.stat()
        h.update(f"{_site_relative(f.absolute(), roots)}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    h.update(dumps_json(options).encode())
    return h.hexdigest()[:32]


def _site_relative(path: Path, roots: dict[Path, Path | None]) -> str:
    """`path` relative to the innermost site folder above it ("site:" prefixed), else
    the absolute path; `roots` memoises the site root of each folder."""
    folder = path.parent
    if folder not in roots:
        roots[folder] = next(
            (d for d in (folder, *folder.parents) if (d / SITE_MARKER).is_file()), None
        )
    root = roots[folder]
    return str(path) if root is None else "site:" + path.relative_to(root).as_posix()


class StepCache:
    """Remembers the fingerprint a step's output was made from.

    `cache.is_fresh(key, fp, outputs)` is True when the outputs exist and were
    made from the same fingerprint; `cache.store(key, fp)` records it after
    the outputs are written. Stored in `<site>/.fortezza/cache.json`.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def _load(self) -> dict[str, str]:
        try:
            return read_json(self.path)
        except (FileNotFoundError, json.JSONDecodeError):
            return {}

    def is_fresh(self, key: str, fp: str, outputs: Iterable[Path] = ()) -> bool:
        return self._load().get(key) == fp and all(Path(o).exists() for o in outputs)

    def store(self, key: str, fp: str) -> None:
        data = self._load()
        data[key] = fp
        atomic_write_json(self.path, data)

    def forget(self, key: str) -> None:
        data = self._load()
        if data.pop(key, None) is not None:
            atomic_write_json(self.path, data)


class Timer:
    """Collects named wall-clock timings for a step report."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
