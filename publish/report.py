"""The inspection report (``fortezza report SITE --out report.html|report.pdf``).

One self-contained HTML page an engineer can hand in: the site (name, description,
epochs), a picture of the model with the cracks, pairs and sensors in the colour of
their status (`report_picture`), per crack its series and those of its pairs and
sensors (plotly, its script inlined: nothing is fetched when the page is opened) with
the measurement's ±1σ band, the seasonal baseline's alert band and the alerts
marked, a table of the latest values with σ and units, the open alerts with their
reasons, and how each figure was measured (method, cameras, where its σ comes from).
The PDF is that page printed by headless Chromium (``--print-to-pdf``).

``--epoch E`` makes the report as of the end of epoch E's day: later values and
verdicts are left out. Nothing of site.toml's ``[notify]`` section (targets, the
names of the variables holding secrets) and no secret is written; the store's URL
is shown without its password.
"""

from __future__ import annotations

import base64
import dataclasses
import datetime as dt
import html
import logging
import tempfile
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from plotly.offline import get_plotlyjs

from fortezza.config import SiteConfig
from fortezza.errors import UserError
from fortezza.io import atomic_write_text
from fortezza.site import SiteFolder
from overlays.charts import chart_html
from overlays.cracks.io import load_all as load_closeups
from overlays.markers.io import load_all as load_maps
from overlays.monitoring.alerts import Alert
from overlays.monitoring.store import MeasuredValue, Store, open_store
from publish.pdf import find_chromium, print_pdf
from publish.report_parts import data_attrs, fmt, how_measured, series_chart, status_cell, table
from publish.report_picture import Picture, model_picture
from viewer.data import epoch_end

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class LatestValue(MeasuredValue):
    """A row of the latest-values table."""

    status: str | None
    """The verdict on it, where the quantity is judged."""


@dataclass(frozen=True, kw_only=True)
class ReportResult:
    """What `write_report` wrote."""

    out: Path
    epoch: str | None
    """The epoch the report is as of (None: everything in the store)."""
    latest: tuple[LatestValue, ...]
    open_alerts: tuple[Alert, ...]
    """The latest verdict of every series in alert at the report's date."""
    n_charts: int
    picture: Picture | None
    """None when the site has no model yet (the report says so)."""
    pdf_pages: int | None = None


def _cutoff(store: Store, epoch: str | None) -> dt.datetime | None:
    if epoch is None:
        return None
    known = store.epochs()
    if epoch not in known:
        raise UserError(
            f"--epoch {epoch}: not an epoch of the store (epochs: {', '.join(known) or 'none'})"
        )
    return epoch_end(epoch)


def _until(items: list[Alert], cutoff: dt.datetime | None) -> list[Alert]:
    return [a for a in items if cutoff is None or a.time <= cutoff]


def _latest_values(
    store: Store, cutoff: dt.datetime | None, verdicts: dict[tuple[str, str, str], Alert]
) -> list[LatestValue]:
    out = []
    for s in store.subjects():
        if s.kind == "marker":  # centres: in the series export
            continue
        for q, unit in store.quantities(s.kind, s.id).items():
            pts = store.series(s.kind, s.id, q, until=cutoff)
            if not pts:
                continue
            p = pts[-1]
            v = verdicts.get((s.kind, s.id, q))
            out.append(
                LatestValue(
                    kind=s.kind, subject_id=s.id, quantity=q, unit=unit, time=p.time,
                    value=p.value, sigma=p.sigma, status=None if v is None else v.status,
                )
            )  # fmt: skip
    return out


_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 62em; color: #222; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: left; vertical-align: top; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.st { font-weight: 600; } .st-normal { color: rgb(46,160,67); }
.st-watch { color: rgb(200,130,0); } .st-alert { color: rgb(215,40,40); }
.note { color: #666; } img.model { max-width: 100%; border: 1px solid #ddd; }
section.series { break-inside: avoid; }
@media print { body { margin: 0; max-width: none; } h2 { break-after: avoid; } }
"""


def _page(
    site: SiteFolder, cfg: SiteConfig, store: Store, epoch: str | None
) -> tuple[str, ReportResult]:
    cutoff = _cutoff(store, epoch)
    if not store.counts()["measurements"]:
        raise UserError(
            f"{site.root}: no measurements in the monitoring store yet: nothing to report "
            "(run `fortezza markers`/`fortezza cracks`, or add sensor CSVs, then "
            "`fortezza monitor`)"
        )
    assessed = _until(store.assessments(), cutoff)
    by_series: dict[tuple[str, str, str], list[Alert]] = defaultdict(list)
    for a in assessed:
        by_series[(a.kind, a.subject_id, a.quantity)].append(a)
    current = {k: v[-1] for k, v in by_series.items()}
    open_alerts = sorted(
        (a for a in current.values() if a.status == "alert"),
        key=lambda a: (a.kind, a.subject_id, a.quantity),
    )
    latest = _latest_values(store, cutoff, current)
    status_of: dict[tuple[str, str], str] = {}
    for (kind, sid, _q), a in current.items():
        prev = status_of.get((kind, sid), "normal")
        status_of[(kind, sid)] = max(prev, a.status, key=["normal", "watch", "alert"].index)
    for c in cfg.cracks:  # a crack is as bad as its pairs and sensors
        members = [("crack", c.id)] + [("pair", p.id) for p in cfg.pairs if p.crack == c.id]
        members += [("sensor", s.id) for s in cfg.sensors if s.crack == c.id]
        st = [status_of.get(m, "normal") for m in members]
        status_of[("crack", c.id)] = max(st, key=["normal", "watch", "alert"].index)

    maps = [m for m in load_maps(site) if cutoff is None or m.epoch <= (epoch or "")]
    closeups = [r for r in load_closeups(site) if cutoff is None or r.epoch <= (epoch or "")]
    ok_maps = [m for m in maps if m.status == "ok"]
    try:
        picture: Picture | None = model_picture(
            site, cfg, markers=ok_maps[-1] if ok_maps else None, statuses=status_of
        )
    except UserError as e:
        logger.warning("report: no picture of the model: %s", e)
        picture = None
    epochs = [e for e in store.epochs() if epoch is None or e <= epoch]

    # --- the page -------------------------------------------------------------------
    esc = html.escape
    out = [
        f"<h1>{esc(cfg.site.name)}</h1>",
        f'<p class="note">Inspection report as of {esc(epoch or (epochs[-1] if epochs else "—"))}'
        f" · written {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC by Fortezza"
        f" · store {esc(store.url)}</p>",
        f'<p id="description">{esc(cfg.site.description)}</p>',
        '<table id="site"><tbody>'
        f"<tr><th>reference epoch</th><td>{esc(cfg.site.reference_epoch or (epochs[0] if epochs else '—'))}</td></tr>"
        f"<tr><th>epochs</th><td>{esc(', '.join(epochs) or '—')}</td></tr>"
        f"<tr><th>first / last value</th><td>{esc(_span(latest, store, cutoff))}</td></tr>"
        f"<tr><th>cracks · pairs · sensors</th><td>{len(cfg.cracks)} · {len(cfg.pairs)} · {len(cfg.sensors)}</td></tr>"
        "</tbody></table>",
        "<h2>The model</h2>",
    ]  # fmt: skip
    if picture is None:
        out.append('<p class="note">No model yet (`fortezza reconstruct`): no picture.</p>')
    else:
        b64 = base64.b64encode(picture.png).decode("ascii")
        out.append(
            f'<img class="model" id="model" alt="the model with the cracks" '
            f'src="data:image/png;base64,{b64}">'
            '<p class="note">Rendered from the model (model/mesh.glb) as the viewer first '
            "shows it; cracks (site.toml polylines), marker pairs (between their markers in "
            "the latest marker map) and sensors in the colour of their status: "
            + " · ".join(f'<span class="st st-{s}">{s}</span>' for s in ("normal", "watch", "alert"))
            + "</p>"
        )  # fmt: skip

    out.append(f"<h2>Open alerts ({len(open_alerts)})</h2>")
    if open_alerts:
        out.append(
            table(
                ["subject", "quantity", "since", "latest value", "criterion", "why"],
                [
                    [
                        f"{esc(a.kind)} {esc(a.subject_id)}",
                        esc(a.quantity),
                        esc(
                            _since(by_series[(a.kind, a.subject_id, a.quantity)]).date().isoformat()
                        ),
                        f'<span class="num">{fmt(a.value)}</span>',
                        esc(a.method),
                        esc(a.message),
                    ]
                    for a in open_alerts
                ],
                table_id="alerts",
                attrs=[
                    data_attrs(a.kind, a.subject_id, a.quantity, value=repr(a.value))
                    for a in open_alerts
                ],
            )  # fmt: skip
        )
    else:
        out.append('<p id="no-alerts">No series is in alert.</p>')

    out.append("<h2>Latest values</h2>")
    out.append(
        table(
            ["subject", "quantity", "time (UTC)", "value", "σ (1σ)", "unit", "status"],
            [
                [
                    f"{esc(v.kind)} {esc(v.subject_id)}",
                    esc(v.quantity),
                    esc(v.time.strftime("%Y-%m-%d %H:%M")),
                    f'<span class="num">{fmt(v.value, v.sigma)}</span>',
                    "—" if v.sigma is None else f"{v.sigma:.2g}",
                    esc(v.unit),
                    status_cell(v.status),
                ]
                for v in latest
            ],
            table_id="latest",
            attrs=[
                data_attrs(
                    v.kind,
                    v.subject_id,
                    v.quantity,
                    value=repr(v.value),
                    sigma=None if v.sigma is None else repr(v.sigma),
                    unit=v.unit,
                )
                for v in latest
            ],
        )  # fmt: skip
    )

    out.append("<h2>Series</h2>")
    n_charts = 0
    groups: list[tuple[str, list[tuple[str, str]]]] = []
    for c in cfg.cracks:
        members = [("crack", c.id)] + [("pair", p.id) for p in cfg.pairs if p.crack == c.id]
        members += [("sensor", s.id) for s in cfg.sensors if s.crack == c.id]
        groups.append((f"crack {c.id}" + (f" — {c.name}" if c.name else ""), members))
    seen = {m for _, ms in groups for m in ms}
    rest = [("pair", p.id) for p in cfg.pairs] + [("sensor", s.id) for s in cfg.sensors]
    groups.append(("other pairs and sensors", [m for m in rest if m not in seen]))
    for title, members in groups:
        keys = [k for m in members for k in sorted(by_series) if k[:2] == m]
        if not keys:
            continue
        status = status_of.get(members[0], "normal") if members[0][0] == "crack" else None
        out.append(f"<h3>{esc(title)} {status_cell(status) if status else ''}</h3>")
        for kind, sid, q in keys:
            fig = series_chart(store, cfg, kind, sid, q, by_series[(kind, sid, q)])
            div = f"chart-{kind}-{sid}-{q}".replace(" ", "_")
            out.append(
                f'<section class="series" {data_attrs(kind, sid, q)}>'
                f"{chart_html(fig, div_id=div)}</section>"
            )
            n_charts += 1
    out.append(how_measured(cfg, maps, closeups, store))

    page = (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f"<title>{esc(cfg.site.name)}: inspection report</title>"
        f"<style>{_CSS}</style><script>{get_plotlyjs()}</script></head><body>"
        + "\n".join(out)
        + "</body></html>"
    )
    result = ReportResult(
        out=Path(),
        epoch=epoch,
        latest=tuple(latest),
        open_alerts=tuple(open_alerts),
        n_charts=n_charts,
        picture=picture,
    )
    return page, result


def _since(verdicts: list[Alert]) -> dt.datetime:
    """When the series' current alert episode started (its last alert onset)."""
    onsets = [a.time for a in verdicts if a.onset and a.status == "alert"]
    return onsets[-1] if onsets else verdicts[-1].time


def _span(latest: list[LatestValue], store: Store, cutoff: dt.datetime | None) -> str:
    if not latest:
        return "—"
    last = max(v.time for v in latest)
    first = min(
        pts[0].time
        for v in latest
        if (pts := store.series(v.kind, v.subject_id, v.quantity, until=cutoff))  # type: ignore[arg-type]
    )
    return f"{first:%Y-%m-%d} / {last:%Y-%m-%d}"


def write_report(
    site: SiteFolder,
    out: Path,
    *,
    epoch: str | None = None,
    store_url: str | None = None,
) -> ReportResult:
    """Write the inspection report of `site` to `out` (.html or .pdf), atomically.

    Args:
        epoch: report as of this epoch (values and verdicts up to the end of its day);
            None: everything in the store.
        store_url: the monitoring store (default as for `fortezza monitor`).

    Raises:
        UserError: no store, no measurement, an unknown epoch, a PDF without Chromium.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".html", ".htm", ".pdf"):
        raise UserError(f"{out}: the report is written as .html or .pdf")
    chromium = find_chromium() if suffix == ".pdf" else None  # before the work
    cfg = site.load_config()
    with open_store(store_url or site, site_key=cfg.site.name, create=False) as store:
        page, result = _page(site, cfg, store, epoch)
    pages = None
    if suffix == ".pdf":
        with tempfile.TemporaryDirectory(prefix="fortezza-report-") as tmp:
            src = Path(tmp) / "report.html"
            src.write_text(page, encoding="utf-8")
            pages = print_pdf(src, out, chromium=chromium)
    else:
        atomic_write_text(out, page)
    logger.info("inspection report written to %s", out)
    return dataclasses.replace(result, out=out, pdf_pages=pages)
