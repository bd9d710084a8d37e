"""Pieces of the inspection report's page (`publish.report`): its tables, the chart of
one judged series, and the section on how each figure was measured."""

from __future__ import annotations

import html
import math

import numpy as np
import plotly.graph_objects as go

from fortezza.config import SiteConfig
from overlays.charts import STATUS_RGB, Limit, Trace, history_chart
from overlays.cracks.io import CrackMeasurement
from overlays.markers.io import EpochMarkers
from overlays.monitoring.alerts import Alert
from overlays.monitoring.store import Store
from overlays.monitoring.verdicts import limits_for

#: What each quantity is, in the tables.
QUANTITY_TEXT = {
    "opening_mm": "opening (change since the reference epoch)",
    "delta_distance_mm": "change of distance since the reference epoch",
    "sliding_mm": "sliding (change since the reference epoch)",
    "out_of_plane_mm": "out-of-plane (change since the reference epoch)",
    "distance_mm": "distance between the markers",
    "rotation_deg": "relative rotation (norm)",
    "max_width_mm": "largest width",
    "mean_width_mm": "mean width",
}


def fmt(v: float | None, sigma: float | None = None) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    digits = 4 if sigma is None or not sigma else max(2, 2 - math.floor(math.log10(abs(sigma))))
    digits = min(digits, 6)
    return f"{v:+.{digits}f}" if sigma else f"{v:+.4g}"


def series_chart(
    store: Store,
    cfg: SiteConfig,
    kind: str,
    subject_id: str,
    quantity: str,
    verdicts: list[Alert],
) -> go.Figure:
    """The judged values (daily means for a sensor) with ±1σ, the seasonal baseline's
    alert band (expected ± seasonal_sigma·σ), the site's limits and the values on
    watch or in alert marked."""
    th = cfg.thresholds
    unit = store.quantities(kind, subject_id).get(quantity, "")  # type: ignore[arg-type]
    measured = {p.time: p.sigma for p in store.series(kind, subject_id, quantity)}  # type: ignore[arg-type]
    times = [a.time for a in verdicts]
    sig = np.array([np.nan if (s := measured.get(t)) is None else s for t in times], dtype=float)
    traces = [
        Trace(
            name=f"{quantity}" + (" (daily mean)" if kind == "sensor" else ""),
            times=times,
            values=np.array([a.value for a in verdicts], dtype=float),
            sigmas=sig if np.isfinite(sig).any() else None,
        )
    ]
    seasonal = [a.expected is not None and a.sigma is not None for a in verdicts]
    if any(seasonal):
        k = th.seasonal_sigma
        traces.append(
            Trace(
                name=f"seasonal baseline (alert beyond ±{k:g}σ)",
                times=times,
                values=np.array([np.nan if a.expected is None else a.expected for a in verdicts]),
                sigmas=np.array([np.nan if a.sigma is None else k * a.sigma for a in verdicts]),
            )
        )
    width = next((c.width_limit_mm for c in cfg.cracks if c.id == subject_id), None)
    lim = limits_for(kind, quantity, th, width_limit_mm=width if kind == "crack" else None)
    limits = []
    if lim is not None:
        base = verdicts[0].value if lim.relative and verdicts else 0.0
        limits = [
            Limit(value=base + v, label=f"{status} {v:g} {unit}", status=status)
            for status, v in (("watch", lim.watch), ("alert", lim.alert))
            if v is not None
        ]
    fig = history_chart(
        f"{kind} {subject_id}: {QUANTITY_TEXT.get(quantity, quantity)}",
        traces,
        y_title=unit,
        limits=limits,
    )
    for status, symbol in (("watch", "circle-open"), ("alert", "x")):
        pick = [a for a in verdicts if a.status == status]
        if pick:
            fig.add_trace(
                go.Scatter(
                    x=[a.time for a in pick],
                    y=[a.value for a in pick],
                    mode="markers",
                    name=f"{status} ({len(pick)})",
                    marker={
                        "symbol": symbol,
                        "size": 11,
                        "color": f"rgb{STATUS_RGB[status]}",
                        "line": {"width": 2},
                    },
                    text=[a.message for a in pick],
                    hovertemplate="%{x}<br>%{y}<br>%{text}<extra></extra>",
                )  # fmt: skip
            )
    return fig


def table(head: list[str], rows: list[list[str]], *, table_id: str, attrs: list[str]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    body = "".join(
        f"<tr {a}>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>"
        for r, a in zip(rows, attrs, strict=True)
    )
    return f'<table id="{table_id}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def data_attrs(kind: str, subject_id: str, quantity: str, **more: object) -> str:
    pairs = {"kind": kind, "subject": subject_id, "quantity": quantity, **more}
    return " ".join(
        f'data-{k}="{html.escape("" if v is None else str(v))}"' for k, v in pairs.items()
    )


def status_cell(status: str | None) -> str:
    if status is None:
        return "—"
    return f'<span class="st st-{status}">{status}</span>'


def how_measured(
    cfg: SiteConfig,
    maps: list[EpochMarkers],
    closeups: list[CrackMeasurement],
    store: Store,
) -> str:
    th = cfg.thresholds
    parts = ["<h2>How each figure was measured</h2>"]
    if cfg.pairs:
        rows, attrs = [], []
        for e in maps:
            reg = e.registration
            rows.append(
                [
                    html.escape(e.epoch),
                    html.escape(e.status),
                    f"{e.n_images_used} / {e.n_images}",
                    html.escape(", ".join(e.camera_sources) or "—"),
                    "—" if reg is None else html.escape(
                        f"{reg.source} (markers {', '.join(map(str, reg.markers))}"
                        + (f", residual {reg.residual_mm:.3f} mm" if reg.residual_mm is not None else "")
                        + ")"
                    ),
                    "—" if e.sigma0 is None else f"{e.sigma0:.3f}",
                ]
            )  # fmt: skip
            attrs.append(f'data-epoch="{html.escape(e.epoch)}"')
        parts.append(
            "<h3>Marker pairs (openings, sliding, rotations)</h3><p>Each epoch's photos "
            "are adjusted together (bundle adjustment of the ArUco markers' corners, "
            "`fortezza markers`); a pair's distance and its relative pose give the "
            "opening, sliding and out-of-plane movement in the crack's frame and the "
            "relative rotation, as changes since the reference epoch "
            f"({html.escape(cfg.site.reference_epoch or 'the first')}). "
            "<strong>σ</strong>: propagated from the adjustment's covariance of the "
            "marker poses, scaled by its σ0 (the reprojection residuals' variance "
            "factor), combined with the reference epoch's for a change.</p>"
        )
        parts.append(
            table(
                ["epoch", "status", "photos used", "cameras", "registration", "σ0"],
                rows,
                table_id="how-markers",
                attrs=attrs,
            )  # fmt: skip
        )
    if closeups:
        rows, attrs = [], []
        for r in closeups:
            rows.append(
                [
                    html.escape(r.epoch), html.escape(r.crack or "—"), html.escape(r.photo),
                    html.escape(r.status),
                    "—" if r.gsd_mm_per_px is None else f"{r.gsd_mm_per_px:.4f}",
                    "—" if r.marker is None else html.escape(
                        f"{r.marker.kind} {r.marker.id if r.marker.id is not None else ''}"
                        f" ({r.marker.obliquity_deg:.0f}° oblique)"
                    ),
                    fmt(r.max_width_mm, r.max_sigma_mm),
                    "—" if r.max_sigma_mm is None else f"{r.max_sigma_mm:.4f}",
                    html.escape(r.floor_from or "—"),
                    html.escape(r.undistortion or "—"),
                ]
            )  # fmt: skip
            attrs.append(f'data-photo="{html.escape(r.photo)}"')
        parts.append(
            "<h3>Fine crack widths</h3><p>Each close-up beside a marker of known size "
            "is rectified to the wall by the marker (`fortezza cracks`); the width "
            "across the crack is fitted to sub-pixel at stations along it. The epoch's "
            "value is the largest over its close-ups. <strong>σ</strong>: the fit's "
            "uncertainty at the maximum (image noise, blur and the gap's intensity "
            "floor).</p>"
        )
        parts.append(
            table(
                [
                    "epoch",
                    "crack",
                    "close-up",
                    "status",
                    "GSD mm/px",
                    "reference",
                    "max width mm",
                    "σ mm",
                    "gap floor from",
                    "lens",
                ],
                rows,
                table_id="how-cracks",
                attrs=attrs,
            )  # fmt: skip
        )
    if cfg.sensors:
        rows, attrs = [], []
        for s in cfg.sensors:
            qs = store.quantities("sensor", s.id)
            n = sum(len(store.series("sensor", s.id, q)) for q in qs)
            rows.append(
                [
                    html.escape(s.id), html.escape(s.kind), html.escape(s.csv),
                    html.escape(", ".join(f"{q} [{u}]" for q, u in qs.items()) or "—"),
                    str(n),
                ]
            )  # fmt: skip
            attrs.append(f'data-sensor="{html.escape(s.id)}"')
        parts.append(
            "<h3>Sensors</h3><p>Readings of the loggers' CSV files, converted to one unit "
            "per quantity; crackmeters and tiltmeters are judged on daily means. "
            "<strong>σ</strong>: the files give none; the instrument resolution (0.01 mm, "
            "0.001°) is used.</p>"
        )
        parts.append(
            table(
                ["sensor", "kind", "file", "quantities", "readings"],
                rows,
                table_id="how-sensors",
                attrs=attrs,
            )  # fmt: skip
        )
    parts.append(
        "<h3>The alert rule</h3><p>Every judged series is judged on its change since the "
        "reference epoch against the limits below (always), the trend's rate over the "
        "last year and its change (acceleration), and, with a year of data, the residual "
        "from its seasonal baseline (temperature through the wall's thermal lag, trend, "
        "annual harmonic, level changes). A limit gives an alert when it is exceeded at "
        f"{th.alert_confidence:.0%} confidence given the measure's σ, a watch when it is "
        "exceeded only within the uncertainty (docs/monitoring.md).</p>"
    )
    lim = [
        ("opening watch / alert", f"{th.opening_watch_mm:g} / {th.opening_alert_mm:g} mm"),
        ("rotation alert", f"{th.rotation_alert_deg:g}° (watch from half)"),
        ("crack width alert", f"{th.width_alert_mm:g} mm (or the crack's own limit)"),
        ("rate alert", f"{th.rate_alert_mm_per_year:g} mm/year, {th.rate_alert_deg_per_year:g}°/year"),
        ("seasonal residual alert", f"{th.seasonal_sigma:g} σ"),
        ("confidence", f"{th.alert_confidence:.0%}"),
    ]  # fmt: skip
    parts.append(
        table(
            ["threshold", "value"],
            [[a, html.escape(b)] for a, b in lim],
            table_id="thresholds",
            attrs=[""] * len(lim),
        )  # fmt: skip
    )
    return "\n".join(parts)
