"""The site folder: the on-disk contract between Fortezza's steps.

```
SITE/
  site.toml                 configuration (fortezza.config.SiteConfig)
  photos/<YYYY-MM-DD>/...   photos by acquisition epoch (any sub-folders)
  closeups/<YYYY-MM-DD>/... close-up photos of fine cracks beside a reference marker
  sensors/*.csv             sensor readings named by site.toml
  model/                    reconstruct: sparse/ (COLMAP), dense/, mesh_full.ply,
                            mesh.glb, mesh.obj, texture.png, transform.json
  markers/<epoch>.json      markers: marker map of an epoch
  cracks/                   cracks: width profiles and overlay images
  monitoring.sqlite         monitor: time series of all measures
  missions/                 mission: reinspection flight plans (.plan)
  reports/<step>.json       each step's machine-readable report
  ground_truth/             sample sites only; read by `fortezza evaluate` alone
  .fortezza/cache.json      fingerprints of finished work (skip unchanged)
  .fortezza/lock            held by the command writing to the site (`site_lock`)
```
See docs/site-folder.md for every file's format.
"""

from __future__ import annotations

import datetime as dt
import fcntl
import functools
import logging
import os
import platform
import re
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ParamSpec, TypeVar

from fortezza import __version__
from fortezza.config import SiteConfig, load_config, save_config
from fortezza.errors import UserError
from fortezza.io import SITE_MARKER, StepCache, atomic_write_json, read_json

logger = logging.getLogger(__name__)

_P = ParamSpec("_P")
_R = TypeVar("_R")
_HELD: dict[Path, int] = {}
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]+:/")
"""s3://…, gs://…, https://… (a Path keeps one slash of the two)."""


@contextmanager
def site_lock(root: Path, step: str) -> Iterator[None]:
    """Hold the site's write lock (`.fortezza/lock`, an advisory `flock`) for `step`.

    Two commands writing to one site at once would interleave their outputs (a
    reconstruct under way while `process` reads the model); the second one stops with
    a one-line message naming the first. The lock goes with the process that holds it,
    however it ends (no stale lock to remove), and is re-entrant within a process
    (`process` holds it while its steps take it again). Readers (the viewer,
    `evaluate`) do not take it.
    """
    root = Path(root).resolve()
    if root in _HELD:
        _HELD[root] += 1
        try:
            yield
        finally:
            _HELD[root] -= 1
        return
    if not root.is_dir():  # not a site: the step says so (nothing is created here)
        yield
        return
    path = root / ".fortezza" / "lock"
    path.parent.mkdir(exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 500, 0).decode("utf-8", "replace").strip() or "another process"
        os.close(fd)
        raise UserError(
            f"{root} is being written by another fortezza command ({holder}); wait for it "
            "to finish, or stop it (an interrupted step resumes when run again)"
        ) from None
    try:
        os.ftruncate(fd, 0)
        stamp = dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M")
        os.pwrite(fd, f"fortezza {step}, pid {os.getpid()}, since {stamp}\n".encode(), 0)
        _HELD[root] = 1
        yield
    finally:
        _HELD.pop(root, None)
        os.close(fd)  # releases the flock


def writes_site(step: str) -> Callable[[Callable[_P, _R]], Callable[_P, _R]]:
    """Decorator of a step's `run(site, ...)`: holds `site_lock` while it runs."""

    def deco(fn: Callable[_P, _R]) -> Callable[_P, _R]:
        @functools.wraps(fn)
        def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _R:
            site = args[0] if args else kwargs["site"]
            if not isinstance(site, SiteFolder):
                raise TypeError(f"{fn.__name__}: the site must be a SiteFolder, not {site!r}")
            with site_lock(site.root, step):
                return fn(*args, **kwargs)

        return wrapper

    return deco


IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp"})


def is_epoch_name(name: str) -> bool:
    try:
        dt.date.fromisoformat(name)
    except ValueError:
        return False
    return len(name) == 10


def epoch_time(epoch: str | dt.date) -> dt.datetime:
    """The time stamp of an acquisition epoch's measures: noon UTC of its date (the
    one rule: the monitoring store, its baselines and the viewer's charts all use it)."""
    day = dt.date.fromisoformat(epoch) if isinstance(epoch, str) else epoch
    return dt.datetime(day.year, day.month, day.day, 12, tzinfo=dt.UTC)


@dataclass(frozen=True)
class SiteFolder:
    """Paths of one site folder. Cheap to make; reads nothing until asked."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    # --- layout -------------------------------------------------------------------
    @property
    def config_path(self) -> Path:
        return self.root / SITE_MARKER

    @property
    def photos_dir(self) -> Path:
        return self.root / "photos"

    @property
    def closeups_dir(self) -> Path:
        return self.root / "closeups"

    @property
    def sensors_dir(self) -> Path:
        return self.root / "sensors"

    @property
    def model_dir(self) -> Path:
        return self.root / "model"

    @property
    def markers_dir(self) -> Path:
        return self.root / "markers"

    @property
    def cracks_dir(self) -> Path:
        return self.root / "cracks"

    @property
    def missions_dir(self) -> Path:
        return self.root / "missions"

    @property
    def reports_dir(self) -> Path:
        return self.root / "reports"

    @property
    def ground_truth_dir(self) -> Path:
        return self.root / "ground_truth"

    @property
    def monitoring_db(self) -> Path:
        return self.root / "monitoring.sqlite"

    @property
    def cache(self) -> StepCache:
        return StepCache(self.root / ".fortezza" / "cache.json")

    # --- config -------------------------------------------------------------------
    def load_config(self) -> SiteConfig:
        if not self.root.is_dir():
            if _URL.match(str(self.root)):
                raise UserError(
                    f"{self.root}: a URL is not a site folder: Fortezza reads and writes sites "
                    "on a file system (object storage is not supported); mount the bucket "
                    "(s3fs, gcsfuse, rclone mount) or copy the site to a disk "
                    "(docs/distributed.md)"
                )
            raise UserError(f"{self.root}: no such site folder (create one with `fortezza init`)")
        return load_config(self.config_path)

    def save_config(self, cfg: SiteConfig) -> None:
        save_config(cfg, self.config_path)

    # --- epochs -------------------------------------------------------------------
    def epochs(self) -> list[str]:
        """ISO dates of the acquisition epochs under photos/, oldest first."""
        if not self.photos_dir.is_dir():
            return []
        return sorted(
            p.name for p in self.photos_dir.iterdir() if p.is_dir() and is_epoch_name(p.name)
        )

    def reference_epoch(self, cfg: SiteConfig | None = None) -> str:
        cfg = cfg or self.load_config()
        epochs = self.epochs()
        if cfg.site.reference_epoch is not None:
            if cfg.site.reference_epoch not in epochs:
                raise UserError(
                    f"site.reference_epoch is {cfg.site.reference_epoch} but "
                    f"{self.photos_dir / cfg.site.reference_epoch} does not exist"
                )
            return cfg.site.reference_epoch
        if not epochs:
            raise UserError(f"{self.photos_dir}: no epoch folders (expected photos/YYYY-MM-DD/)")
        return epochs[0]

    def epoch_photos(self, epoch: str) -> list[Path]:
        """Every file that looks like an image under photos/<epoch>/, sorted.

        Checking that each one really decodes is the reading step's job.
        """
        d = self.photos_dir / epoch
        if not d.is_dir():
            raise UserError(f"{d}: no such epoch folder")
        return sorted(
            p
            for p in d.rglob("*")
            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
        )

    # --- reports ------------------------------------------------------------------
    def report_path(self, step: str) -> Path:
        return self.reports_dir / f"{step}.json"

    def write_report(self, step: str, body: dict[str, Any]) -> Path:
        """Write `reports/<step>.json` with a standard header and `body`."""
        report = {
            "step": step,
            "fortezza_version": __version__,
            "finished_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "host": platform.node(),
            **body,
        }
        path = self.report_path(step)
        atomic_write_json(path, report)
        return path

    def read_report(self, step: str) -> dict[str, Any] | None:
        try:
            return read_json(self.report_path(step))
        except FileNotFoundError:
            return None


def now_monotonic() -> float:
    return time.perf_counter()
