"""A small synthetic monitored site written the way the other steps write theirs.

Marker maps (``markers/<epoch>.json``), fine-crack records (``cracks/<epoch>/*.json``)
and sensor CSVs follow docs/site-folder.md, with a known motion: thermal opening
(through an exponential thermal lag) + linear creep + one level change, so tests
can check the alerts against the truth returned by `make_site`.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fortezza.site import SiteFolder
from overlays.cracks.io import CrackMeasurement, WidthSample, write_record
from overlays.markers.io import EpochMarkers, MarkerEntry, PairEntry, write_epoch

SITE_TOML = """
[site]
name = "Synthetic bastion"
[site.origin]
lat_deg = 43.55257
lon_deg = 10.30345
alt_m = 2.0

[[cameras]]
id = "canon"
width = 5184
height = 3456
sensor_width_mm = 22.3
sensor_height_mm = 14.9
focal_length_mm = 24.0

[[cameras]]
id = "sony135"
width = 9504
height = 6336
sensor_width_mm = 35.7
sensor_height_mm = 23.8
focal_length_mm = 135.0

[markers]
dictionary = "DICT_4X4_50"
[[markers.list]]
id = 27
size_m = 0.1
stable = true
surveyed_corners = [[-1.25, 0.0, 1.55], [-1.15, 0.0, 1.55], [-1.15, 0.0, 1.45], [-1.25, 0.0, 1.45]]
[[markers.list]]
id = 20
size_m = 0.1
[[markers.list]]
id = 3
size_m = 0.1
stable = true
[[markers.list]]
id = 4
size_m = 0.1

[[pairs]]
id = "27-20"
markers = [27, 20]
crack = "C1"
[[pairs]]
id = "3-4"
markers = [3, 4]
crack = "C1"

[[cracks]]
id = "C1"
name = "Through crack"
polyline = [[-1.0, 0.0, 0.0], [-1.0, 0.0, 4.0]]
[[cracks]]
id = "C2"
name = "Hairline crack"
kind = "hairline"
polyline = [[2.0, 0.0, 1.0], [2.1, 0.0, 1.5]]
width_limit_mm = 0.3

[[sensors]]
id = "TH1"
kind = "temperature_humidity"
position = [-3.5, 0.0, 2.0]
csv = "sensors/TH1.csv"
[[sensors]]
id = "CM1"
kind = "crackmeter"
position = [-1.0, 0.0, 1.5]
csv = "sensors/CM1.csv"
crack = "C1"

[thresholds]
opening_watch_mm = 0.5
opening_alert_mm = 1.0
seasonal_sigma = 3.0
"""

#: Marker centres (site frame, metres) on the wall y = 0, normal -y (facing south).
MARKER_XZ = {27: (-1.2, 1.5), 20: (-0.8, 1.5), 3: (-1.2, 3.0), 4: (-0.8, 3.0)}


@dataclass(frozen=True, kw_only=True)
class Truth:
    epochs: list[str]
    anomaly_epoch: str | None
    step_time: dt.datetime | None
    opening_mm: dict[str, list[float]] = field(default_factory=dict)
    """True opening per pair and epoch (vs the reference epoch)."""
    k_mm_per_degc: float = 0.0
    trend_mm_per_year: float = 0.0


def _air_temperature(t_days: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    weather = np.convolve(rng.normal(0, 2.5, len(t_days)), np.ones(24) / 24, mode="same")
    return (
        15
        + 9 * np.sin(2 * np.pi * (t_days - 105) / 365.25)
        + 4 * np.sin(2 * np.pi * t_days)
        + weather
    )


def _lagged(t_days: np.ndarray, temp: np.ndarray, tau_days: float) -> np.ndarray:
    out = np.empty_like(temp)
    out[0] = temp[0]
    a = 1 - np.exp(-np.diff(t_days) / tau_days)
    for i in range(1, len(temp)):
        out[i] = out[i - 1] + a[i - 1] * (temp[i] - out[i - 1])
    return out


def _T(x: float, z: float) -> list[list[float]]:
    # Marker frame: x east, y up, z = outward normal (-y of the site).
    return [[1, 0, 0, x], [0, 0, -1, 0.0], [0, 1, 0, z], [0, 0, 0, 1]]


def make_site(
    root: Path,
    *,
    start: dt.date = dt.date(2025, 1, 15),
    n_epochs: int = 12,
    epoch_every_days: int = 30,
    anomaly_index: int | None = 7,
    step_mm: float = 2.5,
    k_mm_per_degc: float = 0.016,
    trend_mm_per_year: float = 0.8,
    sigma_mm: float = 0.05,
    tau_days: float = 3.0,
    sensor_hours: int = 3,
    with_sensors: bool = True,
    with_cracks: bool = True,
    seed: int = 0,
) -> tuple[SiteFolder, Truth]:
    """Write the synthetic site under `root`; returns it and its truth."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    (root / "site.toml").write_text(SITE_TOML, encoding="utf-8")
    dates = [start + dt.timedelta(days=epoch_every_days * i) for i in range(n_epochs)]
    t_end_days = (dates[-1] - start).days + 2
    t0 = dt.datetime(start.year, start.month, start.day, tzinfo=dt.UTC) - dt.timedelta(days=20)
    th = np.arange(0, (t_end_days + 20) * 24, sensor_hours) / 24.0  # days since t0
    air = _air_temperature(th, rng)
    eff = _lagged(th, air, tau_days)
    ep_days = np.array([(d - start).days + 20 + 0.5 for d in dates])  # noon
    eff_ep = np.interp(ep_days, th, eff)
    step_time = None
    if anomaly_index is not None:
        a, b = ep_days[anomaly_index - 1], ep_days[anomaly_index]
        step_day = a + 0.55 * (b - a)
        step_time = t0 + dt.timedelta(days=float(step_day))

    def motion(days: np.ndarray, temp_eff: np.ndarray, gain: float = 1.0) -> np.ndarray:
        step = 0.0 if step_time is None else np.where(days >= step_day, step_mm, 0.0)
        return (
            gain * k_mm_per_degc * (eff_ep[0] - temp_eff)
            + trend_mm_per_year * (days - ep_days[0]) / 365.25
            + step
        )

    truth_open = {"27-20": motion(ep_days, eff_ep), "3-4": motion(ep_days, eff_ep, gain=1.5)}
    sd = SiteFolder(root)
    (root / "markers").mkdir(exist_ok=True)
    for i, d in enumerate(dates):
        (root / "photos" / d.isoformat()).mkdir(parents=True, exist_ok=True)
        markers, pairs = [], []
        for pid, (ref, mov) in {"27-20": (27, 20), "3-4": (3, 4)}.items():
            o = truth_open[pid][i] if i else 0.0
            meas = o + (rng.normal(0, sigma_mm) if i else 0.0)
            for mid, dx in ((ref, 0.0), (mov, meas / 1000.0)):
                x, z = MARKER_XZ[mid]
                markers.append(
                    MarkerEntry.from_pose(
                        id=mid,
                        size_m=0.1,
                        T_site_marker=np.asarray(_T(float(x + dx), z)),
                        center_cov_mm2=np.eye(3) * (sigma_mm / math.sqrt(2)) ** 2,
                        n_images=12,
                        reproj_px=0.2,
                    )
                )
            rot_z = 0.002 * (truth_open[pid][i] if i else 0.0) + (
                rng.normal(0, 0.005) if i else 0.0
            )
            pairs.append(
                PairEntry(
                    id=pid,
                    crack="C1",
                    markers=(ref, mov),
                    distance_mm=float(400.0 + meas),
                    distance_sigma_mm=sigma_mm,
                    delta_distance_mm=float(meas),
                    delta_distance_sigma_mm=None,
                    opening_mm=float(meas),
                    sliding_mm=float(rng.normal(0, sigma_mm)) if i else 0.0,
                    out_of_plane_mm=float(rng.normal(0, sigma_mm)) if i else 0.0,
                    displacement_sigma_mm=(sigma_mm,) * 3,
                    rotation_deg=(0.0, 0.0, float(rot_z)),
                    rotation_sigma_deg=(0.005,) * 3,
                )
            )
        write_epoch(
            sd,
            EpochMarkers(
                epoch=d.isoformat(),
                status="ok",
                reason=None,
                n_images=12,
                n_images_used=12,
                markers=tuple(markers),
                pairs=tuple(pairs),
            ),
        )
        if with_cracks:
            cdir = root / "cracks" / d.isoformat()
            cdir.mkdir(parents=True, exist_ok=True)
            w = 0.2 + 0.002 * (eff_ep[0] - eff_ep[i]) + rng.normal(0, 0.01)
            write_record(
                cdir / "IMG_0001.json",
                CrackMeasurement(
                    photo=f"closeups/{d.isoformat()}/IMG_0001.jpg", epoch=d.isoformat(), crack="C2",
                    status="ok", reason="", gsd_mm_per_px=0.05,
                    width_profile=(WidthSample(s_mm=0.0, width_mm=float(w), sigma_mm=0.01, x_px=10, y_px=10),),
                    max_width_mm=float(w), max_sigma_mm=0.01, max_at_px=(10, 10), mean_width_mm=float(w * 0.8),
                    exceeds_limit=bool(w > 0.3), limit_mm=None, overlay=None,
                ),
            )  # fmt: skip
    if with_sensors:
        (root / "sensors").mkdir(exist_ok=True)
        times = [t0 + dt.timedelta(days=float(x)) for x in th]
        cm = motion(th, eff, gain=1.0) + rng.normal(0, 0.004, len(th)) + 12.0
        hum = 60 + 10 * np.sin(2 * np.pi * th)
        with open(root / "sensors" / "TH1.csv", "w", encoding="utf-8") as f:
            f.write("time,temperature [°C],humidity [%]\n")
            for t, a, h in zip(times, air, hum, strict=True):
                f.write(f"{t.strftime('%Y-%m-%dT%H:%M:%SZ')},{a:.2f},{h:.1f}\n")
        with open(root / "sensors" / "CM1.csv", "w", encoding="utf-8") as f:
            f.write("time,opening [µm]\n")
            for t, v in zip(times, cm, strict=True):
                f.write(f"{t.strftime('%Y-%m-%dT%H:%M:%SZ')},{v * 1000:.1f}\n")
    return sd, Truth(
        epochs=[d.isoformat() for d in dates],
        anomaly_epoch=None if anomaly_index is None else dates[anomaly_index].isoformat(),
        step_time=step_time,
        opening_mm={k: [float(x) for x in v] for k, v in truth_open.items()},
        k_mm_per_degc=k_mm_per_degc,
        trend_mm_per_year=trend_mm_per_year,
    )
