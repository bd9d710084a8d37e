"""The live viewer: notice new data while the viewer runs, and say what changed.

Every `interval_s` a background thread takes a `Fingerprint` of what the viewer
shows: the size and modification time of each file of the site folder it reads
(listed by their owners: `overlays.markers.io.epoch_files`,
`overlays.cracks.io.record_files`, the sensors' CSV files of site.toml) and the
monitoring store's `Store.revision()` (one query: its last measurement and
assessment rows). Only when the fingerprint moved does it read the site again
(`load_site_data`), compare it with what is shown (`describe_changes`) and hand
both to the viewer, which updates labels, colours, charts and the epoch slider
and tells every browser what changed.

A change of site.toml itself is only reported: the overlays are built from it, so
it takes a restart.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from fortezza.config import SiteConfig
from fortezza.site import SiteFolder
from overlays.cracks.io import record_files
from overlays.markers.io import epoch_files
from overlays.monitoring.store import Store, open_store
from viewer import describe
from viewer.data import SiteData, load_site_data

logger = logging.getLogger(__name__)

DEFAULT_REFRESH_S = 10.0
"""How often a running viewer looks for new data, seconds (`fortezza view --refresh`)."""

ChangeKind = Literal["epoch", "crack", "pair", "sensor", "config"]
FileStamp = tuple[str, int, int]
"""(path relative to the site folder, mtime ns, size bytes)."""


@dataclass(frozen=True, kw_only=True)
class Change:
    """One thing that changed, as the viewer tells it."""

    kind: ChangeKind
    id: str
    """Epoch name, object id, or "site.toml"."""
    text: str
    """One line, e.g. "Pair 11-12: alert (was watch) · 11-12 · 1.20 ± 0.03 mm"."""
    new_readings: int = 0
    """A sensor's readings that arrived (0 for the other kinds)."""


@dataclass(frozen=True, kw_only=True)
class Fingerprint:
    files: tuple[FileStamp, ...]
    store: tuple[int, ...] | None
    """`Store.revision()`, or None without a (readable) store."""

    def stamp(self, path: str) -> FileStamp | None:
        return next((f for f in self.files if f[0] == path), None)


def file_stamps(site: SiteFolder, cfg: SiteConfig) -> tuple[FileStamp, ...]:
    """Stamps of every site-folder file the viewer reads besides the model."""
    paths = [
        site.config_path,
        *epoch_files(site),
        *record_files(site),
        *(site.root / s.csv for s in cfg.sensors),
    ]
    out = []
    for p in paths:
        try:
            st = p.stat()
        except OSError:  # absent (a sensor with no file yet), or removed meanwhile
            continue
        out.append((p.relative_to(site.root).as_posix(), st.st_mtime_ns, st.st_size))
    return tuple(out)


def _kind_title(kind: ChangeKind) -> str:
    return {"crack": "Crack", "pair": "Pair", "sensor": "Sensor"}.get(kind, kind)


def describe_changes(old: SiteData, new: SiteData) -> list[Change]:
    """What `new` shows that `old` did not, at the latest epoch: new epochs, then
    every crack, pair and sensor whose label or status changed (sensors also say how
    many readings arrived)."""
    from overlays.scene.markers import pair_label

    changes = [
        Change(kind="epoch", id=e, text=f"New epoch {e}")
        for e in new.epochs
        if e not in set(old.epochs)
    ]

    def pair_text(d: SiteData, pid: str) -> str:
        s = d.pair_state(pid, None)
        if s is None:
            return pid
        return pair_label(pid, distance_mm=s.distance_mm, sigma_mm=s.distance_sigma_mm)

    def n_readings(d: SiteData, sid: str) -> int:
        """Times read (a reading of temperature and humidity counts once)."""
        return max((len(s.times) for s in d.sensors.get(sid, [])), default=0)

    def state(d: SiteData, kind: ChangeKind, oid: str) -> tuple[str, str]:
        """(status, label) of one object at the latest state."""
        if kind == "crack":
            return d.crack_status(oid, None), describe.crack_text_label(d, oid, None)
        if kind == "pair":
            return d.pair_status(oid, None), pair_text(d, oid)
        return d.sensor_status(oid, None), describe.sensor_text_label(d, oid, None)

    cfg = new.cfg
    subjects: list[tuple[ChangeKind, str]] = [("crack", c.id) for c in cfg.cracks]
    subjects += [("pair", p.id) for p in cfg.pairs]
    subjects += [("sensor", s.id) for s in cfg.sensors]
    for kind, oid in subjects:
        (s0, label0), (s1, label1) = state(old, kind, oid), state(new, kind, oid)
        arrived = 0
        if kind == "sensor":
            arrived = n_readings(new, oid) - n_readings(old, oid)
            if arrived == 0 and (s0, label0) == (s1, label1):
                continue
            what = f"{arrived} new reading{'s' if arrived != 1 else ''}" if arrived > 0 else ""
        elif (s0, label0) == (s1, label1):
            continue
        else:
            what = ""
        status = f"{s1} (was {s0})" if s1 != s0 else ""
        parts = [p for p in (status, what, label1) if p]
        changes.append(
            Change(
                kind=kind,
                id=oid,
                text=f"{_kind_title(kind)} {oid}: {' · '.join(parts)}",
                new_readings=max(0, arrived),
            )
        )
    return changes


class StoreRevision:
    """The monitoring store's `revision()`, kept open between polls (opening runs the
    migrations check).

    None while there is no store. Once a store has been read, one that cannot be read
    any more (moved, locked, its server down) sets `unavailable`: the viewer then
    keeps what it shows (rather than falling back to the files as if the store had
    never been) and tries again at the next look, with one warning in the log.
    """

    def __init__(self, site: SiteFolder) -> None:
        self.site = site
        self._store: Store | None = None
        self._seen = False
        self.unavailable = False

    def __call__(self) -> tuple[int, ...] | None:
        try:
            if self._store is None:
                self._store = open_store(self.site, create=False)
            rev = self._store.revision()
        except Exception as e:  # noqa: BLE001 — UserError (absent, unusable) or a DB error
            self.close()
            if self._seen:
                if not self.unavailable:
                    logger.warning(
                        "monitoring store: cannot read it any more (%s); showing what was "
                        "read last, trying again",
                        str(e).splitlines()[0],
                    )
                self.unavailable = True
            else:
                logger.debug("monitoring store: %s", e)
            return None
        if self.unavailable:
            logger.warning("monitoring store: readable again")
        self._seen, self.unavailable = True, False
        return rev

    def close(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None


class LiveRefresh:
    """Polls the site (see the module doc); `on_change(data, changes)` is called from
    the polling thread with the newly read data whenever what is shown changed."""

    def __init__(
        self,
        site: SiteFolder,
        cfg: SiteConfig,
        data: SiteData,
        *,
        interval_s: float,
        on_change: Callable[[SiteData, list[Change]], None],
    ) -> None:
        self.site, self.cfg, self.data = site, cfg, data
        self.interval_s = interval_s
        self.on_change = on_change
        self._store = StoreRevision(site)
        self._last = self.fingerprint()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.n_polls = 0
        self.n_reloads = 0

    def fingerprint(self) -> Fingerprint:
        return Fingerprint(files=file_stamps(self.site, self.cfg), store=self._store())

    def poll(self) -> list[Change]:
        """Look once; read the site again and call `on_change` if anything moved.
        Returns what changed (empty when nothing did)."""
        with self._lock:
            self.n_polls += 1
            fp = self.fingerprint()  # before reading, so a write meanwhile is seen next time
            if fp == self._last or self._store.unavailable:
                return []
            config_changed = fp.stamp("site.toml") != self._last.stamp("site.toml")
            self._last = fp
            new = load_site_data(self.site, self.cfg)
            self.n_reloads += 1
            changes = describe_changes(self.data, new)
            if config_changed:
                changes.append(
                    Change(
                        kind="config",
                        id="site.toml",
                        text="site.toml changed: restart the viewer to apply it",
                    )
                )
            self.data = new
            logger.info("live: %s", "; ".join(c.text for c in changes) or "data re-read")
            self.on_change(new, changes)
            return changes

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self.poll()
            except Exception:  # noqa: BLE001 — keep the viewer live; say why, try again
                logger.exception("live: reading the site failed; trying again")

    def start(self) -> LiveRefresh:
        self._thread = threading.Thread(target=self._loop, name="fortezza-live", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._store.close()
