"""Sensor CSV parsing: units from headers, UTC times, line-numbered errors."""

from __future__ import annotations

import datetime as dt

import pytest

from fortezza.errors import UserError
from overlays.monitoring.sensors import read_sensor_csv


def _write(tmp_path, text, name="S.csv"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_units_times_and_missing_values(tmp_path):
    p = _write(
        tmp_path,
        "time,opening [µm],temperature [°F],humidity [%RH]\n"
        "# installed 2026-01-01\n"
        "2026-01-01T00:00:00,1500,32,55\n"
        "2026-01-01T02:00:00+01:00,,212,1.5\n"
        "\n"
        "2026-01-01 03:00:00Z,1510.5,50,\n",
    )
    d = read_sensor_csv(p, sensor_id="CM1")
    assert [(c.quantity, c.unit) for c in d.columns] == [
        ("opening", "mm"),
        ("temperature", "°C"),
        ("humidity", "%"),
    ]
    assert d.times == (
        dt.datetime(2026, 1, 1, 0, tzinfo=dt.UTC),
        dt.datetime(2026, 1, 1, 1, tzinfo=dt.UTC),  # +01:00 → UTC
        dt.datetime(2026, 1, 1, 3, tzinfo=dt.UTC),
    )
    t, v = d.series("opening")
    assert len(t) == 2 and v == pytest.approx([1.5, 1.5105])
    assert d.series("temperature")[1] == pytest.approx([0.0, 100.0, 10.0])


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        (
            "2026-01-01T00:00:00,1.0\nyesterday,2.0\n",
            r"S\.csv:3: 'yesterday' is not an ISO 8601 time",
        ),
        (
            "2026-01-01T00:00:00,1.0\n2026-01-02T00:00:00,abc\n",
            r"S\.csv:3: column 'opening \[mm\]': 'abc' is not a number",
        ),
        (
            "2026-01-01T00:00:00,1.0,7\n",
            r"S\.csv:2: expected 2 columns \(time, opening \[mm\]\), got 3",
        ),
    ],
)
def test_malformed_rows_name_file_and_line(tmp_path, body, expected):
    p = _write(tmp_path, "time,opening [mm]\n" + body)
    with pytest.raises(UserError, match=expected):
        read_sensor_csv(p)
    lenient = read_sensor_csv(p, strict=False)
    assert len(lenient.skipped) == 1 and lenient.skipped[0].startswith(str(p))
    assert len(lenient.times) == body.count("\n") - 1


@pytest.mark.parametrize(
    ("header", "expected"),
    [
        ("when,opening [mm]", "first column must be 'time'"),
        ("time,opening", "has no unit"),
        ("time,opening [furlong]", "unknown unit 'furlong'"),
        ("time,opening [mm],opening [mm]", "appears twice"),
        ("time", "no quantity columns"),
    ],
)
def test_bad_headers(tmp_path, header, expected):
    p = _write(tmp_path, header + "\n")
    with pytest.raises(UserError, match=expected):
        read_sensor_csv(p)


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(UserError, match="CSV file not found"):
        read_sensor_csv(tmp_path / "absent.csv", sensor_id="TH9")
    with pytest.raises(UserError, match="empty file"):
        read_sensor_csv(_write(tmp_path, ""))


def test_write_then_read_a_sensor_file(tmp_path) -> None:
    import datetime as dt

    import numpy as np

    from overlays.monitoring.sensors import write_sensor_csv

    t0 = dt.datetime(2026, 3, 1, tzinfo=dt.UTC)
    times = [t0 + dt.timedelta(hours=h) for h in range(5)]
    values = np.array([[12.3, 55.0], [12.1, np.nan], [11.8, 57.0], [11.5, 58.0], [11.9, 60.0]])
    p = tmp_path / "TH1.csv"
    write_sensor_csv(p, times, [("temperature", "°C", ".1f"), ("humidity", "%", ".0f")], values)
    assert p.read_text(encoding="utf-8").splitlines()[:3] == [
        "time,temperature [°C],humidity [%]",
        "2026-03-01T00:00:00Z,12.3,55",
        "2026-03-01T01:00:00Z,12.1,",
    ]
    d = read_sensor_csv(p, sensor_id="TH1")
    assert d.times == tuple(times)
    assert [(c.quantity, c.unit) for c in d.columns] == [("temperature", "°C"), ("humidity", "%")]
    np.testing.assert_array_equal(d.values, values)
