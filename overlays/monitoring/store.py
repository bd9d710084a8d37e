"""The monitoring store: every measure of a site as time series, with their verdicts.

```python
from overlays.monitoring.store import open_store

with open_store(site) as store:            # SiteFolder, site folder Path, or SQLAlchemy URL
    store.series("pair", "27-20", "opening_mm")    # [(time, value, sigma), ...] oldest first
    store.latest("crack", "C2", "max_width_mm")    # Point(time, value, sigma) or None
    store.status("pair", "27-20")                  # "normal" | "watch" | "alert"
    store.alerts()                                 # every alert, oldest first
```

Where the store lives: an explicit URL (``open_store("postgresql+psycopg://...")``),
else the environment variable ``FORTEZZA_STORE_URL``, else ``SITE/monitoring.sqlite``.
Any SQLAlchemy URL works; SQLite and PostgreSQL are tested. The schema is created or
upgraded on open by the Alembic migrations shipped with the package.

Subjects are addressed by ``(kind, id)`` — kind one of ``pair``, ``crack``, ``sensor``,
``marker``; id as in site.toml — and quantities by name (``opening_mm``,
``max_width_mm``, ``temperature``...; see docs/monitoring.md for the list). Times
are timezone-aware UTC datetimes. Reads of an unknown subject or quantity return an
empty series (and status "normal"), so a viewer can ask before anything is stored.

Writes go through `Store.transaction()`: all of it lands, or nothing does.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import logging
import os
import sqlite3
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, NamedTuple
from urllib.parse import quote

from sqlalchemy import Connection, Engine, create_engine, event, func, insert, select, update
from sqlalchemy.engine import ExceptionContext, make_url
from sqlalchemy.exc import ArgumentError, OperationalError, SQLAlchemyError

from fortezza.errors import UserError
from fortezza.site import SiteFolder
from overlays.monitoring.alerts import STATUS_RANK, Alert, Finding, Status, worst
from overlays.monitoring.models import (
    AssessmentRow,
    EpochRow,
    MeasurementRow,
    NotificationRow,
    SiteRow,
    SubjectRow,
)
from overlays.monitoring.transaction import NewMeasurement, Transaction, epoch_time

logger = logging.getLogger(__name__)

SubjectKind = Literal["pair", "crack", "sensor", "marker"]
STORE_URL_ENV = "FORTEZZA_STORE_URL"
MIGRATIONS = Path(__file__).with_name("migrations")


class Point(NamedTuple):
    """One value of a series; unpacks as ``(time, value, sigma)``."""

    time: dt.datetime
    """UTC, timezone-aware."""
    value: float
    sigma: float | None
    """Standard uncertainty (1 σ), same unit; None when unknown."""


@dataclass(frozen=True, kw_only=True)
class Subject:
    """Something watched (a row of `subjects`)."""

    kind: SubjectKind
    id: str
    name: str = ""
    crack: str | None = None
    """Crack it belongs to (pairs, crackmeters)."""
    detail: dict[str, Any] = field(default_factory=dict)


def _redact(url: str) -> str:
    try:
        return make_url(url).render_as_string(hide_password=True)
    except ArgumentError:
        return url


def _resolve_url(site_or_url: SiteFolder | Path | str) -> tuple[str, SiteFolder | None]:
    if isinstance(site_or_url, SiteFolder):
        site = site_or_url
    elif isinstance(site_or_url, Path):
        site = SiteFolder(site_or_url)
    elif "://" in site_or_url:
        return site_or_url, None
    else:
        site = SiteFolder(Path(site_or_url))
    env = os.environ.get(STORE_URL_ENV)
    if env:
        return env, site
    return f"sqlite:///{site.monitoring_db.resolve()}", site


#: How long a SQLite connection waits for another process's lock before giving up.
BUSY_TIMEOUT_S = 10


def _sqlite_pragmas(dbapi_conn, _record) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_S * 1000}")
    cur.close()


def _sqlite_existing_file(db: Path) -> Callable[..., None]:
    """A `do_connect` hook: every connection opens the file read-write without creating
    it, so a store moved or deleted while in use fails loudly instead of coming back
    as a new, empty one."""
    uri = f"file:{quote(str(db.resolve()))}?mode=rw"

    def do_connect(_dialect, _record, cargs: list[Any], cparams: dict[str, Any]) -> None:
        cargs[:] = [uri]
        cparams["uri"] = True

    return do_connect


def _explained(url: str) -> Callable[[ExceptionContext], None]:
    """A `handle_error` hook: the database errors a user can act on become one-line
    `UserError`s (a lock held too long, a file moved away, a server gone)."""

    def handle_error(ctx: ExceptionContext) -> None:
        if not isinstance(ctx.sqlalchemy_exception, OperationalError):
            return
        msg = str(ctx.original_exception).strip().splitlines()[0] if ctx.original_exception else ""
        low = msg.lower()
        if "database is locked" in low or "database table is locked" in low:
            raise UserError(
                f"monitoring store {url}: the database is locked: another process held it "
                f"for over {BUSY_TIMEOUT_S} s (a long write; or a stale lock on a network "
                "file system, where SQLite's locks do not hold: use PostgreSQL there). "
                "Nothing was changed: try again."
            ) from None
        if "unable to open database file" in low or "no such table" in low:
            raise UserError(
                f"monitoring store {url}: the database file is gone or unreadable "
                f"({msg}): was it moved or deleted while in use? Put it back, or point "
                f"--store / ${STORE_URL_ENV} at where it is now."
            ) from None
        if ctx.is_disconnect or "terminating connection" in low:
            raise UserError(
                f"monitoring store {url}: the connection to the database server was lost "
                f"({msg}). Nothing was changed: try again when the server is back."
            ) from None

    return handle_error


def migrate(engine: Engine) -> str | None:
    """Create or upgrade the schema to the newest migration; returns the revision.

    A no-op (no Alembic import cost beyond the script scan) when already at head.
    """
    # Alembic announces its plugins and context on every open at INFO; only
    # upgrades (logged below) are news.
    alembic_log = logging.getLogger("alembic")
    if alembic_log.level == logging.NOTSET:
        alembic_log.setLevel(logging.WARNING)
    from alembic import command
    from alembic.config import Config
    from alembic.runtime.migration import MigrationContext
    from alembic.script import ScriptDirectory

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    head = ScriptDirectory.from_config(cfg).get_current_head()
    with engine.begin() as conn:
        current = MigrationContext.configure(conn).get_current_revision()
        if current == head:
            return current
        logger.info("monitoring store: upgrading schema %s → %s", current, head)
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "head")
    return head


def open_store(
    site_or_url: SiteFolder | Path | str,
    *,
    site_key: str | None = None,
    create: bool = True,
) -> Store:
    """Open (and create or upgrade) the monitoring store of a site.

    Args:
        site_or_url: a `SiteFolder` or site folder path (store: ``$FORTEZZA_STORE_URL``
            if set, else ``SITE/monitoring.sqlite``), or any SQLAlchemy URL.
        site_key: which site of a shared database; defaults to the site's name in
            site.toml, or, for a bare URL, the only site the database holds.
        create: when False, a missing SQLite file is an error instead of being created
            (viewers use this to avoid leaving empty stores behind).

    Raises:
        UserError: the URL is malformed, the server unreachable, or (create=False)
            there is no store yet.
    """
    url, site = _resolve_url(site_or_url)
    try:
        parsed = make_url(url)
    except ArgumentError:
        raise UserError(f"monitoring store: {url!r} is not a SQLAlchemy URL") from None
    if parsed.get_backend_name() == "sqlite" and parsed.database not in (None, "", ":memory:"):
        db = Path(parsed.database)
        if not db.exists() and not create:
            raise UserError(f"{db}: no monitoring store yet (run `fortezza monitor SITE`)")
        db.parent.mkdir(parents=True, exist_ok=True)
        if not db.exists():
            sqlite3.connect(db).close()  # created here, once; later connections never create
    if site_key is None and site is not None:
        try:
            site_key = site.load_config().site.name
        except UserError:
            site_key = site.root.resolve().name
    try:
        engine = create_engine(url)
    except (ArgumentError, ModuleNotFoundError, ImportError) as e:
        raise UserError(f"monitoring store {_redact(url)}: cannot use this URL: {e}") from None
    if engine.dialect.name == "sqlite":
        event.listen(engine, "connect", _sqlite_pragmas)
        if parsed.database not in (None, "", ":memory:"):
            event.listen(engine, "do_connect", _sqlite_existing_file(Path(parsed.database)))
    event.listen(engine, "handle_error", _explained(_redact(url)))
    try:
        migrate(engine)
    except OperationalError as e:
        engine.dispose()
        reason = str(e.orig).strip().splitlines()[0] if e.orig else str(e)
        raise UserError(f"monitoring store {_redact(url)}: cannot open it: {reason}") from None
    store = Store(engine, site_key=site_key)
    if store.site_key is None:
        with engine.connect() as conn:
            keys = conn.execute(select(SiteRow.key)).scalars().all()
        if len(keys) > 1:
            engine.dispose()
            raise UserError(
                f"monitoring store {_redact(url)} holds several sites {sorted(keys)}: "
                "say which with site_key"
            )
        store.site_key = keys[0] if keys else None
    return store


def _rolled_up(
    current: list[Alert],
    subjects: list[Subject],
    kind: str,
    subject_id: str,
    quantity: str | None,
) -> Status:
    """The worst of the `current` verdicts of one subject (or of one quantity); a
    crack's also rolls up the `subjects` that watch it."""
    members = {(kind, subject_id)}
    if kind == "crack" and quantity is None:
        members |= {(s.kind, s.id) for s in subjects if s.crack == subject_id}
    return worst(
        a.status
        for a in current
        if (a.kind, a.subject_id) in members and (quantity is None or a.quantity == quantity)
    )


@dataclass(frozen=True, kw_only=True)
class MeasuredValue:
    """A stored value and the series it belongs to (the fields every table of
    values shows: the series export's rows, the report's latest values)."""

    kind: str
    subject_id: str
    quantity: str
    unit: str
    time: dt.datetime
    value: float
    sigma: float | None


@dataclass(frozen=True, kw_only=True)
class MeasurementRecord(MeasuredValue):
    """One stored measurement, with what it belongs to."""

    source: str
    epoch: str | None


class NotificationState(NamedTuple):
    status: str
    """"sent" or "failed"."""
    attempts: int
    last_error: str | None


class Store:
    """Read access to a site's monitoring store, and `transaction()` for writes.

    Build it with `open_store`. Usable as a context manager (closes on exit).
    """

    def __init__(self, engine: Engine, *, site_key: str | None) -> None:
        self.engine = engine
        self.site_key = site_key
        self.url = _redact(engine.url.render_as_string(hide_password=False))

    # --- lifetime --------------------------------------------------------------------
    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Store({self.url!r}, site_key={self.site_key!r})"

    # --- reads -----------------------------------------------------------------------
    def _site_id(self, conn: Connection) -> int | None:
        if self.site_key is None:
            return None
        return conn.execute(select(SiteRow.id).where(SiteRow.key == self.site_key)).scalar()

    def _subject_id(self, conn: Connection, kind: str, subject_id: str) -> int | None:
        sid = self._site_id(conn)
        if sid is None:
            return None
        return conn.execute(
            select(SubjectRow.id).where(
                SubjectRow.site_id == sid,
                SubjectRow.kind == kind,
                SubjectRow.key == str(subject_id),
            )
        ).scalar()

    def subjects(self, kind: SubjectKind | None = None) -> list[Subject]:
        """Every subject of the site (of one kind), sorted by kind then id."""
        with self.engine.connect() as conn:
            sid = self._site_id(conn)
            if sid is None:
                return []
            q = select(SubjectRow).where(SubjectRow.site_id == sid)
            if kind is not None:
                q = q.where(SubjectRow.kind == kind)
            rows = conn.execute(q.order_by(SubjectRow.kind, SubjectRow.key)).all()
        return [
            Subject(
                kind=r.kind,
                id=r.key,
                name=r.name,
                crack=r.crack,
                detail=json.loads(r.detail) if r.detail else {},
            )
            for r in rows
        ]

    def quantities(self, kind: SubjectKind, subject_id: str) -> dict[str, str]:
        """{quantity: unit} measured for a subject."""
        with self.engine.connect() as conn:
            sub = self._subject_id(conn, kind, subject_id)
            if sub is None:
                return {}
            rows = conn.execute(
                select(MeasurementRow.quantity, func.max(MeasurementRow.unit))
                .where(MeasurementRow.subject_id == sub)
                .group_by(MeasurementRow.quantity)
                .order_by(MeasurementRow.quantity)
            ).all()
        return {q: u for q, u in rows}

    def epochs(self) -> list[str]:
        """ISO dates of the epochs stored, oldest first."""
        with self.engine.connect() as conn:
            sid = self._site_id(conn)
            if sid is None:
                return []
            return list(
                conn.execute(
                    select(EpochRow.name).where(EpochRow.site_id == sid).order_by(EpochRow.name)
                ).scalars()
            )

    def series(
        self,
        kind: SubjectKind,
        subject_id: str,
        quantity: str,
        *,
        source: str | None = None,
        since: dt.datetime | None = None,
        until: dt.datetime | None = None,
    ) -> list[Point]:
        """Values of one quantity of one subject, oldest first: ``[(time, value, sigma)]``.

        Args:
            source: only values from this source ("markers", "cracks", "sensor:...").
            since, until: inclusive time bounds (naive = UTC).
        """
        with self.engine.connect() as conn:
            sub = self._subject_id(conn, kind, subject_id)
            if sub is None:
                return []
            q = select(MeasurementRow.time, MeasurementRow.value, MeasurementRow.sigma).where(
                MeasurementRow.subject_id == sub, MeasurementRow.quantity == quantity
            )
            if source is not None:
                q = q.where(MeasurementRow.source == source)
            if since is not None:
                q = q.where(MeasurementRow.time >= since)
            if until is not None:
                q = q.where(MeasurementRow.time <= until)
            rows = conn.execute(q.order_by(MeasurementRow.time, MeasurementRow.source)).all()
        return [Point(t, v, s) for t, v, s in rows]

    def measurements(self) -> list[MeasurementRecord]:
        """Every measurement of the site with its subject, unit, source and epoch,
        ordered by subject, quantity and time (the series export)."""
        m, sub, ep = MeasurementRow, SubjectRow, EpochRow
        with self.engine.connect() as conn:
            sid = self._site_id(conn)
            if sid is None:
                return []
            rows = conn.execute(
                select(
                    sub.kind,
                    sub.key.label("subject_id"),
                    m.quantity,
                    m.unit,
                    m.time,
                    m.value,
                    m.sigma,
                    m.source,
                    ep.name.label("epoch"),
                )  # fmt: skip
                .join(sub, sub.id == m.subject_id)
                .outerjoin(ep, ep.id == m.epoch_id)
                .where(sub.site_id == sid)
                .order_by(sub.kind, sub.key, m.quantity, m.time, m.source)
            ).all()
        return [MeasurementRecord(**r._asdict()) for r in rows]

    def latest(self, kind: SubjectKind, subject_id: str, quantity: str) -> Point | None:
        """The newest value of a quantity, or None when nothing is stored."""
        with self.engine.connect() as conn:
            sub = self._subject_id(conn, kind, subject_id)
            if sub is None:
                return None
            row = conn.execute(
                select(MeasurementRow.time, MeasurementRow.value, MeasurementRow.sigma)
                .where(MeasurementRow.subject_id == sub, MeasurementRow.quantity == quantity)
                .order_by(MeasurementRow.time.desc())
                .limit(1)
            ).first()
        return Point(*row) if row else None

    def assessments(
        self,
        kind: SubjectKind | None = None,
        subject_id: str | None = None,
        quantity: str | None = None,
    ) -> list[Alert]:
        """Every verdict of the baseline model (any status), oldest first."""
        with self.engine.connect() as conn:
            sid = self._site_id(conn)
            if sid is None:
                return []
            q = (
                select(AssessmentRow, SubjectRow.kind, SubjectRow.key)
                .join(SubjectRow, SubjectRow.id == AssessmentRow.subject_id)
                .where(SubjectRow.site_id == sid)
            )
            if kind is not None:
                q = q.where(SubjectRow.kind == kind)
            if subject_id is not None:
                q = q.where(SubjectRow.key == str(subject_id))
            if quantity is not None:
                q = q.where(AssessmentRow.quantity == quantity)
            rows = conn.execute(
                q.order_by(AssessmentRow.time, SubjectRow.kind, SubjectRow.key)
            ).all()
        return [
            Alert(
                kind=r.kind,
                subject_id=r.key,
                quantity=r.quantity,
                time=r.time,
                value=r.value,
                expected=r.expected,
                residual=r.residual,
                sigma=r.sigma,
                limit=r.limit,
                status=r.status,
                method=r.method,
                message=r.message,
                onset=bool(r.onset),
                findings=tuple(Finding.from_json(d) for d in json.loads(r.findings or "[]")),
            )
            for r in rows
        ]

    def current(self, kind: SubjectKind | None = None) -> list[Alert]:
        """The latest verdict of every (subject, quantity) assessed."""
        last: dict[tuple[str, str, str], Alert] = {}
        for a in self.assessments(kind):
            last[(a.kind, a.subject_id, a.quantity)] = a
        return sorted(last.values(), key=lambda a: (a.kind, a.subject_id, a.quantity))

    def status(self, kind: SubjectKind, subject_id: str, quantity: str | None = None) -> Status:
        """Current status: the worst latest verdict over the subject's quantities
        (or of one quantity). "normal" when nothing is assessed yet.

        A crack's status (without `quantity`) also rolls up the pairs and sensors that
        watch it (their `crack`), so a viewer can colour the crack by one call.
        """
        subjects = self.subjects() if kind == "crack" and quantity is None else []
        return _rolled_up(self.current(), subjects, kind, str(subject_id), quantity)

    def statuses(self, wanted: Iterable[tuple[SubjectKind, str]]) -> dict[tuple[str, str], Status]:
        """`status(kind, id)` of each of `wanted`, from one read of the verdicts (a
        viewer colouring every object at once)."""
        current, subjects = self.current(), self.subjects()
        return {(k, str(i)): _rolled_up(current, subjects, k, str(i), None) for k, i in wanted}

    def alerts(self, *, current_only: bool = False, include_watch: bool = False) -> list[Alert]:
        """Alerts, oldest first.

        By default the alert *events* of the whole history: each value that starts an
        episode (a level change, an outlier, a first crossing of a limit) — an
        anomalous epoch is listed once, even when later values stay above a limit.

        Args:
            current_only: instead, the latest verdict of every series that is in
                alert now (what needs action today), onset or not.
            include_watch: include "watch" verdicts too.
        """
        floor = STATUS_RANK["watch" if include_watch else "alert"]
        if current_only:
            return [a for a in self.current() if STATUS_RANK[a.status] >= floor]
        return [a for a in self.assessments() if a.onset and STATUS_RANK[a.status] >= floor]

    def notifications(self) -> dict[tuple[str, str], NotificationState]:
        """What was told to whom: {(event key, target): state} (`notify.py`)."""
        with self.engine.connect() as conn:
            sid = self._site_id(conn)
            if sid is None:
                return {}
            n = NotificationRow
            rows = conn.execute(
                select(n.event, n.target, n.status, n.attempts, n.last_error).where(
                    n.site_id == sid
                )
            )
            return {
                (r.event, r.target): NotificationState(r.status, r.attempts, r.last_error)
                for r in rows
            }

    def record_notification(
        self, event: str, target: str, *, status: str, attempts: int, error: str | None
    ) -> None:
        """Record one try (or tries) of telling `event` to `target` (replaces the last)."""
        now = dt.datetime.now(dt.UTC)
        with self.engine.begin() as conn:
            sid = self._site_id(conn)
            if sid is None:
                raise UserError("the store has no site yet: run `fortezza monitor SITE` first")
            row = conn.execute(
                select(NotificationRow.id, NotificationRow.attempts).where(
                    NotificationRow.site_id == sid,
                    NotificationRow.event == event,
                    NotificationRow.target == target,
                )
            ).first()
            values = {"status": status, "last_error": error, "updated_at": now}
            if row is None:
                conn.execute(
                    insert(NotificationRow).values(
                        site_id=sid, event=event, target=target, attempts=attempts, **values
                    )
                )
            else:
                conn.execute(
                    update(NotificationRow)
                    .where(NotificationRow.id == row.id)
                    .values(attempts=row.attempts + attempts, **values)
                )

    def counts(self) -> dict[str, int]:
        """Numbers of subjects, epochs, measurements and assessments of the site."""
        with self.engine.connect() as conn:
            sid = self._site_id(conn)
            if sid is None:
                return {"subjects": 0, "epochs": 0, "measurements": 0, "assessments": 0}
            subs = select(SubjectRow.id).where(SubjectRow.site_id == sid)
            return {
                "subjects": conn.execute(
                    select(func.count()).select_from(SubjectRow).where(SubjectRow.site_id == sid)
                ).scalar_one(),
                "epochs": conn.execute(
                    select(func.count()).select_from(EpochRow).where(EpochRow.site_id == sid)
                ).scalar_one(),
                "measurements": conn.execute(
                    select(func.count())
                    .select_from(MeasurementRow)
                    .where(MeasurementRow.subject_id.in_(subs))
                ).scalar_one(),
                "assessments": conn.execute(
                    select(func.count())
                    .select_from(AssessmentRow)
                    .where(AssessmentRow.subject_id.in_(subs))
                ).scalar_one(),
            }

    def revision(self) -> tuple[int, ...]:
        """A cheap token that changes whenever the site's measurements or verdicts do:
        (last measurement row id, measurement count, last assessment row id, assessment
        count). A viewer polls it to know when to read the store again; a value
        rewritten in place (same time and source) does not change it."""
        with self.engine.connect() as conn:
            sid = self._site_id(conn)
            if sid is None:
                return (0, 0, 0, 0)
            subs = select(SubjectRow.id).where(SubjectRow.site_id == sid)
            m = conn.execute(
                select(func.max(MeasurementRow.id), func.count()).where(
                    MeasurementRow.subject_id.in_(subs)
                )
            ).one()
            a = conn.execute(
                select(func.max(AssessmentRow.id), func.count()).where(
                    AssessmentRow.subject_id.in_(subs)
                )
            ).one()
            return (m[0] or 0, m[1], a[0] or 0, a[1])

    # --- writes ----------------------------------------------------------------------
    @contextlib.contextmanager
    def transaction(self, *, site_name: str = "") -> Iterator[Transaction]:
        """All writes inside land together on exit, or none on an exception."""
        if self.site_key is None:
            raise UserError("monitoring store: no site to write to (open it with site_key=...)")
        try:
            with self.engine.begin() as conn:
                yield Transaction(conn, self.site_key, site_name=site_name)
        except OperationalError as e:
            reason = str(e.orig).strip().splitlines()[0] if e.orig else str(e)
            raise UserError(
                f"monitoring store {self.url}: write failed, nothing changed: {reason}"
            ) from None


__all__ = [
    "STORE_URL_ENV",
    "NewMeasurement",
    "Point",
    "SQLAlchemyError",
    "Store",
    "Subject",
    "Transaction",
    "epoch_time",
    "migrate",
    "open_store",
]
