"""Sensor CSV files: `read_sensor_csv` (the one reader: monitoring and viewer) and
`write_sensor_csv`; parsing with line-numbered errors, units from the header.

Format (docs/site-folder.md): UTF-8, comma-separated, one header row; first column
``time`` (ISO 8601; UTC when it has no offset), then one column per quantity with
its unit in brackets, e.g. ``time,temperature [°C],humidity [%]``. Empty cells are
missing values. Lines starting with ``#`` are comments.

Values are converted to each known quantity's canonical unit (temperature °C,
humidity %, opening mm, tilt deg) so that a crackmeter logging in µm and one
logging in mm land in the same series; other quantities keep the unit they have.
"""

from __future__ import annotations

import csv
import datetime as dt
import logging
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fortezza.config import Sensor
from fortezza.errors import UserError

logger = logging.getLogger(__name__)

#: Quantities a sensor of each kind should log.
EXPECTED: dict[str, tuple[str, ...]] = {
    "temperature_humidity": ("temperature", "humidity"),
    "crackmeter": ("opening",),
    "tiltmeter": ("tilt_x", "tilt_y"),
    "other": (),
}

_Conv = Callable[[float], float]
#: quantity -> (canonical unit, {accepted unit spelling: conversion to canonical})
UNITS: dict[str, tuple[str, dict[str, _Conv]]] = {
    "temperature": (
        "°C",
        {
            "°c": lambda v: v,
            "c": lambda v: v,
            "degc": lambda v: v,
            "deg c": lambda v: v,
            "k": lambda v: v - 273.15,
            "°f": lambda v: (v - 32.0) * 5.0 / 9.0,
            "f": lambda v: (v - 32.0) * 5.0 / 9.0,
        },
    ),
    "humidity": ("%", {"%": lambda v: v, "%rh": lambda v: v, "rh": lambda v: v}),
    "opening": (
        "mm",
        {
            "mm": lambda v: v,
            "µm": lambda v: v / 1000.0,
            "um": lambda v: v / 1000.0,
            "cm": lambda v: v * 10.0,
            "m": lambda v: v * 1000.0,
        },
    ),
    "tilt_x": (
        "deg",
        {
            "deg": lambda v: v,
            "°": lambda v: v,
            "rad": np.degrees,
            "mrad": lambda v: np.degrees(v / 1000.0),
        },
    ),
    "tilt_y": (
        "deg",
        {
            "deg": lambda v: v,
            "°": lambda v: v,
            "rad": np.degrees,
            "mrad": lambda v: np.degrees(v / 1000.0),
        },
    ),
}

_HEADER = re.compile(r"^\s*(?P<name>[^\[\]]+?)\s*(?:\[(?P<unit>[^\]]*)\])?\s*$")


@dataclass(frozen=True, kw_only=True)
class Column:
    """One quantity of a sensor file."""

    quantity: str
    """Normalised name: lower case, spaces as underscores ("tilt_x")."""
    unit: str
    """Canonical unit for known quantities, else as written in the header."""
    header: str
    """The header cell as written."""


@dataclass(frozen=True, kw_only=True)
class SensorData:
    """The readings of one sensor file, sorted by time."""

    sensor_id: str
    path: Path
    columns: tuple[Column, ...]
    times: tuple[dt.datetime, ...]
    """UTC, timezone-aware, increasing."""
    values: np.ndarray
    """(n_times, n_columns) float, NaN where missing, canonical units."""
    skipped: tuple[str, ...] = field(default_factory=tuple)
    """"file:line: why" of every bad row skipped (lenient parsing only)."""

    def series(self, quantity: str) -> tuple[tuple[dt.datetime, ...], np.ndarray]:
        """(times, values) of one quantity, missing values dropped."""
        j = next((i for i, c in enumerate(self.columns) if c.quantity == quantity), None)
        if j is None:
            return (), np.zeros(0)
        ok = ~np.isnan(self.values[:, j])
        return tuple(t for t, k in zip(self.times, ok, strict=True) if k), self.values[ok, j]


def parse_time(text: str) -> dt.datetime:
    """ISO 8601 date or date-time; UTC when it carries no offset. Raises ValueError."""
    s = text.strip()
    if not s:
        raise ValueError("empty time")
    t = dt.datetime.fromisoformat(s)
    if t.tzinfo is None:
        return t.replace(tzinfo=dt.UTC)
    return t.astimezone(dt.UTC)


def parse_header(path: Path, header: list[str]) -> list[tuple[Column, _Conv]]:
    """Columns of a header row (after ``time``) with their unit conversions."""
    if not header or header[0].strip().lower().split("[")[0].strip() != "time":
        raise UserError(
            f"{path}:1: the first column must be 'time' (ISO 8601), got "
            f"{(header[0] if header else '')!r}; expected e.g. 'time,temperature [°C]'"
        )
    cols = []
    seen = set()
    for cell in header[1:]:
        m = _HEADER.match(cell)
        if m is None or not m.group("name").strip():
            raise UserError(f"{path}:1: header cell {cell!r} is not 'quantity [unit]'")
        quantity = re.sub(r"\s+", "_", m.group("name").strip().lower())
        unit = (m.group("unit") or "").strip()
        if quantity in seen:
            raise UserError(f"{path}:1: column {quantity!r} appears twice")
        seen.add(quantity)
        conv: _Conv = lambda v: v  # noqa: E731
        if quantity in UNITS:
            canonical, table = UNITS[quantity]
            if not unit:
                raise UserError(
                    f"{path}:1: column {cell!r} has no unit; write e.g. '{quantity} [{canonical}]'"
                )
            key = unit.lower().replace("º", "°")
            if key not in table:
                raise UserError(
                    f"{path}:1: column {cell!r}: unknown unit {unit!r} for {quantity} "
                    f"(known: {', '.join(sorted(table))})"
                )
            conv, unit = table[key], canonical
        cols.append((Column(quantity=quantity, unit=unit, header=cell.strip()), conv))
    if not cols:
        raise UserError(f"{path}:1: no quantity columns after 'time'")
    return cols


def read_sensor_csv(path: Path, *, sensor_id: str = "", strict: bool = True) -> SensorData:
    """Parse one sensor file.

    Args:
        path: the CSV file.
        sensor_id: for messages and the result.
        strict: raise on the first malformed row (wrong column count, bad time,
            non-numeric value), naming file and line; when False, skip bad rows and
            list them in `SensorData.skipped`.

    Raises:
        UserError: missing or unreadable file, bad header, or (strict) a bad row.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise UserError(f"{path}: sensor {sensor_id or '?'}: CSV file not found") from None
    except UnicodeDecodeError as e:
        raise UserError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    if header is None:
        raise UserError(f"{path}: empty file (expected a header like 'time,temperature [°C]')")
    cols = parse_header(path, header)
    n = len(cols) + 1
    times: list[dt.datetime] = []
    rows: list[list[float]] = []
    skipped: list[str] = []

    def bad(line: int, why: str) -> None:
        msg = f"{path}:{line}: {why}"
        if strict:
            raise UserError(msg + " (fix the row, or pass --skip-bad-rows to ignore it)")
        skipped.append(msg)

    for line, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if len(row) != n:
            bad(
                line,
                f"expected {n} columns ({', '.join(['time'] + [c.header for c, _ in cols])}), got {len(row)}",
            )
            continue
        try:
            t = parse_time(row[0])
        except ValueError:
            bad(line, f"{row[0]!r} is not an ISO 8601 time (e.g. 2026-03-01T14:00:00Z)")
            continue
        vals = []
        for (col, conv), cell in zip(cols, row[1:], strict=True):
            cell = cell.strip()
            if not cell or cell.lower() in ("nan", "na", "null"):
                vals.append(np.nan)
                continue
            try:
                v = float(cell)
            except ValueError:
                bad(line, f"column {col.header!r}: {cell!r} is not a number")
                break
            vals.append(float(conv(v)))
        else:
            times.append(t)
            rows.append(vals)
    order = sorted(range(len(times)), key=times.__getitem__)
    values = np.asarray([rows[i] for i in order], dtype=float).reshape(len(order), len(cols))
    sorted_times = [times[i] for i in order]
    dups = sum(1 for a, b in zip(sorted_times, sorted_times[1:], strict=False) if a == b)
    if dups:
        logger.warning(
            "%s: %d duplicate time stamps (the last reading wins in the store)", path, dups
        )
    return SensorData(
        sensor_id=sensor_id,
        path=path,
        columns=tuple(c for c, _ in cols),
        times=tuple(sorted_times),
        values=values,
        skipped=tuple(skipped),
    )


def write_sensor_csv(
    path: Path,
    times: Sequence[dt.datetime],
    columns: Sequence[tuple[str, str, str]],
    values: np.ndarray,
) -> None:
    """Write a sensor file in the format `read_sensor_csv` reads (atomically).

    Args:
        times: the rows' times (naive ones are UTC).
        columns: (quantity, unit, format spec of the values, e.g. ".3f") per column.
        values: (len(times), len(columns)) readings; NaN is written as an empty cell.
    """
    from fortezza.io import atomic_write_text

    values = np.asarray(values, dtype=float).reshape(len(times), len(columns))
    rows = [",".join(["time"] + [f"{q} [{u}]" for q, u, _ in columns])]
    for t, row in zip(times, values, strict=True):
        stamp = (t if t.tzinfo is None else t.astimezone(dt.UTC)).strftime("%Y-%m-%dT%H:%M:%SZ")
        cells = [
            "" if v != v else format(v, fmt) for v, (_, _, fmt) in zip(row, columns, strict=True)
        ]
        rows.append(",".join([stamp, *cells]))
    atomic_write_text(path, "\n".join(rows) + "\n")


def check_kind(sensor: Sensor, data: SensorData) -> list[str]:
    """Warnings when a file lacks what its sensor kind should log."""
    have = {c.quantity for c in data.columns}
    missing = [q for q in EXPECTED.get(sensor.kind, ()) if q not in have]
    if missing:
        return [
            f"{data.path}: sensor {sensor.id} ({sensor.kind}) has no column {', '.join(missing)}"
        ]
    return []


def daily_mean(times: tuple[dt.datetime, ...], values: np.ndarray) -> dict[dt.date, float]:
    """Mean value per UTC calendar day."""
    acc: dict[dt.date, list[float]] = {}
    for t, v in zip(times, values, strict=True):
        if v == v:
            acc.setdefault(t.date(), []).append(float(v))
    return {d: float(np.mean(v)) for d, v in acc.items()}
