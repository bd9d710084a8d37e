"""Writes to the monitoring store: one `Transaction` per `Store.transaction()`.

Idempotent by construction: a measurement's identity is (subject, quantity, time,
source), written with the database's upsert (SQLite and PostgreSQL ``ON CONFLICT``;
a portable select-then-write elsewhere), so writing a value again updates it.
"""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from sqlalchemy import Connection, Table, delete, select

from fortezza.site import epoch_time
from overlays.monitoring.alerts import Alert
from overlays.monitoring.models import (
    SUBJECT_KINDS,
    AssessmentRow,
    Base,
    EpochRow,
    MeasurementRow,
    SiteRow,
    SubjectRow,
)

if TYPE_CHECKING:
    from sqlalchemy.dialects import postgresql, sqlite

SubjectKind = Literal["pair", "crack", "sensor", "marker"]


@dataclass(frozen=True, kw_only=True)
class NewMeasurement:
    """A value to write with `Transaction.add_measurements`."""

    time: dt.datetime
    """Naive datetimes are taken as UTC."""
    value: float
    sigma: float | None = None
    epoch: str | None = None
    """ISO date of the acquisition epoch it belongs to (None for sensor streams)."""


def _insert_for(
    conn: Connection,
) -> Callable[[Table], postgresql.Insert | sqlite.Insert] | None:
    """The dialect's INSERT with ``ON CONFLICT``, or None where there is none."""
    if conn.dialect.name == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as pg_insert

        return pg_insert
    if conn.dialect.name == "sqlite":
        from sqlalchemy.dialects.sqlite import insert as sqlite_insert

        return sqlite_insert
    return None


def _table(row: type[Base]) -> Table:
    """The `Table` of a mapped class (its ``__table__`` is typed as any FromClause)."""
    return Base.metadata.tables[row.__tablename__]


class Transaction:
    """Writes of one `Store.transaction()`; idempotent (re-writing a value updates it)."""

    def __init__(self, conn: Connection, site_key: str, *, site_name: str = "") -> None:
        self.conn = conn
        self._insert = _insert_for(conn)
        sid = conn.execute(select(SiteRow.id).where(SiteRow.key == site_key)).scalar()
        if sid is None:
            inserted = conn.execute(
                _table(SiteRow)
                .insert()
                .values(
                    key=site_key, name=site_name or site_key, created_at=dt.datetime.now(dt.UTC)
                )
            ).inserted_primary_key
            assert inserted is not None  # typed Optional; an INSERT of one row always has it
            sid = inserted[0]
        self.site_id: int = sid
        self._subjects: dict[tuple[str, str], int] = {}
        self._epochs: dict[str, int] = {}

    def _upsert(
        self,
        table: Table,
        rows: Sequence[dict[str, Any]],
        keys: Sequence[str],
        update: Sequence[str],
    ) -> None:
        if not rows:
            return
        if self._insert is not None:
            stmt = self._insert(table)
            stmt = stmt.on_conflict_do_update(
                index_elements=list(keys), set_={c: stmt.excluded[c] for c in update}
            )
            self.conn.execute(stmt, list(rows))
            return
        for row in rows:  # portable fallback for other databases
            cond = [table.c[k] == row[k] for k in keys]
            if self.conn.execute(select(table.c.id).where(*cond)).first():
                self.conn.execute(table.update().where(*cond).values({c: row[c] for c in update}))
            else:
                self.conn.execute(table.insert().values(row))

    def subject(
        self,
        kind: SubjectKind,
        subject_id: str,
        *,
        name: str = "",
        crack: str | None = None,
        detail: dict[str, Any] | None = None,
    ) -> int:
        """Create or update a subject; returns its row id."""
        if kind not in SUBJECT_KINDS:
            raise ValueError(f"subject kind must be one of {SUBJECT_KINDS}, not {kind!r}")
        table = _table(SubjectRow)
        row = {
            "site_id": self.site_id,
            "kind": kind,
            "key": str(subject_id),
            "name": name,
            "crack": crack,
            "detail": json.dumps(detail, sort_keys=True) if detail else None,
        }
        self._upsert(table, [row], ("site_id", "kind", "key"), ("name", "crack", "detail"))
        sub = self.conn.execute(
            select(table.c.id).where(
                table.c.site_id == self.site_id,
                table.c.kind == kind,
                table.c.key == str(subject_id),
            )
        ).scalar_one()
        self._subjects[(kind, str(subject_id))] = sub
        return sub

    def _subject_row(self, kind: SubjectKind, subject_id: str) -> int:
        key = (kind, str(subject_id))
        if key not in self._subjects:
            table = _table(SubjectRow)
            sub = self.conn.execute(
                select(table.c.id).where(
                    table.c.site_id == self.site_id, table.c.kind == kind, table.c.key == key[1]
                )
            ).scalar()
            if sub is None:
                sub = self.subject(kind, subject_id)
            self._subjects[key] = sub
        return self._subjects[key]

    def epoch(self, name: str, *, status: str = "ok") -> int:
        """Create or update an epoch (ISO date); its time is `fortezza.site.epoch_time`."""
        day = dt.date.fromisoformat(name)
        row = {
            "site_id": self.site_id,
            "name": name,
            "time": epoch_time(day),
            "status": status,
        }
        table = _table(EpochRow)
        self._upsert(table, [row], ("site_id", "name"), ("status",))
        eid = self.conn.execute(
            select(table.c.id).where(table.c.site_id == self.site_id, table.c.name == name)
        ).scalar_one()
        self._epochs[name] = eid
        return eid

    def add_measurements(
        self,
        kind: SubjectKind,
        subject_id: str,
        quantity: str,
        values: Iterable[NewMeasurement],
        *,
        unit: str,
        source: str,
    ) -> int:
        """Insert or update values of one series; returns how many were given.

        Identity of a value: (subject, quantity, time, source) — writing it again
        updates value and sigma, so re-running a step never duplicates.
        """
        sub = self._subject_row(kind, subject_id)
        rows = []
        for m in values:
            if m.value is None or m.value != m.value:  # None or NaN: nothing measured
                continue
            eid = None
            if m.epoch is not None:
                eid = self._epochs.get(m.epoch) or self.epoch(m.epoch)
            rows.append(
                {
                    "subject_id": sub,
                    "epoch_id": eid,
                    "time": m.time,
                    "quantity": quantity,
                    "value": float(m.value),
                    "sigma": None if m.sigma is None else float(m.sigma),
                    "unit": unit,
                    "source": source,
                }
            )
        self._upsert(
            _table(MeasurementRow),
            rows,
            ("subject_id", "quantity", "time", "source"),
            ("value", "sigma", "unit", "epoch_id"),
        )
        return len(rows)

    def replace_assessments(
        self, kind: SubjectKind, subject_id: str, quantity: str, verdicts: Iterable[Alert]
    ) -> None:
        """Replace every verdict of one series by `verdicts`."""
        sub = self._subject_row(kind, subject_id)
        table = _table(AssessmentRow)
        self.conn.execute(
            delete(table).where(table.c.subject_id == sub, table.c.quantity == quantity)
        )
        rows = [
            {
                "subject_id": sub,
                "quantity": quantity,
                "time": a.time,
                "value": a.value,
                "expected": a.expected,
                "residual": a.residual,
                "sigma": a.sigma,
                "limit": a.limit,
                "status": a.status,
                "method": a.method,
                "message": a.message,
                "onset": bool(a.onset),
                "findings": json.dumps([f.to_json() for f in a.findings]),
            }
            for a in verdicts
        ]
        if rows:
            self.conn.execute(table.insert(), rows)
