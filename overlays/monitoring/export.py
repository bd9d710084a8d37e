"""Every measured series of a site as a table: CSV or Excel (``fortezza series``).

One row per measurement: subject kind and id, quantity, unit, time (ISO 8601 UTC),
value, standard uncertainty (1 σ, same unit; empty when unknown), where it came
from (source, epoch) and, where the value was judged, its verdict (status, the
criterion that decided it, why). The Excel workbook has the same table on the
sheet "measurements" and the alert events on "alerts". Written atomically.
"""

from __future__ import annotations

import csv
import io
import logging
from pathlib import Path
from typing import Any

from fortezza.errors import UserError
from fortezza.io import atomic_write_bytes, atomic_write_text
from overlays.monitoring.store import Store

logger = logging.getLogger(__name__)

COLUMNS = (
    "kind", "subject", "quantity", "unit", "time_utc", "value", "sigma", "source", "epoch",
    "status", "criterion", "why",
)  # fmt: skip
ALERT_COLUMNS = ("time_utc", "kind", "subject", "quantity", "value", "status", "criterion", "why")


def rows(store: Store) -> list[list[Any]]:
    """The measurements table (`COLUMNS`), ordered by subject, quantity and time."""
    verdicts = {(a.kind, a.subject_id, a.quantity, a.time): a for a in store.assessments()}
    out = []
    for m in store.measurements():
        a = verdicts.get((m.kind, m.subject_id, m.quantity, m.time))
        out.append(
            [
                m.kind, m.subject_id, m.quantity, m.unit, m.time.isoformat(), m.value, m.sigma,
                m.source, m.epoch,
                None if a is None else a.status, None if a is None else a.method,
                None if a is None else a.message,
            ]
        )  # fmt: skip
    return out


def export_series(store: Store, out: Path) -> int:
    """Write every measurement to `out` (.csv or .xlsx); returns the number of rows."""
    suffix = out.suffix.lower()
    if suffix not in (".csv", ".xlsx"):
        raise UserError(f"{out}: the series export is written as .csv or .xlsx")
    table = rows(store)
    if not table:
        raise UserError(
            "no measurements in the store yet: run `fortezza monitor SITE` first "
            "(after `fortezza markers`/`fortezza cracks`, or with sensor CSVs)"
        )
    if suffix == ".csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(COLUMNS)
        w.writerows(["" if v is None else v for v in r] for r in table)
        atomic_write_text(out, buf.getvalue())
        return len(table)
    from openpyxl import Workbook

    wb = Workbook()
    ws = wb.active
    ws.title = "measurements"
    ws.append(COLUMNS)
    for r in table:
        ws.append(r)
    ws.freeze_panes = "A2"
    al = wb.create_sheet("alerts")
    al.append(ALERT_COLUMNS)
    for a in store.alerts():
        al.append([a.time.isoformat(), a.kind, a.subject_id, a.quantity, a.value, a.status,
                   a.method, a.message])  # fmt: skip
    buf2 = io.BytesIO()
    wb.save(buf2)
    atomic_write_bytes(out, buf2.getvalue())
    return len(table)
