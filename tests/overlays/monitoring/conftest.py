"""Store backends for the monitoring tests: SQLite always, PostgreSQL when a server is up.

`make test` starts a throw-away PostgreSQL (scripts/test-postgres.sh) and exports
FORTEZZA_TEST_POSTGRES_URL; each PostgreSQL test gets a fresh database on it.
"""

from __future__ import annotations

import datetime as dt
import os
import uuid
from collections.abc import Callable, Sequence

import pytest

from overlays.monitoring.alerts import Alert, Status

PG_ENV = "FORTEZZA_TEST_POSTGRES_URL"


def _postgres_url():
    url = os.environ.get(PG_ENV)
    if not url:
        pytest.skip(
            f"{PG_ENV} is not set: no PostgreSQL server (run `make test`, which starts "
            "one with scripts/test-postgres.sh)"
        )
    import sqlalchemy as sa

    name = f"fortezza_test_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(url, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f'CREATE DATABASE "{name}"'))
    test_url = sa.engine.make_url(url).set(database=name).render_as_string(hide_password=False)
    return admin, name, test_url


@pytest.fixture(
    params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)],
)
def store_url(request, tmp_path):
    """A SQLAlchemy URL of an empty store: SQLite file, or a fresh PostgreSQL database."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'monitoring.sqlite'}"
        return
    import sqlalchemy as sa

    admin, name, url = _postgres_url()
    yield url
    with admin.connect() as conn:
        conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    admin.dispose()


@pytest.fixture
def opening_verdicts() -> Callable[..., list[Alert]]:
    """Verdicts on pair P's opening_mm, one a month from 2026-01-01 (noon UTC): call
    with the values and their statuses (and Alert fields, e.g. message); a verdict is
    an onset where its status leaves "normal"."""

    def make(values: Sequence[float], statuses: Sequence[Status], **fields) -> list[Alert]:
        times = [dt.datetime(2026, 1 + i, 1, 12, tzinfo=dt.UTC) for i in range(len(values))]
        return [
            Alert(
                kind="pair",
                subject_id="P",
                quantity="opening_mm",
                time=t,
                value=v,
                status=s,
                onset=s != "normal" and (i == 0 or statuses[i - 1] == "normal"),
                **fields,
            )
            for i, (t, v, s) in enumerate(zip(times, values, statuses, strict=True))
        ]

    return make
