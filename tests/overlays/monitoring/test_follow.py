"""`fortezza monitor --follow`: new rows taken in as they arrive; a silent sensor is "no data"."""

from __future__ import annotations

import datetime as dt

from fortezza.io import read_json
from overlays.monitoring import pipeline
from tests.overlays.monitoring.synthetic import make_site


def test_follow_takes_in_new_rows_and_flags_a_silent_sensor(tmp_path, monkeypatch):
    site, _ = make_site(
        tmp_path / "site", n_epochs=4, anomaly_index=None, sensor_hours=12, with_cracks=False
    )
    toml = site.config_path.read_text(encoding="utf-8")
    site.config_path.write_text(
        toml.replace('csv = "sensors/CM1.csv"', 'csv = "sensors/CM1.csv"\nsilent_after_hours = 48'),
        encoding="utf-8",
    )
    csv = site.sensors_dir / "CM1.csv"
    last = dt.datetime.fromisoformat(csv.read_text().strip().splitlines()[-1].split(",")[0])
    last = last if last.tzinfo else last.replace(tzinfo=dt.UTC)
    monkeypatch.setattr(pipeline, "_now", lambda: last + dt.timedelta(hours=1))
    runs = pipeline.follow(site, every_s=0.0, runs=3)
    first = next(runs)
    assert not first.skipped and first.statuses["sensor"]["CM1"] != "no data"
    # The logger uploads two more readings: only those are taken in.
    with open(csv, "a", encoding="utf-8") as f:
        for h in (12, 24):
            t = (last + dt.timedelta(hours=h)).strftime("%Y-%m-%dT%H:%M:%SZ")
            f.write(f"{t},12000.5\n")  # µm
    second = next(runs)
    assert second.counts["new_measurements"] == 2
    third = next(runs)
    assert third.skipped  # nothing new: nothing redone
    # Then it falls silent for four days.
    monkeypatch.setattr(pipeline, "_now", lambda: last + dt.timedelta(hours=24 + 96))
    silent = pipeline.run(site, show_progress=False)
    assert silent.skipped and silent.statuses["sensor"]["CM1"] == "no data"
    report = read_json(site.report_path("monitor"))
    assert report["sensor_data"]["CM1"]["status"] == "no data"
    assert report["sensor_data"]["CM1"]["silent_hours"] == 96.0
    assert report["status"]["sensor"]["CM1"] == "no data"
