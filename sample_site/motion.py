"""Weather, the moving block's rigid motion, and the sensors that record them.

Air temperature follows a Mediterranean year (Livorno: ~9 °C in January, ~24 °C
in July) with a daily cycle and weather noise; the masonry follows it with a few
days of thermal inertia. The moving block opens the crack when the wall is cold
(contraction), drifts slowly (trend), and jumps once (the anomaly). Sensors read
the same motion, with their own noise, every hour.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from sample_site.layout import Layout

HOURS_PER_YEAR = 24 * 365.25


@dataclass(frozen=True)
class Weather:
    times: list[dt.datetime]
    """Hourly UTC times, from 30 days before the reference epoch to 2026-12-14."""
    air_c: np.ndarray
    humidity_pct: np.ndarray
    wall_c: np.ndarray
    """Masonry temperature (air filtered by the thermal inertia), °C."""

    def at(self, t: dt.datetime, series: np.ndarray) -> float:
        h = (t - self.times[0]).total_seconds() / 3600.0
        return float(np.interp(h, np.arange(len(self.times)), series))


def make_weather(layout: Layout) -> Weather:
    rng = np.random.default_rng([layout.seed, 99])
    t0 = dt.datetime.combine(
        layout.epochs[0].start.date(), dt.time(), tzinfo=dt.UTC
    ) - dt.timedelta(days=30)
    t1 = dt.datetime(2026, 12, 14, tzinfo=dt.UTC)
    n = int((t1 - t0).total_seconds() // 3600)
    times = [t0 + dt.timedelta(hours=i) for i in range(n)]
    doy = np.array(
        [(t - dt.datetime(t.year, 1, 1, tzinfo=dt.UTC)).total_seconds() / 86400 for t in times]
    )
    hour = np.array([t.hour + t.minute / 60 for t in times])
    seasonal = 16.2 - 7.6 * np.cos(2 * np.pi * (doy - 20) / 365.25)
    daily_amp = 3.0 + 1.5 * np.sin(2 * np.pi * (doy - 100) / 365.25)
    daily = daily_amp * np.cos(2 * np.pi * (hour - 14.0) / 24)
    # Weather systems: AR(1) noise with a ~3-day memory.
    phi = math.exp(-1 / 72)
    e = rng.normal(0, 2.2 * math.sqrt(1 - phi**2), n)
    w = np.zeros(n)
    for i in range(1, n):
        w[i] = phi * w[i - 1] + e[i]
    air = seasonal + daily + w + rng.normal(0, 0.15, n)
    hum = 72 - 2.2 * (daily + w) + 6 * np.cos(2 * np.pi * (doy - 20) / 365.25) + rng.normal(0, 3, n)
    hum = np.clip(hum, 25, 99)
    a = 1 / (layout.motion.thermal_tau_days * 24)
    wall = np.empty(n)
    wall[0] = air[:240].mean()
    for i in range(1, n):
        wall[i] = wall[i - 1] + a * (air[i] - wall[i - 1])
    return Weather(times=times, air_c=air, humidity_pct=hum, wall_c=wall)


def motion_crack(layout: Layout, weather: Weather, t: dt.datetime) -> tuple[np.ndarray, np.ndarray]:
    """(translation mm (3,), rotation vector deg (3,)) of the moving block at time t,
    relative to the reference epoch, in the crack frame, about the crack's foot."""
    m = layout.motion
    ref = layout.epochs[0].start
    t_ref_c = weather.at(ref, weather.wall_c)
    cooling = t_ref_c - weather.at(t, weather.wall_c)
    years = (t - ref).total_seconds() / (3600 * HOURS_PER_YEAR)
    tr = (
        np.array([m.k_open_mm_per_degc * cooling, 0.0, 0.0]) + np.array(m.trend_mm_per_year) * years
    )
    rot = np.array([0.0, 0.0, -m.k_rot_deg_per_degc * cooling])
    if t >= m.anomaly_time:
        tr = tr + np.array(m.anomaly_mm)
        rot = rot + np.array(m.anomaly_rot_deg)
    return tr, rot


def T_site_moving(layout: Layout, weather: Weather, t: dt.datetime) -> np.ndarray:
    """4x4 rigid transform of the moving block at time t (identity at the reference
    epoch), site frame: p_site(t) = T @ p_site(reference)."""
    tr_mm, rot_deg = motion_crack(layout, weather, t)
    T_sc = layout.crack_frame()
    T_local = np.eye(4)
    T_local[:3, :3] = Rotation.from_rotvec(np.radians(rot_deg)).as_matrix()
    T_local[:3, 3] = tr_mm / 1000.0
    T = T_sc @ T_local @ np.linalg.inv(T_sc)
    return T


def write_sensor_csvs(
    layout: Layout, weather: Weather, sensors_dir, anchors: dict[str, np.ndarray]
) -> dict[str, dict]:
    """Hourly CSVs from the reference epoch to 2026-12-14; returns sensor truth
    (noise-free series parameters) for the ground truth. `anchors` are the site
    positions of the crackmeter's moving anchor and of the tiltmeter."""
    from overlays.monitoring.sensors import write_sensor_csv

    rng = np.random.default_rng([layout.seed, 1234])
    ref = layout.epochs[0].start
    idx = [
        i
        for i, t in enumerate(weather.times)
        if t >= ref.replace(minute=0, second=0, microsecond=0)
    ]
    times = [weather.times[i] for i in idx]
    stamp = [t.strftime("%Y-%m-%dT%H:%M:%SZ") for t in times]
    truth: dict[str, dict] = {}
    # TH1: air temperature and humidity, 0.1 °C / 1 % resolution.
    write_sensor_csv(
        sensors_dir / "TH1.csv",
        times,
        [("temperature", "°C", ".1f"), ("humidity", "%", ".0f")],
        np.column_stack([weather.air_c[idx], weather.humidity_pct[idx]]),
    )
    truth["TH1"] = {
        "kind": "temperature_humidity",
        "noise": {"temperature_c": 0.15, "humidity_pct": 3.0},
    }
    # CM1: opening across the crack at its anchors (x of the crack frame), zeroed at
    # the reference epoch, 0.005 mm noise, 0.001 mm resolution.
    T_sc = layout.crack_frame()
    x_axis = T_sc[:3, 0]
    p = anchors["CM1"]
    tl = anchors["TL1"]
    openings: list[float] = []
    tilts: list[np.ndarray] = []
    for t in times:
        T = T_site_moving(layout, weather, t)
        openings.append(1000.0 * float(((T[:3, :3] @ p + T[:3, 3]) - p) @ x_axis))
        rv = Rotation.from_matrix(T[:3, :3]).as_rotvec(degrees=True)
        tilts.append(rv[:2])
    open_true = np.array(openings)
    tilt_true = np.array(tilts)
    cm = open_true + rng.normal(0, 0.005, len(times))
    write_sensor_csv(sensors_dir / "CM1.csv", times, [("opening", "mm", ".3f")], cm[:, None])
    truth["CM1"] = {
        "kind": "crackmeter",
        "axis_site": x_axis,
        "anchor_site_m": p,
        "noise_mm": 0.005,
    }
    # TL1: biaxial tilt of the moving block about site x and y, 0.001° noise.
    tl_noisy = tilt_true + rng.normal(0, 0.001, tilt_true.shape)
    write_sensor_csv(
        sensors_dir / "TL1.csv",
        times,
        [("tilt_x", "deg", ".4f"), ("tilt_y", "deg", ".4f")],
        tl_noisy,
    )
    truth["TL1"] = {
        "kind": "tiltmeter",
        "position_site_m": tl,
        "noise_deg": 0.001,
        "meaning": "rotation vector components (x, y) of the moving block, degrees",
    }
    truth["_series"] = {"time": stamp, "CM1_opening_mm": open_true, "TL1_tilt_deg": tilt_true}
    return truth


def sun_direction(t: dt.datetime, lat_deg: float, lon_deg: float) -> np.ndarray:
    """Unit vector towards the sun, ENU (NOAA-style approximation, ±0.5°)."""
    doy = t.timetuple().tm_yday
    g = 2 * math.pi / 365 * (doy - 1 + (t.hour - 12) / 24)
    decl = (
        0.006918
        - 0.399912 * math.cos(g)
        + 0.070257 * math.sin(g)
        - 0.006758 * math.cos(2 * g)
        + 0.000907 * math.sin(2 * g)
    )
    eqt = 229.18 * (
        0.000075
        + 0.001868 * math.cos(g)
        - 0.032077 * math.sin(g)
        - 0.014615 * math.cos(2 * g)
        - 0.040849 * math.sin(2 * g)
    )
    minutes = t.hour * 60 + t.minute + t.second / 60 + eqt + 4 * lon_deg
    ha = math.radians(minutes / 4 - 180)
    lat = math.radians(lat_deg)
    cos_zen = math.sin(lat) * math.sin(decl) + math.cos(lat) * math.cos(decl) * math.cos(ha)
    el = math.asin(max(-1.0, min(1.0, cos_zen)))
    az = math.atan2(-math.sin(ha), math.tan(decl) * math.cos(lat) - math.sin(lat) * math.cos(ha))
    return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])
