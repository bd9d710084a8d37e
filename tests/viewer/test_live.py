"""The live viewer without a browser: change detection on the site folder and the
monitoring store, what is said about it, and a running viewer showing it to each
connected client (real websockets); per-browser state in engineer mode."""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import time

import pytest

from tests.overlays.monitoring.conftest import store_url  # noqa: F401 — SQLite, and PostgreSQL when up
from tests.viewer import site_builder as sb
from tests.viewer.conftest import FakeBrowser, wait_for

NEW_EPOCH = "2026-10-15"


def ingest_crackmeter(site, hours: int, *, opening_mm: float) -> dt.datetime:
    """Readings of CM1 after the CSV's last one, through the store's API (as
    `fortezza monitor` ingest writes them); returns the last reading's time."""
    from overlays.monitoring.store import open_store
    from overlays.monitoring.transaction import NewMeasurement

    t0 = dt.datetime(2026, 8, 4, tzinfo=dt.UTC)
    times = [t0 + dt.timedelta(hours=h) for h in range(hours)]
    with open_store(site) as store, store.transaction() as tx:
        tx.add_measurements(
            "sensor",
            "CM1",
            "opening",
            [NewMeasurement(time=t, value=opening_mm) for t in times],
            unit="mm",
            source="test-ingest",
        )
    return times[-1]


def write_new_epoch(site, *, extra_opening_mm: float = 0.5) -> None:
    """markers/NEW_EPOCH.json: the last epoch's map with every pair opened further."""
    from overlays.markers.io import write_epoch

    last = sb.marker_map(len(sb.EPOCHS) - 1)
    pairs = tuple(
        dataclasses.replace(
            p,
            opening_mm=(p.opening_mm or 0.0) + extra_opening_mm,
            distance_mm=(p.distance_mm or 0.0) + extra_opening_mm,
            delta_distance_mm=(p.delta_distance_mm or 0.0) + extra_opening_mm,
        )
        for p in last.pairs
    )
    write_epoch(site, dataclasses.replace(last, epoch=NEW_EPOCH, pairs=pairs))


@pytest.fixture
def monitored_site(tmp_path):
    from overlays.monitoring.pipeline import run as monitor

    site = sb.build_site(tmp_path / "s", subdivisions=2)
    monitor(site, show_progress=False)
    return site


def test_change_detection_sees_epochs_readings_and_alerts(tmp_path, store_url, monkeypatch, caplog):  # noqa: F811
    from overlays.monitoring.pipeline import run as monitor
    from viewer.data import load_site_data
    from viewer.live import LiveRefresh

    monkeypatch.setenv("FORTEZZA_STORE_URL", store_url)
    site = sb.build_site(tmp_path / "s", model=False)
    monitor(site, show_progress=False)
    seen = []
    live = LiveRefresh(
        site,
        site.load_config(),
        load_site_data(site),
        interval_s=3600,
        on_change=lambda d, ch: seen.append((d, ch)),
    )
    assert live.poll() == [] and not seen  # nothing moved: nothing re-read
    assert live.n_reloads == 0

    last = ingest_crackmeter(site, 5, opening_mm=3.5)
    changes = live.poll()
    (sensor,) = [c for c in changes if c.kind == "sensor"]
    assert sensor.id == "CM1" and "5 new readings" in sensor.text
    assert "3.5 mm" in sensor.text and last.strftime("%Y-%m-%d %H:%M UTC") in sensor.text
    assert not [c for c in changes if c.kind in ("epoch", "pair")]
    assert seen[-1][0].sensors["CM1"][0].values[-1] == pytest.approx(3.5)

    write_new_epoch(site)
    changes = live.poll()
    assert [c.text for c in changes if c.kind == "epoch"] == [f"New epoch {NEW_EPOCH}"]
    pair = next(c for c in changes if c.id == "27-20")
    assert "27-20 · 501.20 ± 0.03 mm" in pair.text  # its label at the new epoch
    assert live.data.epochs[-1] == NEW_EPOCH

    # The monitor judges the new epoch: the store's verdicts (alerts) change.
    monitor(site, show_progress=False)
    changes = live.poll()
    moved = {c.id: c.text for c in changes}
    assert "Pair 27-20: alert (was watch)" in moved["27-20"]

    # The store cannot be read for a while (locked, moved, server down): what is shown
    # stays (not the CSV files as if there were no store), one warning, then back.
    from overlays.monitoring.store import Store

    real = Store.revision

    def broken(self):
        raise RuntimeError("database is locked")

    monkeypatch.setattr(Store, "revision", broken)
    live._store.close()
    with caplog.at_level(logging.WARNING, logger="viewer.live"):
        assert live.poll() == [] and live.poll() == []
    assert caplog.text.count("cannot read it any more (database is locked)") == 1
    assert live.data.store_statuses and live.data.sensors["CM1"][0].values[-1] == 3.5
    monkeypatch.setattr(Store, "revision", real)
    assert live.poll() == []  # readable again, nothing new

    # site.toml edited: said, not applied (the overlays are built from it).
    toml = site.config_path
    toml.write_text(toml.read_text(encoding="utf-8") + "\n", encoding="utf-8")
    assert [c.kind for c in live.poll()] == ["config"]


def test_running_viewer_shows_new_data_to_each_browser(monitored_site):
    """Two browsers, one looking at the first epoch: an ingest and a new epoch reach
    both (a notification each), the one at the latest state follows, the other stays."""
    from viewer.app import start

    site = monitored_site
    app = start(site, port=0, mode="engineer", refresh_s=0.5)
    browsers = [FakeBrowser(app.url) for _ in range(2)]
    try:
        wait_for(lambda: len(app.views) == 2, what="two browsers")
        live_view, old_view = (app.views[c] for c in sorted(app.views))
        browsers[1].set_gui(old_view.slider, 0)
        wait_for(lambda: old_view.epoch == sb.EPOCHS[0], what="the second browser's epoch")
        before_old = old_view.sensors["CM1"].handles["label"].text
        # Open panels: TH1's in the first browser, CM1's in the second.
        handles = app.server.get_clients()
        assert live_view.client_id is not None and old_view.client_id is not None
        app.panels.show(handles[live_view.client_id], "sensor", "TH1", None)
        app.panels.show(handles[old_view.client_id], "sensor", "CM1", old_view.epoch)
        th1_panel = app.panels.selections[live_view.client_id]
        cm1_panel = app.panels.selections[old_view.client_id]

        t0 = time.monotonic()
        ingest_crackmeter(site, 3, opening_mm=3.5)
        label = live_view.sensors["CM1"].handles["label"]
        wait_for(lambda: "3.5 mm" in label.text, timeout_s=30, what="the new reading's label")
        dt_ingest = time.monotonic() - t0
        assert old_view.sensors["CM1"].handles["label"].text == before_old  # stays on its epoch
        # CM1's chart is redrawn with the new readings; TH1's, untouched, is left alone.
        wait_for(
            lambda: app.panels.selections.get(old_view.client_id) not in (None, cm1_panel),
            what="CM1's panel redrawn",
        )
        assert app.panels.selections[live_view.client_id] is th1_panel
        for b in browsers:
            wait_for(
                lambda b=b: any(
                    "Sensor CM1: 3 new readings" in n["body"] for n in b.notifications()
                ),
                what="the notification",
            )

        write_new_epoch(site)
        wait_for(lambda: live_view.slider.max == len(sb.EPOCHS), what="the slider's new epoch")
        assert live_view.epoch is None and live_view.slider.value == len(sb.EPOCHS)
        assert "+1.70 mm" in live_view.cracks["C1"].handles["label"].text
        assert old_view.epoch == sb.EPOCHS[0] and "+0.00 mm" in old_view.cracks["C1"].label
        wait_for(
            lambda: any(n["title"] == "New epoch" for n in browsers[0].notifications()),
            what="the new epoch's notification",
        )
        print(f"ingest → label {dt_ingest:.2f} s with --refresh 0.5")
    finally:
        for b in browsers:
            b.close()
        app.stop()


def test_each_browser_has_its_own_epoch_unless_presenting(viewer_site):
    from viewer.app import start

    app = start(viewer_site, port=0, mode="engineer", refresh_s=0)
    a, b = FakeBrowser(app.url), FakeBrowser(app.url)
    try:
        wait_for(lambda: len(app.views) == 2, what="two browsers")
        va, vb = (app.views[c] for c in sorted(app.views))
        assert va.slider is not vb.slider and va.measure is not vb.measure
        a.set_gui(va.slider, 0)
        wait_for(lambda: va.epoch == sb.EPOCHS[0], what="the first browser's epoch")
        assert va.cracks["C1"].status == "normal" and "+0.00 mm" in va.cracks["C1"].label
        assert vb.epoch is None and vb.cracks["C1"].status == "alert"
        assert "+1.20 mm" in vb.cracks["C1"].handles["label"].text
        assert app.cracks["C1"].status == "alert"  # the shared scene is untouched
        # Each browser's nodes went to that browser only.
        sent_a = [m for m in a.received if m.get("type") == "SceneNodeUpdateMessage"]
        sent_b = [m for m in b.received if m.get("type") == "SceneNodeUpdateMessage"]
        assert any("normal" in str(m) or "+0.00" in str(m) for m in sent_a)
        assert not any("+0.00" in str(m) for m in sent_b)
        for browser in (a, b):  # its own slider and tools (public mode sends none)
            kinds = {m.get("type") for m in browser.received}
            assert {"GuiSliderMessage", "GuiCheckboxMessage"} <= kinds
    finally:
        a.close()
        b.close()
        app.stop()

    app = start(viewer_site, port=0, mode="engineer", refresh_s=0, presenter=True)
    a, b = FakeBrowser(app.url), FakeBrowser(app.url)
    try:
        wait_for(lambda: len(app.server.get_clients()) == 2, what="two browsers")
        assert not app.views and app.shared.slider is not None
        a.set_gui(app.shared.slider, 0)
        wait_for(lambda: app.epoch == sb.EPOCHS[0], what="the shared epoch")
        assert app.cracks["C1"].status == "normal"  # everyone's
    finally:
        a.close()
        b.close()
        app.stop()


def test_refresh_option_on_the_command_line(viewer_site, capsys):
    from fortezza.cli import main

    assert main(["view", str(viewer_site.root), "--refresh", "-5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--refresh" in err and len(err.splitlines()) == 1
    assert main(["view", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--refresh" in out and "--presenter" in out
