"""Words and charts for one crack, pair or sensor: the engineer's details, the
public's plain-language sentences, and the plotly histories (shared by the live
panel and the static export)."""

from __future__ import annotations

import datetime as dt
from typing import Any

import numpy as np
import plotly.graph_objects as go

from fortezza.site import epoch_time
from overlays.charts import Limit, Trace, history_chart
from overlays.scene.cracks import crack_label
from overlays.scene.sensors import sensor_label
from viewer.data import SiteData, epoch_end
from viewer.i18n import DEFAULT, tr, tr_name, translated


def crack_opening_mm(data: SiteData, crack_id: str, epoch: str | None) -> float | None:
    """Largest change of opening among the crack's pairs at `epoch`."""
    vals = [
        s.opening_mm
        for p in data.crack_pairs(crack_id)
        if (s := data.pair_state(p, epoch)) is not None and s.opening_mm is not None
    ]
    return max(vals, key=abs) if vals else None


def crack_width_mm(data: SiteData, crack_id: str, epoch: str | None) -> float | None:
    w = data.width_state(crack_id, epoch)
    return None if w is None else w.max_width_mm


def crack_text_label(data: SiteData, crack_id: str, epoch: str | None) -> str:
    return crack_label(
        crack_id,
        opening_mm=crack_opening_mm(data, crack_id, epoch),
        width_mm=crack_width_mm(data, crack_id, epoch),
        status=data.crack_status(crack_id, epoch),
    )


def _public_name(data: SiteData, crack_id: str, lang: str) -> str:
    crack = next(c for c in translated(data.cfg, lang).cracks if c.id == crack_id)
    return crack.name or tr(lang, "crack", id=crack_id)


def public_crack_label(data: SiteData, crack_id: str, lang: str = DEFAULT) -> str:
    """ "Main crack · opened 1.2 mm · beyond its limit" (for the public mode, in `lang`)."""
    parts = [_public_name(data, crack_id, lang)]
    opening = crack_opening_mm(data, crack_id, None)
    if opening is not None:
        parts.append(tr(lang, "opened" if opening >= 0 else "closed", mm=f"{abs(opening):.1f}"))
    width = crack_width_mm(data, crack_id, None)
    if width is not None:
        parts.append(tr(lang, "wide", mm=f"{width:.2f}"))
    parts.append(tr(lang, f"status.{data.crack_status(crack_id, None)}"))
    return " · ".join(parts)


def sensor_text_label(data: SiteData, sensor_id: str, epoch: str | None) -> str:
    series = data.sensors.get(sensor_id, [])
    when = epoch_end(epoch) if epoch else dt.datetime.max.replace(tzinfo=dt.UTC)
    readings, latest_t = [], None
    for s in series:
        hit = s.at(when)
        if hit is not None:
            readings.append((s.name, hit[1], s.unit))
            latest_t = hit[0] if latest_t is None else max(latest_t, hit[0])
    return sensor_label(sensor_id, readings, latest_t)


def plain_crack_text(data: SiteData, crack_id: str, lang: str = DEFAULT) -> str:
    """One or two sentences for the public, in `lang`."""
    status = data.crack_status(crack_id, None)
    parts = [
        tr(
            lang,
            "crack.is",
            name=_public_name(data, crack_id, lang),
            status=tr(lang, f"plain.{status}"),
        )
    ]
    opening = crack_opening_mm(data, crack_id, None)
    if opening is not None and data.epochs:
        key = "crack.since.opened" if opening >= 0 else "crack.since.closed"
        parts.append(tr(lang, key, epoch=data.epochs[0], mm=f"{abs(opening):.1f}"))
    width = crack_width_mm(data, crack_id, None)
    if width is not None:
        limit = f"{data.width_limit_mm(crack_id):.2f}"
        parts.append(tr(lang, "crack.width", mm=f"{width:.2f}", limit=limit))
    return " ".join(parts)


def plain_sensor_text(data: SiteData, sensor_id: str, lang: str = DEFAULT) -> str:
    sensor = next(s for s in data.cfg.sensors if s.id == sensor_id)
    latest = sensor_text_label(data, sensor_id, None)
    return tr(
        lang, "sensor.text", id=sensor_id, what=tr(lang, f"sensor.{sensor.kind}"), latest=latest
    )


def public_change_text(data: SiteData, change: Any, lang: str = DEFAULT) -> str | None:
    """One line of a live notification for the public, in `lang` (a `viewer.live.Change`:
    a new epoch, a crack or a sensor; None for what the public page does not show)."""
    if change.kind == "epoch":
        return tr(lang, "notify.epoch.text", epoch=change.id)
    if change.kind == "crack":
        return public_crack_label(data, change.id, lang)
    if change.kind == "sensor":
        n = change.new_readings
        parts = [tr(lang, "sensor", id=change.id)]
        if n > 0:
            parts.append(tr(lang, "notify.reading") if n == 1 else tr(lang, "notify.readings", n=n))
        return " · ".join([*parts, sensor_text_label(data, change.id, None)])
    return None


# --- engineer details -------------------------------------------------------------------


def _fmt(v: float | None, unit: str, digits: int = 2) -> str:
    return "n.a." if v is None else f"{v:.{digits}f} {unit}"


def pair_details(data: SiteData, pair_id: str, epoch: str | None) -> str:
    pair = next(p for p in data.cfg.pairs if p.id == pair_id)
    s = data.pair_state(pair_id, epoch)
    head = (
        f"**Pair {pair_id}** — markers {pair.markers[0]} (reference) → {pair.markers[1]} "
        f"(moving), across crack {pair.crack}. Status: **{data.pair_status(pair_id, epoch)}**."
    )
    if s is None:
        return head + "\n\nNo marker measurement yet."
    sig = s.displacement_sigma_mm or (None, None, None)
    rot = s.rotation_deg or (None, None, None)
    rs = s.rotation_sigma_deg or (None, None, None)
    rows = [
        ("distance", s.distance_mm, s.distance_sigma_mm, "mm"),
        ("opening Δ", s.opening_mm, sig[0], "mm"),
        ("sliding Δ", s.sliding_mm, sig[1], "mm"),
        ("out of plane Δ", s.out_of_plane_mm, sig[2], "mm"),
        ("rotation x", rot[0], rs[0], "°"),
        ("rotation y", rot[1], rs[1], "°"),
        ("rotation z", rot[2], rs[2], "°"),
    ]
    table = "\n".join(
        f"| {n} | {_fmt(v, u, 3)} | {_fmt(e, u, 3)} |" for n, v, e, u in rows if v is not None
    )
    return f"{head}\n\nEpoch {s.epoch}:\n\n| quantity | value | σ |\n|---|---|---|\n{table}"


def crack_details(data: SiteData, crack_id: str, epoch: str | None) -> str:
    crack = next(c for c in data.cfg.cracks if c.id == crack_id)
    lines = [
        f"**Crack {crack_id}**{' — ' + crack.name if crack.name else ''} ({crack.kind}). "
        f"Status: **{data.crack_status(crack_id, epoch)}**.",
    ]
    for p in data.crack_pairs(crack_id):
        lines.append(f"- pair {p}: {data.pair_status(p, epoch)}")
    w = data.width_state(crack_id, epoch)
    if w is not None:
        sigma = f" ± {w.sigma_mm:.3f}" if w.sigma_mm is not None else ""
        lines.append(
            f"- width {w.max_width_mm:.3f}{sigma} mm (max, {w.epoch}); limit "
            f"{data.width_limit_mm(crack_id):.2f} mm"
        )
    return "\n".join(lines)


def sensor_details(data: SiteData, sensor_id: str, epoch: str | None) -> str:
    sensor = next(s for s in data.cfg.sensors if s.id == sensor_id)
    n = len(data.sensors[sensor_id][0].times) if data.sensors.get(sensor_id) else 0
    return (
        f"**Sensor {sensor_id}** ({sensor.kind.replace('_', ' ')}), "
        f"{n} readings. Status: **{data.sensor_status(sensor_id, epoch)}**.\n\n"
        f"Latest: {sensor_text_label(data, sensor_id, epoch)}"
    )


# --- charts -----------------------------------------------------------------------------


def _arr(vals: list[float | None]) -> np.ndarray:
    return np.asarray([np.nan if v is None else v for v in vals], dtype=float)


def pair_charts(
    data: SiteData, pair_id: str, epoch: str | None, lang: str = DEFAULT
) -> list[go.Figure]:
    """The pair's distance, displacement and rotation histories (titles, traces and
    limits in `lang`)."""
    rows = data.pairs.get(pair_id, [])
    if not rows:
        return []
    t = [epoch_time(r.epoch) for r in rows]
    hl = epoch_time(epoch) if epoch else None
    th = data.thresholds
    sig = [r.displacement_sigma_mm or (None, None, None) for r in rows]
    rot = [r.rotation_deg or (None, None, None) for r in rows]
    rsig = [r.rotation_sigma_deg or (None, None, None) for r in rows]
    return [
        history_chart(
            tr(lang, "chart.distance", id=pair_id),
            [
                Trace(
                    name=tr(lang, "trace.distance"),
                    times=t,
                    values=_arr([r.distance_mm for r in rows]),
                    sigmas=_arr([r.distance_sigma_mm for r in rows]),
                )
            ],
            y_title="mm",
            highlight=hl,
        ),
        history_chart(
            tr(lang, "chart.displacement", id=pair_id),
            [
                Trace(
                    name=tr(lang, f"trace.{n}"),
                    times=t,
                    values=_arr([getattr(r, f) for r in rows]),
                    sigmas=_arr([s[k] for s in sig]),
                )
                for k, (n, f) in enumerate(
                    [
                        ("opening", "opening_mm"),
                        ("sliding", "sliding_mm"),
                        ("out_of_plane", "out_of_plane_mm"),
                    ]
                )
            ],
            y_title="mm",
            limits=[
                Limit(value=th.opening_watch_mm, label=tr(lang, "limit.watch"), status="watch"),
                Limit(value=th.opening_alert_mm, label=tr(lang, "limit.alert"), status="alert"),
            ],
            highlight=hl,
        ),
        history_chart(
            tr(lang, "chart.rotation", id=pair_id),
            [
                Trace(
                    name=f"r{ax}",
                    times=t,
                    values=_arr([r[k] for r in rot]),
                    sigmas=_arr([s[k] for s in rsig]),
                )
                for k, ax in enumerate("xyz")
            ],
            y_title=tr(lang, "unit.degrees"),
            limits=[
                Limit(value=th.rotation_alert_deg, label=tr(lang, "limit.alert"), status="alert")
            ],
            highlight=hl,
        ),
    ]


def width_chart(
    data: SiteData, crack_id: str, epoch: str | None, lang: str = DEFAULT
) -> go.Figure | None:
    rows = [w for w in data.widths.get(crack_id, []) if w.max_width_mm is not None]
    if not rows:
        return None
    limit = data.width_limit_mm(crack_id)
    return history_chart(
        tr(lang, "chart.width", id=crack_id),
        [
            Trace(
                name=tr(lang, "trace.max_width"),
                times=[epoch_time(w.epoch) for w in rows],
                values=_arr([w.max_width_mm for w in rows]),
                sigmas=_arr([w.sigma_mm for w in rows]),
            ),
            Trace(
                name=tr(lang, "trace.mean_width"),
                times=[epoch_time(w.epoch) for w in rows],
                values=_arr([w.mean_width_mm for w in rows]),
            ),
        ],
        y_title="mm",
        limits=[Limit(value=limit, label=tr(lang, "limit.limit"), status="alert")],
        highlight=epoch_time(epoch) if epoch else None,
    )


def crack_charts(
    data: SiteData, crack_id: str, epoch: str | None, lang: str = DEFAULT
) -> list[go.Figure]:
    figs: list[go.Figure] = []
    for p in data.crack_pairs(crack_id):
        figs += pair_charts(data, p, epoch, lang)[1:2]  # the opening chart; the pair has the rest
    w = width_chart(data, crack_id, epoch, lang)
    if w is not None:
        figs.append(w)
    return figs


def sensor_charts(
    data: SiteData, sensor_id: str, epoch: str | None, lang: str = DEFAULT
) -> list[go.Figure]:
    hl = epoch_time(epoch) if epoch else None
    figs = []
    for s in data.sensors.get(sensor_id, []):
        name = tr_name(lang, f"series.{s.name}", s.name)
        figs.append(
            history_chart(
                tr(lang, "chart.sensor", id=sensor_id, name=name),
                [Trace(name=name, times=s.times, values=s.values, sigmas=s.sigmas)],
                y_title=s.unit or name,
                highlight=hl,
            )
        )
    return figs
