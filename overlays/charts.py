"""Plotly charts of measurement histories with their uncertainty bands.

Pure functions from plain arrays to `plotly.graph_objects.Figure`: the live viewer
shows them in its side panel (viser's `add_plotly`), the static export writes them
as HTML. Bands are ±1 sigma around each value (what the measuring step reports as
its standard uncertainty); limits are horizontal dashed lines.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import plotly.graph_objects as go

#: Colours of the statuses, shared with the 3D overlays (RGB 0-255).
STATUS_RGB: dict[str, tuple[int, int, int]] = {
    "normal": (46, 160, 67),
    "watch": (230, 160, 20),
    "alert": (215, 40, 40),
    "unknown": (120, 120, 120),
}

_PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf")


@dataclass(frozen=True, kw_only=True)
class Trace:
    """One quantity over time."""

    name: str
    """Legend label, e.g. "opening"."""
    times: Sequence[dt.datetime]
    values: np.ndarray
    """(N,) float; NaN where not computed (drawn as a gap)."""
    sigmas: np.ndarray | None = None
    """(N,) float 1-sigma uncertainty, same unit as `values`; None for no band."""


@dataclass(frozen=True, kw_only=True)
class Limit:
    """A horizontal line: a watch or alert limit."""

    value: float
    label: str
    status: str = "alert"


def _rgba(hex_colour: str, alpha: float) -> str:
    h = hex_colour.lstrip("#")
    r, g, b = (int(h[i : i + 2], 16) for i in (0, 2, 4))
    return f"rgba({r},{g},{b},{alpha})"


def history_chart(
    title: str,
    traces: Sequence[Trace],
    *,
    y_title: str,
    limits: Sequence[Limit] = (),
    highlight: dt.datetime | None = None,
    height_px: int = 300,
) -> go.Figure:
    """Line chart of `traces` against time with ±1σ bands, limits and, optionally,
    a vertical line at the `highlight` time (the epoch chosen in the viewer)."""
    fig = go.Figure()
    for i, tr in enumerate(traces):
        colour = _PALETTE[i % len(_PALETTE)]
        x = list(tr.times)
        y = np.asarray(tr.values, dtype=float)
        if tr.sigmas is not None and np.isfinite(tr.sigmas).any():
            s = np.nan_to_num(np.asarray(tr.sigmas, dtype=float), nan=0.0)
            fig.add_trace(
                go.Scatter(
                    x=x + x[::-1],
                    y=np.concatenate([y + s, (y - s)[::-1]]).tolist(),
                    mode="lines",
                    fill="toself",
                    fillcolor=_rgba(colour, 0.18),
                    line={"width": 0},
                    hoverinfo="skip",
                    showlegend=False,
                    name=f"{tr.name} ±1σ",
                )
            )
        fig.add_trace(
            go.Scatter(
                x=x,
                y=y.tolist(),
                mode="lines+markers" if len(x) < 200 else "lines",
                name=tr.name,
                line={"color": colour, "width": 2},
                marker={"size": 6},
            )
        )
    for lim in limits:
        rgb = STATUS_RGB.get(lim.status, STATUS_RGB["alert"])
        fig.add_hline(
            y=lim.value,
            line={"color": f"rgb{rgb}", "dash": "dash", "width": 1},
            annotation_text=lim.label,
            annotation_position="top left",
        )
    if highlight is not None:
        fig.add_vline(x=highlight.timestamp() * 1000, line={"color": "#555", "width": 1})
    fig.update_layout(
        title={"text": title, "font": {"size": 14}},
        height=height_px,
        margin={"l": 50, "r": 10, "t": 40, "b": 40},
        yaxis_title=y_title,
        legend={"orientation": "h", "y": -0.25},
        template="plotly_white",
    )
    return fig


def chart_html(fig: go.Figure, *, div_id: str) -> str:
    """The chart as an HTML fragment that needs plotly.js loaded by the page."""
    return fig.to_html(full_html=False, include_plotlyjs=False, div_id=div_id)
