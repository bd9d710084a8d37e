"""The store API on SQLite and PostgreSQL: round trips, idempotence, transactions."""

from __future__ import annotations

import datetime as dt

import pytest
import sqlalchemy as sa

from fortezza.errors import UserError
from overlays.monitoring.alerts import Alert
from overlays.monitoring.store import NewMeasurement, epoch_time, open_store

UTC = dt.UTC


def _values(n, *, offset=0.0):
    return [
        NewMeasurement(
            time=epoch_time(dt.date(2026, 1, 1) + dt.timedelta(days=30 * i)),
            value=0.1 * i + offset,
            sigma=0.05,
            epoch=(dt.date(2026, 1, 1) + dt.timedelta(days=30 * i)).isoformat(),
        )
        for i in range(n)
    ]


def test_round_trip_and_idempotent_rewrite(store_url):
    with open_store(store_url, site_key="S") as store:
        assert store.series("pair", "27-20", "opening_mm") == []  # empty store: no error
        assert store.latest("pair", "27-20", "opening_mm") is None
        assert store.status("pair", "27-20") == "normal"
        assert store.alerts() == []
        with store.transaction(site_name="Site S") as tx:
            tx.subject("pair", "27-20", crack="C1", detail={"markers": [27, 20]})
            tx.add_measurements(
                "pair", "27-20", "opening_mm", _values(6), unit="mm", source="markers"
            )
        with store.transaction() as tx:  # same identities again, one value changed
            tx.add_measurements(
                "pair",
                "27-20",
                "opening_mm",
                _values(6, offset=1.0)[:1],
                unit="mm",
                source="markers",
            )
            tx.add_measurements(
                "pair", "27-20", "opening_mm", _values(6)[1:], unit="mm", source="markers"
            )
        s = store.series("pair", "27-20", "opening_mm")
        assert len(s) == 6
        t, v, sigma = s[0]
        assert t == dt.datetime(2026, 1, 1, 12, tzinfo=UTC)
        assert v == pytest.approx(1.0) and sigma == pytest.approx(0.05)
        assert store.latest("pair", "27-20", "opening_mm").value == pytest.approx(0.5)
        assert store.epochs()[0] == "2026-01-01" and len(store.epochs()) == 6
        assert store.quantities("pair", "27-20") == {"opening_mm": "mm"}
        (sub,) = store.subjects("pair")
        assert sub.crack == "C1" and sub.detail == {"markers": [27, 20]}
        assert store.counts() == {"subjects": 1, "epochs": 6, "measurements": 6, "assessments": 0}
        since = dt.datetime(2026, 3, 1, tzinfo=UTC)
        assert len(store.series("pair", "27-20", "opening_mm", since=since)) == 4
    # Re-opened without a key: the only site is chosen; migrations are a no-op.
    with open_store(store_url) as again:
        assert again.site_key == "S"
        assert len(again.series("pair", "27-20", "opening_mm")) == 6


def test_failed_transaction_changes_nothing(store_url):
    with open_store(store_url, site_key="S") as store:
        with store.transaction() as tx:
            tx.add_measurements(
                "sensor", "TH1", "temperature", _values(3), unit="°C", source="sensor"
            )
        with pytest.raises(RuntimeError), store.transaction() as tx:
            tx.add_measurements(
                "sensor", "TH1", "temperature", _values(3, offset=5.0), unit="°C", source="sensor"
            )
            tx.add_measurements(
                "sensor", "TH2", "temperature", _values(3), unit="°C", source="sensor"
            )
            raise RuntimeError("interrupted half-way")
        assert [p.value for p in store.series("sensor", "TH1", "temperature")] == pytest.approx(
            [0, 0.1, 0.2]
        )
        assert store.subjects() == [store.subjects()[0]] and store.subjects()[0].id == "TH1"


def test_status_and_alerts_follow_latest_verdicts(store_url, opening_verdicts):
    with open_store(store_url, site_key="S") as store:
        verdicts = opening_verdicts((0.1, 2.0, 0.2), ("normal", "alert", "normal"))
        times = [v.time for v in verdicts]
        rot = [
            Alert(
                kind="pair",
                subject_id="P",
                quantity="rotation_deg",
                time=times[-1],
                value=0.07,
                status="watch",
            )
        ]
        with store.transaction() as tx:
            tx.replace_assessments("pair", "P", "opening_mm", verdicts)
            tx.replace_assessments("pair", "P", "rotation_deg", rot)
        assert store.status("pair", "P") == "watch"
        assert store.status("pair", "P", "opening_mm") == "normal"
        hist = store.alerts()
        assert [(a.time, a.value) for a in hist] == [(times[1], 2.0)]
        assert store.alerts(current_only=True) == []
        assert [a.quantity for a in store.alerts(current_only=True, include_watch=True)] == [
            "rotation_deg"
        ]
        with store.transaction() as tx:  # replaced, not appended
            tx.replace_assessments("pair", "P", "opening_mm", verdicts[:1])
        assert store.alerts() == []


def test_schema_is_made_by_alembic_migrations(store_url):
    open_store(store_url, site_key="S").close()
    engine = sa.create_engine(store_url)
    with engine.connect() as conn:
        rev = conn.execute(sa.text("SELECT version_num FROM alembic_version")).scalar()
        tables = set(sa.inspect(conn).get_table_names())
    engine.dispose()
    assert rev == "0004"
    assert {"sites", "epochs", "subjects", "measurements", "assessments"} <= tables


def test_bad_urls_are_one_line_user_errors(tmp_path):
    with pytest.raises(UserError, match="cannot use this URL|not a SQLAlchemy URL"):
        open_store("nonsense://")
    with pytest.raises(UserError, match="no monitoring store yet"):
        open_store(f"sqlite:///{tmp_path / 'absent.sqlite'}", create=False)
    with pytest.raises(UserError, match="cannot open it"):
        open_store("postgresql+psycopg://nobody@/x?host=/nonexistent-socket-dir")


def test_upgrade_from_first_schema_keeps_data(tmp_path):
    """A store made by revision 0001 is upgraded on open, its measurements kept."""
    from alembic import command
    from alembic.config import Config

    from overlays.monitoring.store import MIGRATIONS

    url = f"sqlite:///{tmp_path / 'old.sqlite'}"
    engine = sa.create_engine(url)
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0001")
        conn.execute(
            sa.text(
                "INSERT INTO sites (id, key, name, created_at) VALUES (1, 'S', 'S', '2026-01-01')"
            )
        )
        conn.execute(
            sa.text(
                "INSERT INTO subjects (id, site_id, kind, key, name) VALUES (1, 1, 'pair', 'P', '')"
            )
        )
        conn.execute(
            sa.text(
                "INSERT INTO measurements (subject_id, time, quantity, value, sigma, unit, source) "
                "VALUES (1, '2026-01-01 12:00:00', 'opening_mm', 0.25, 0.05, 'mm', 'markers')"
            )
        )
    engine.dispose()
    with open_store(url) as store:
        assert [p.value for p in store.series("pair", "P", "opening_mm")] == [0.25]
        with store.transaction() as tx:
            tx.replace_assessments(
                "pair", "P", "opening_mm",
                [Alert(kind="pair", subject_id="P", quantity="opening_mm", time=dt.datetime(2026, 1, 1, 12, tzinfo=UTC), value=0.25, status="alert", onset=True)],
            )  # fmt: skip
        assert len(store.alerts()) == 1
