"""Live viewer benchmark: what a running viewer's polling costs, and how long new
sensor readings take to reach a connected browser.

    python -m bench.viewer_live [--site SITE] [--trials N]

Table 1, the cost of one look for new data when nothing changed (the fingerprint:
stats of the files the viewer reads plus one store query, `viewer.live`) against
re-reading the whole site every time (`load_site_data`, what a poll without the
fingerprint would do), medians of repeated calls.

Table 2, per `--refresh` setting: readings are written to the monitoring store
(`Store.transaction`, as `fortezza monitor` does) while a websocket client is
connected (tests.viewer.conftest.FakeBrowser: the protocol of viser's web client,
no rendering); the time from the commit to the client receiving the sensor label
with the new value, median and worst of N trials started at random moments of the
polling period. The browser test (tests/viewer/test_browser.py,
test_live_viewer_in_the_browser) checks the same in Chromium, label and chart.

Sites: the viewer tests' wall (tests/viewer/site_builder.py) and, with --site, a
copy of SITE (the bench writes readings into its store), each monitored first.
"""

from __future__ import annotations

import datetime as dt
import random
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench.harness import Table, main_guard, write_tables
from fortezza.site import SiteFolder


def _arg(name: str, default: str | None) -> str | None:
    args = sys.argv[1:]
    return args[args.index(name) + 1] if name in args else default


def _sites(tmp: Path) -> list[SiteFolder]:
    """The viewer tests' wall, and a copy of --site when given, each monitored."""
    from overlays.monitoring.pipeline import run as monitor
    from tests.viewer import site_builder

    sites = [site_builder.build_site(tmp / "wall", subdivisions=3)]
    src = _arg("--site", None)
    if src is not None:
        # What the viewer reads (not the photos nor the ground truth).
        skip = shutil.ignore_patterns("photos", "ground_truth", "closeups")
        shutil.copytree(src, tmp / "site", symlinks=True, ignore=skip)
        sites.append(SiteFolder(tmp / "site"))
    for site in sites:
        monitor(site, show_progress=False)
    return sites


def _ingest(site: SiteFolder, sensor: str, quantity: str, unit: str, t: dt.datetime, v: float):
    from overlays.monitoring.store import open_store
    from overlays.monitoring.transaction import NewMeasurement

    with open_store(site) as store, store.transaction() as tx:
        tx.add_measurements(
            "sensor",
            sensor,
            quantity,
            [NewMeasurement(time=t, value=v)],
            unit=unit,
            source="bench",
        )


def main() -> None:
    main_guard("viewer_live")
    from tests.viewer.conftest import FakeBrowser
    from viewer.app import start
    from viewer.data import load_site_data
    from viewer.live import LiveRefresh

    trials = int(_arg("--trials", "5") or 5)
    tmp = Path(tempfile.mkdtemp(prefix="bench-live-"))
    t1 = Table(
        "One look for new data, nothing changed (median ms)",
        ["site", "re-read the site (load_site_data) — baseline", "fingerprint", "ratio"],
    )
    t2 = Table(
        f"Sensor readings committed → label received by a connected client ({trials} trials, s)",
        ["site", "--refresh s", "median s", "worst s", "bound (refresh + re-read)"],
    )
    rng = random.Random(0)
    try:
        for site in _sites(tmp):
            cfg = site.load_config()
            data = load_site_data(site, cfg)
            n_readings = sum(len(s.times) for v in data.sensors.values() for s in v)
            name = f"{cfg.site.name} ({len(data.epochs)} epochs, {n_readings} readings)"
            sensor = next(s.id for s in cfg.sensors if data.sensors.get(s.id))
            series = data.sensors[sensor][0]
            last_t = max(series.times)

            live = LiveRefresh(site, cfg, data, interval_s=3600, on_change=lambda d, c: None)
            poll_times, reload_times = [], []
            for _ in range(20):
                t0 = time.perf_counter()
                assert live.poll() == []
                poll_times.append(time.perf_counter() - t0)
            for _ in range(5):
                t0 = time.perf_counter()
                load_site_data(site, cfg)
                reload_times.append(time.perf_counter() - t0)
            live.stop()
            re_ms = 1000 * statistics.median(reload_times)
            fp_ms = 1000 * statistics.median(poll_times)
            t1.add(name, re_ms, fp_ms, fp_ms / re_ms)

            for refresh in (2.0, 10.0):
                app = start(site, port=0, mode="engineer", refresh_s=refresh)
                browser = FakeBrowser(app.url)
                try:
                    t_wait = time.monotonic()
                    while not app.views and time.monotonic() - t_wait < 60:
                        time.sleep(0.05)
                    got = []
                    for k in range(trials):
                        time.sleep(rng.uniform(0, refresh))  # a random moment of the period
                        last_t += dt.timedelta(hours=1)
                        value = 1000.0 + 10 * k + refresh  # unique: the label says which
                        shown = f"{value:.3g} {series.unit}".strip()
                        n_before = len(browser.received)
                        _ingest(site, sensor, series.name, series.unit, last_t, value)
                        t0 = time.monotonic()
                        while time.monotonic() - t0 < 3 * refresh + 60:
                            if any(shown in str(m) for m in browser.received[n_before:]):
                                got.append(time.monotonic() - t0)
                                break
                            time.sleep(0.02)
                        else:
                            got.append(float("nan"))
                    t2.add(name, refresh, statistics.median(got), max(got), refresh + re_ms / 1000)
                finally:
                    browser.close()
                    app.stop()
        site_arg = _arg("--site", None)
        write_tables(
            "viewer_live",
            [t1, t2],
            command="python -m bench.viewer_live"
            + (f" --site {site_arg}" if site_arg else "")
            + (f" --trials {trials}" if "--trials" in sys.argv else ""),
            intro="Sites: the viewer tests' wall (tests/viewer/site_builder.py) and, with "
            "--site, a copy of that site; each monitored first (SQLite store).",
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
