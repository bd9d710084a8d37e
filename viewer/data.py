"""What the viewer draws, read from the site folder: marker maps, crack widths, sensor
readings and statuses, gathered into one `SiteData`.

Each source is optional ("works with only what exists"): a missing folder gives an
empty collection, never an error. Malformed JSON files are skipped with a warning so
that one bad epoch does not take the viewer down.

Statuses come from the fixed limits of `site.toml` ([thresholds], `width_limit_mm`)
until the monitoring store gives seasonal baselines; sensor readings come from the
store once `fortezza monitor` has taken them in, from the sensors' CSV files before.
"""

from __future__ import annotations

import datetime as dt
import logging
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from fortezza.config import SiteConfig, Thresholds
from fortezza.errors import UserError
from fortezza.site import SiteFolder
from overlays.cracks.io import load_all as load_crack_records
from overlays.markers.io import EpochMarkers
from overlays.monitoring.sensors import SensorData, read_sensor_csv

logger = logging.getLogger(__name__)

Status = Literal["normal", "watch", "alert", "unknown"]
_STATUS_RANK = {"unknown": -1, "normal": 0, "watch": 1, "alert": 2}


def worst(statuses: list[Status]) -> Status:
    """The most severe of `statuses` ("unknown" when empty)."""
    return max(statuses, key=lambda s: _STATUS_RANK[s], default="unknown")


@dataclass(frozen=True, kw_only=True)
class Series:
    """One quantity over time, with its 1-sigma uncertainty where known."""

    name: str
    """Quantity, e.g. "opening"."""
    unit: str
    """Unit, e.g. "mm"."""
    times: tuple[dt.datetime, ...]
    """UTC times (an epoch's measures at `fortezza.site.epoch_time`, noon UTC)."""
    values: np.ndarray
    """(N,) float; NaN where not computed."""
    sigmas: np.ndarray | None = None
    """(N,) float, same unit, or None."""

    def at(self, when: dt.datetime) -> tuple[dt.datetime, float] | None:
        """Latest (time, value) at or before `when` with a finite value."""
        best = None
        for t, v in zip(self.times, self.values, strict=True):
            if t <= when and math.isfinite(v):
                best = (t, float(v))
        return best


@dataclass(frozen=True, kw_only=True)
class PairEpoch:
    """State of a marker pair at one epoch (from markers/<epoch>.json)."""

    epoch: str
    distance_mm: float | None
    distance_sigma_mm: float | None
    opening_mm: float | None
    sliding_mm: float | None
    out_of_plane_mm: float | None
    displacement_sigma_mm: tuple[float, float, float] | None
    rotation_deg: tuple[float, float, float] | None
    rotation_sigma_deg: tuple[float, float, float] | None
    T_site_ref: np.ndarray | None
    """(4, 4) pose of the reference marker, site frame."""
    T_site_moving: np.ndarray | None
    """(4, 4) pose of the moving marker, site frame."""


@dataclass(frozen=True, kw_only=True)
class WidthEpoch:
    """Fine-crack width measured on one close-up (from cracks/<epoch>/*.json)."""

    epoch: str
    photo: str
    max_width_mm: float | None
    mean_width_mm: float | None
    sigma_mm: float | None
    """Uncertainty of the width at its maximum, mm."""
    status: str


@dataclass(kw_only=True)
class SiteData:
    """Everything the viewer shows besides the model; built by `load_site_data`."""

    cfg: SiteConfig
    epochs: list[str]
    """Epochs with any measurement (or photos), oldest first."""
    pairs: dict[str, list[PairEpoch]] = field(default_factory=dict)
    widths: dict[str, list[WidthEpoch]] = field(default_factory=dict)
    sensors: dict[str, list[Series]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    """Plain-language notes on what is missing (shown in the panel)."""
    store_statuses: dict[tuple[str, str], Status] = field(default_factory=dict)
    """Current verdicts of the monitoring store by (kind, id): they colour the latest
    epoch; earlier epochs (and sites without a store) use the limits of site.toml."""

    def _stored(self, kind: str, sid: str, epoch: str | None) -> Status | None:
        latest = epoch is None or not self.epochs or epoch >= self.epochs[-1]
        return self.store_statuses.get((kind, sid)) if latest else None

    @property
    def thresholds(self) -> Thresholds:
        return self.cfg.thresholds

    @property
    def has_monitoring(self) -> bool:
        return bool(self.pairs or self.widths or self.sensors)

    # --- statuses -------------------------------------------------------------------
    def pair_state(self, pair_id: str, epoch: str | None) -> PairEpoch | None:
        """The pair's state at `epoch` (latest epoch at or before it; None = latest)."""
        rows = [r for r in self.pairs.get(pair_id, []) if epoch is None or r.epoch <= epoch]
        return rows[-1] if rows else None

    def width_state(self, crack_id: str, epoch: str | None) -> WidthEpoch | None:
        rows = [
            r
            for r in self.widths.get(crack_id, [])
            if (epoch is None or r.epoch <= epoch) and r.max_width_mm is not None
        ]
        return rows[-1] if rows else None

    def pair_status(self, pair_id: str, epoch: str | None) -> Status:
        if (stored := self._stored("pair", pair_id, epoch)) is not None:
            return stored
        s = self.pair_state(pair_id, epoch)
        if s is None or s.opening_mm is None:
            return "unknown"
        th = self.thresholds
        rot = max((abs(r) for r in s.rotation_deg or ()), default=0.0)
        if abs(s.opening_mm) >= th.opening_alert_mm or rot >= th.rotation_alert_deg:
            return "alert"
        if abs(s.opening_mm) >= th.opening_watch_mm:
            return "watch"
        return "normal"

    def width_limit_mm(self, crack_id: str) -> float:
        crack = next((c for c in self.cfg.cracks if c.id == crack_id), None)
        if crack is not None and crack.width_limit_mm is not None:
            return crack.width_limit_mm
        return self.thresholds.width_alert_mm

    def width_status(self, crack_id: str, epoch: str | None) -> Status:
        w = self.width_state(crack_id, epoch)
        if w is None or w.max_width_mm is None:
            return "unknown"
        limit = self.width_limit_mm(crack_id)
        if w.max_width_mm > limit:
            return "alert"
        # Within one sigma of the limit (or 80 % of it): worth a closer look.
        if w.max_width_mm + (w.sigma_mm or 0.0) > limit or w.max_width_mm > 0.8 * limit:
            return "watch"
        return "normal"

    def crack_pairs(self, crack_id: str) -> list[str]:
        return [p.id for p in self.cfg.pairs if p.crack == crack_id]

    def crack_status(self, crack_id: str, epoch: str | None) -> Status:
        if (stored := self._stored("crack", crack_id, epoch)) is not None:
            return stored
        return worst(
            [self.pair_status(p, epoch) for p in self.crack_pairs(crack_id)]
            + [self.width_status(crack_id, epoch)]
        )

    def sensor_status(self, sensor_id: str, epoch: str | None) -> Status:
        """Crackmeters: change of opening since the first reading against the opening
        limits; other sensors have no limit in site.toml and read "normal"."""
        if (stored := self._stored("sensor", sensor_id, epoch)) is not None:
            return stored
        series = self.sensors.get(sensor_id, [])
        if not series:
            return "unknown"
        sensor = next(s for s in self.cfg.sensors if s.id == sensor_id)
        if sensor.kind != "crackmeter":
            return "normal"
        s = series[0]
        latest = s.at(epoch_end(epoch)) if epoch else s.at(dt.datetime.max.replace(tzinfo=dt.UTC))
        finite = s.values[np.isfinite(s.values)]
        if latest is None or finite.size == 0:
            return "unknown"
        change = abs(latest[1] - float(finite[0]))
        th = self.thresholds
        if change >= th.opening_alert_mm:
            return "alert"
        return "watch" if change >= th.opening_watch_mm else "normal"


def epoch_end(epoch: str) -> dt.datetime:
    """The last instant of the epoch's UTC day."""
    day = dt.date.fromisoformat(epoch) + dt.timedelta(days=1)
    return dt.datetime(day.year, day.month, day.day, tzinfo=dt.UTC) - dt.timedelta(microseconds=1)


# --- readers ----------------------------------------------------------------------------


def pairs_from_maps(maps: list[EpochMarkers]) -> dict[str, list[PairEpoch]]:
    """{pair id: state per epoch, oldest first} from the marker maps (markers/*.json,
    read by `overlays.markers.io`); epochs whose map could not be computed are left out."""
    pairs: dict[str, list[PairEpoch]] = {}
    for em in sorted(maps, key=lambda m: m.epoch):
        if em.status != "ok":
            continue
        poses = {m.id: np.asarray(m.T_site_marker, dtype=float) for m in em.markers}
        for p in em.pairs:
            ref, moving = p.markers
            pairs.setdefault(p.id, []).append(
                PairEpoch(
                    epoch=em.epoch,
                    distance_mm=p.distance_mm,
                    distance_sigma_mm=p.distance_sigma_mm,
                    opening_mm=p.opening_mm,
                    sliding_mm=p.sliding_mm,
                    out_of_plane_mm=p.out_of_plane_mm,
                    displacement_sigma_mm=p.displacement_sigma_mm,
                    rotation_deg=p.rotation_deg,
                    rotation_sigma_deg=p.rotation_sigma_deg,
                    T_site_ref=poses.get(ref),
                    T_site_moving=poses.get(moving),
                )
            )
    return pairs


_QUANTITY_ORDER = ("temperature", "humidity", "opening", "tilt_x", "tilt_y")


def _quantity_rank(name: str) -> tuple[int, str]:
    return (_QUANTITY_ORDER.index(name) if name in _QUANTITY_ORDER else len(_QUANTITY_ORDER), name)


def read_store(
    site: SiteFolder, cfg: SiteConfig
) -> tuple[dict[tuple[str, str], Status], dict[str, list[Series]]]:
    """From the monitoring store, when the site has one: the current verdicts
    (seasonal baselines or limits) by (kind, id), and every sensor's readings by id
    (one `Series` per quantity). Both empty without a store."""
    from overlays.monitoring.store import open_store

    try:
        store = open_store(site, create=False)
    except UserError as e:
        logger.debug("no monitoring store: %s", e)
        return {}, {}
    statuses: dict[tuple[str, str], Status] = {}
    sensors: dict[str, list[Series]] = {}
    try:
        subjects = [("crack", c.id) for c in cfg.cracks] + [("pair", p.id) for p in cfg.pairs]
        subjects += [("sensor", s.id) for s in cfg.sensors]
        assessed = {(a.kind, a.subject_id) for a in store.current()}
        watched_cracks = {p.crack for p in cfg.pairs if ("pair", p.id) in assessed}
        watched_cracks |= {s.crack for s in cfg.sensors if ("sensor", s.id) in assessed}
        judged = [
            (kind, sid)
            for kind, sid in subjects
            if (kind, sid) in assessed or (kind == "crack" and sid in watched_cracks)
        ]
        statuses.update(store.statuses(judged))  # type: ignore[arg-type]
        for sensor in cfg.sensors:
            quantities = store.quantities("sensor", sensor.id)
            series = []
            for name in sorted(quantities, key=_quantity_rank):
                points = store.series("sensor", sensor.id, name)
                times = tuple(p.time for p in points)  # the store's times are UTC-aware
                values = np.asarray([p.value for p in points], dtype=float)
                sig = np.asarray([math.nan if p.sigma is None else p.sigma for p in points])
                series.append(
                    Series(
                        name=name,
                        unit=quantities[name],
                        times=times,
                        values=values,
                        sigmas=sig if np.isfinite(sig).any() else None,
                    )
                )
            if series:
                sensors[sensor.id] = series
    finally:
        store.close()
    return statuses, sensors


def read_widths(site: SiteFolder) -> dict[str, list[WidthEpoch]]:
    """{crack id: widths per close-up, oldest epoch first} from cracks/<epoch>/*.json
    (read by `overlays.cracks.io`; records that name no crack are left out)."""
    out: dict[str, list[WidthEpoch]] = {}
    for rec in load_crack_records(site):
        if rec.crack is None:
            continue
        out.setdefault(rec.crack, []).append(
            WidthEpoch(
                epoch=rec.epoch,
                photo=rec.photo,
                max_width_mm=rec.max_width_mm if rec.status == "ok" else None,
                mean_width_mm=rec.mean_width_mm,
                sigma_mm=rec.max_sigma_mm,
                status=rec.status,
            )
        )
    for rows in out.values():
        rows.sort(key=lambda r: (r.epoch, r.photo))
    return out


def sensor_series(data: SensorData) -> list[Series]:
    """One `Series` per quantity of a sensor file, in its column order (the file read
    by `overlays.monitoring.sensors.read_sensor_csv`: the names and canonical units
    the monitoring store gives them too)."""
    return [
        Series(name=c.quantity, unit=c.unit, times=data.times, values=data.values[:, j])
        for j, c in enumerate(data.columns)
    ]


def load_site_data(site: SiteFolder, cfg: SiteConfig | None = None) -> SiteData:
    """Gather every measurement the site folder holds (any of them may be absent)."""
    cfg = cfg or site.load_config()
    from overlays.markers.io import load_all

    maps = load_all(site)
    data = SiteData(cfg=cfg, epochs=[], pairs=pairs_from_maps(maps), widths=read_widths(site))
    data.store_statuses, stored_sensors = read_store(site, cfg)
    for sensor in cfg.sensors:
        if sensor.id in stored_sensors:  # what `fortezza monitor` took in from the CSV
            data.sensors[sensor.id] = stored_sensors[sensor.id]
            continue
        path = site.root / sensor.csv
        if not path.is_file():
            data.notes.append(f"Sensor {sensor.id}: no readings yet.")
            continue
        try:
            data.sensors[sensor.id] = sensor_series(read_sensor_csv(path, sensor_id=sensor.id))
        except UserError as e:
            logger.warning("sensor %s: %s", sensor.id, e)
            data.notes.append(f"Sensor {sensor.id}: readings could not be read.")
    epochs = {m.epoch for m in maps if m.status == "ok"} | {
        w.epoch for rows in data.widths.values() for w in rows
    }
    data.epochs = sorted(epochs) or site.epochs()
    if not data.pairs and cfg.pairs:
        data.notes.append("No marker measurements yet: crack openings will appear here.")
    if not data.has_monitoring:
        data.notes.append("No monitoring data yet: no charts to show.")
    return data
