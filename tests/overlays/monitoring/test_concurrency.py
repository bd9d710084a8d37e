"""Ingest while viewers read and a report is made: separate processes on one store
(SQLite file and PostgreSQL), no lock error, no lost or duplicated row.

One process appends hourly crackmeter readings to the site's CSV and runs the monitor
step after each batch (as `fortezza monitor --follow` does), two processes read the
store in a loop through its read API (as the live viewer does: series, latest,
current verdicts, alerts, counts) and one writes the inspection report twice. Every
process reports what it saw; the test checks the row count after each batch, that
no reader ever saw fewer rows than before (or a torn batch), and that nobody failed.
"""

from __future__ import annotations

import datetime as dt
import multiprocessing as mp
import time
import traceback
from pathlib import Path

import pytest

from fortezza.site import SiteFolder
from overlays.monitoring.pipeline import MonitorConfig
from overlays.monitoring.pipeline import run as monitor
from overlays.monitoring.store import open_store
from tests.viewer.site_builder import build_site

BATCHES = 4
ROWS_PER_BATCH = 96  # four days of hourly readings
T_FIRST = dt.datetime(2026, 8, 3, tzinfo=dt.UTC)  # after the site's 200 daily readings


def _cm1_count(url: str) -> int:
    with open_store(url) as st:
        return len(st.series("sensor", "CM1", "opening"))


def _ingest(root: str, url: str, out: mp.Queue) -> None:
    try:
        site, counts = SiteFolder(Path(root)), []
        for b in range(BATCHES):
            with open(site.sensors_dir / "CM1.csv", "a", encoding="utf-8") as f:
                for i in range(ROWS_PER_BATCH):
                    t = T_FIRST + dt.timedelta(hours=b * ROWS_PER_BATCH + i)
                    f.write(f"{t.isoformat()},{2.8 + 0.0001 * i:.4f}\n")
            monitor(site, config=MonitorConfig(store_url=url), show_progress=False)
            counts.append(_cm1_count(url))
        out.put(("ingest", counts, None))
    except Exception:
        out.put(("ingest", None, traceback.format_exc()))


def _read(url: str, done, out: mp.Queue) -> None:
    seen: list[int] = []
    try:
        with open_store(url) as st:  # one store kept open, as a viewer does
            while not done.is_set():
                n = len(st.series("sensor", "CM1", "opening"))
                st.latest("sensor", "CM1", "opening")
                st.current()
                st.alerts(current_only=True, include_watch=True)
                st.status("crack", "C1")
                st.counts()
                seen.append(n)
                time.sleep(0.02)  # a viewer polls; a tight loop would only starve the writer
        out.put(("read", seen, None))
    except Exception:
        out.put(("read", seen, traceback.format_exc()))


def _report(root: str, url: str, out: mp.Queue) -> None:
    from publish.report import write_report

    try:
        site, rows = SiteFolder(Path(root)), []
        for i in range(2):
            res = write_report(site, Path(root) / f"report-{i}.html", store_url=url)
            rows.append(len(res.latest))
        out.put(("report", rows, None))
    except Exception:
        out.put(("report", None, traceback.format_exc()))


def test_ingest_while_two_viewers_read_and_a_report_is_made(store_url, tmp_path):
    site = build_site(tmp_path / "site")
    monitor(site, config=MonitorConfig(store_url=store_url), show_progress=False)
    n0 = _cm1_count(store_url)
    assert n0 == 200
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    done = ctx.Event()
    writers = [
        ctx.Process(target=_ingest, args=(str(site.root), store_url, q)),
        ctx.Process(target=_report, args=(str(site.root), store_url, q)),
    ]
    readers = [ctx.Process(target=_read, args=(store_url, done, q)) for _ in range(2)]
    for p in readers + writers:
        p.start()
    try:
        got = {}
        for _ in writers:
            kind, rows, err = q.get(timeout=300)
            assert err is None, f"{kind}: {err}"
            got[kind] = rows
        done.set()
        seen = []
        for _ in readers:
            kind, rows, err = q.get(timeout=60)
            assert err is None, f"{kind}: {err}"
            seen.append(rows)
    finally:
        done.set()
        for p in readers + writers:
            p.join(timeout=30)
            if p.is_alive():
                p.kill()
    final = n0 + BATCHES * ROWS_PER_BATCH
    assert got["ingest"] == [n0 + ROWS_PER_BATCH * (b + 1) for b in range(BATCHES)]
    assert got["report"] and all(n > 0 for n in got["report"])
    assert _cm1_count(store_url) == final
    for rows in seen:
        assert rows, "a reader never got to read"
        # never fewer rows than before, never a torn batch (a batch is one transaction)
        assert all(a <= b for a, b in zip(rows, rows[1:], strict=False))
        assert set(rows) <= {n0 + ROWS_PER_BATCH * b for b in range(BATCHES + 1)}
    # the readers read while the batches landed, not only before or after
    assert len({n for rows in seen for n in rows}) >= 2


def _small_store(tmp_path: Path) -> tuple[SiteFolder, str]:
    site = build_site(tmp_path / "site")
    url = f"sqlite:///{tmp_path / 'store.sqlite'}"
    monitor(site, config=MonitorConfig(store_url=url), show_progress=False)
    return site, url


def test_a_locked_store_says_so_in_one_line(tmp_path, monkeypatch):
    import sqlite3

    from fortezza.errors import UserError
    from overlays.monitoring import store as store_module

    _, url = _small_store(tmp_path)
    monkeypatch.setattr(store_module, "BUSY_TIMEOUT_S", 0.2)
    holder = sqlite3.connect(tmp_path / "store.sqlite", isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")  # another process in the middle of a write
    try:
        with open_store(url) as st:
            pass
    except UserError as e:  # the open itself reads the schema version
        assert "the database is locked" in str(e) and "\n" not in str(e)
    else:
        raise AssertionError(f"{st} opened a locked store without waiting")
    holder.execute("ROLLBACK")
    with open_store(url) as st:
        n = len(st.series("sensor", "CM1", "opening"))
        holder.execute("BEGIN EXCLUSIVE")
        with pytest.raises(UserError, match="the database is locked.*try again"):
            st.series("sensor", "CM1", "opening")
        with (
            pytest.raises(UserError, match="the database is locked.*Nothing was changed"),
            st.transaction() as tx,
        ):
            tx.epoch("2030-01-01")
        holder.execute("ROLLBACK")
        assert len(st.series("sensor", "CM1", "opening")) == n and "2030-01-01" not in st.epochs()
    holder.close()


def test_a_store_moved_away_is_not_recreated_empty(tmp_path):
    from fortezza.errors import UserError

    _, url = _small_store(tmp_path)
    with open_store(url) as st:
        assert st.series("sensor", "CM1", "opening")
        (tmp_path / "store.sqlite").rename(tmp_path / "elsewhere.sqlite")
        st.engine.dispose()  # the next read needs a new connection
        with pytest.raises(UserError, match="the database file is gone.*moved or deleted"):
            st.series("sensor", "CM1", "opening")
    assert not (tmp_path / "store.sqlite").exists()
