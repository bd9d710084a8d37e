"""`fortezza series`: every measurement with unit and σ, as CSV and Excel."""

from __future__ import annotations

import csv
import datetime as dt

import pytest

from fortezza.errors import UserError
from overlays.monitoring.alerts import Alert
from overlays.monitoring.export import COLUMNS, export_series
from overlays.monitoring.store import NewMeasurement, open_store

T = [dt.datetime(2026, m, 15, 12, tzinfo=dt.UTC) for m in (1, 2)]


def _store(tmp_path):
    store = open_store(f"sqlite:///{tmp_path / 'm.sqlite'}", site_key="S")
    with store.transaction(site_name="S") as tx:
        tx.add_measurements("pair", "27-20", "opening_mm",
                            [NewMeasurement(time=t, value=v, sigma=0.05) for t, v in zip(T, (0.0, 2.5), strict=True)],
                            unit="mm", source="markers")  # fmt: skip
        tx.add_measurements("sensor", "TH1", "temperature",
                            [NewMeasurement(time=T[0], value=11.5)], unit="°C", source="sensor:TH1.csv")  # fmt: skip
        tx.replace_assessments("pair", "27-20", "opening_mm", [
            Alert(kind="pair", subject_id="27-20", quantity="opening_mm", time=T[1], value=2.5,
                  status="alert", method="limits", onset=True, message="beyond the alert limit 1 mm"),
        ])  # fmt: skip
    return store


def test_csv_and_excel_hold_every_measurement_with_unit_and_sigma(tmp_path):
    openpyxl = pytest.importorskip("openpyxl")
    with _store(tmp_path) as store:
        assert export_series(store, tmp_path / "s.csv") == 3
        assert export_series(store, tmp_path / "s.xlsx") == 3
    with open(tmp_path / "s.csv", encoding="utf-8") as f:
        table = list(csv.DictReader(f))
    assert list(table[0]) == list(COLUMNS)
    pair = [r for r in table if r["subject"] == "27-20"]
    assert [(r["value"], r["sigma"], r["unit"]) for r in pair] == [
        ("0.0", "0.05", "mm"),
        ("2.5", "0.05", "mm"),
    ]
    assert pair[1]["status"] == "alert" and "1 mm" in pair[1]["why"]
    th = next(r for r in table if r["subject"] == "TH1")
    assert th["unit"] == "°C" and th["sigma"] == ""
    wb = openpyxl.load_workbook(tmp_path / "s.xlsx")
    assert [c.value for c in wb["measurements"][1]] == list(COLUMNS)
    assert wb["measurements"].max_row == 4 and wb["alerts"].max_row == 2


def test_empty_store_and_wrong_suffix_are_one_line_errors(tmp_path):
    with open_store(f"sqlite:///{tmp_path / 'e.sqlite'}", site_key="S") as store:
        with pytest.raises(UserError, match="no measurements in the store yet"):
            export_series(store, tmp_path / "s.csv")
        with pytest.raises(UserError, match=r"\.csv or \.xlsx"):
            export_series(store, tmp_path / "s.pdf")
