"""The sample site's layout: every number that a seed decides.

A `Layout` is cheap to build (no meshes, no textures) and fully determines the
site: the bastion's shape, the through crack, where the markers and sensors are,
the epochs and the motion of the moving block. Another seed gives another crack
path, marker layout, motion and weather, on the same kind of bastion.

Frames: the *site frame* is East-North-Up, metres, origin at the foot of the
bastion's main face. The bastion's main face A runs along +x (east) and looks
south (outward normal -y); the flank face B turns back north-east from the
salient corner at x = `corner_x_m`. Wall surfaces are parametrised by (s, z):
s is the arc length along the plan polyline (s = x on face A), z the height.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sample_site.choices import Preset

#: Marker pairs of the reference study: (stable id, moving id, side length m).
PAIRS: tuple[tuple[int, int, float], ...] = (
    (27, 20, 0.1),
    (38, 23, 0.1),
    (3, 4, 0.1),
    (31, 26, 0.1),
    (25, 18, 0.2),
    (5, 10, 0.2),
)

#: Geodetic origin of the site frame: the Fortezza Vecchia of Livorno, at sea level.
ORIGIN_LAT_DEG = 43.55257
ORIGIN_LON_DEG = 10.30345
ORIGIN_ALT_M = 2.0

REFERENCE_DATE = dt.date(2025, 12, 15)

MarkerBlock = Literal["stable", "moving"]
"""The block a marker is glued on."""


@dataclass(frozen=True, kw_only=True)
class MarkerPlacement:
    id: int
    size_m: float
    """Side of the black square, metres."""
    block: MarkerBlock
    s_m: float
    """Position of the centre along the wall (arc length), metres."""
    z_m: float
    """Height of the centre, metres."""
    roll_deg: float
    """Rotation about the wall normal as glued by hand (0 = top edge horizontal)."""
    surveyed: bool = False


@dataclass(frozen=True, kw_only=True)
class SensorPlacement:
    id: str
    kind: Literal["temperature_humidity", "crackmeter", "tiltmeter"]
    s_m: float
    z_m: float


@dataclass(frozen=True, kw_only=True)
class Epoch:
    date: str
    """ISO date = folder name under photos/."""
    start: dt.datetime
    """UTC time of the first photo; the block pose is the one at this time."""
    survey: bool
    """True for the reference survey (drone-like grid + obliques)."""
    anomaly: bool
    sun_strength: float
    """0 = overcast (sky light only), 1 = clear sky sun."""
    exposure_bias_ev: float
    """Photographer's exposure compensation + metering variation."""


@dataclass(frozen=True, kw_only=True)
class Motion:
    """Rigid motion of the moving block, in the crack frame (see `Layout.crack_frame`).

    displacement(t) at the pivot = k_temp * (T_ref - T_eff(t)) * opening axis
    + trend * years + anomaly step (after `anomaly_time`); rotation likewise.
    """

    k_open_mm_per_degc: float
    """Opening of the pivot per degree of cooling (thermal contraction), mm/°C."""
    k_rot_deg_per_degc: float
    """In-plane rotation (about the out-of-plane axis) per degree of cooling, degrees/°C;
    opens the crack more at the top."""
    trend_mm_per_year: tuple[float, float, float]
    """(opening, sliding, out-of-plane) drift, mm/year."""
    anomaly_time: dt.datetime
    """When the step happened (between two epochs)."""
    anomaly_mm: tuple[float, float, float]
    """(opening, sliding, out-of-plane) step, mm."""
    anomaly_rot_deg: tuple[float, float, float]
    """Rotation step about the crack-frame axes, degrees."""
    thermal_tau_days: float
    """Time constant of the masonry's thermal inertia, days."""


@dataclass(frozen=True, kw_only=True)
class Layout:
    preset: Preset
    seed: int
    height_m: float = 6.5
    """Wall height above the terrain."""
    s_min_m: float = -8.0
    """Left (west) end of face A."""
    corner_x_m: float = 4.0
    """Salient corner, x of face A's end."""
    flank_length_m: float = 6.0
    """Length of face B."""
    flank_angle_deg: float = 60.0
    """Direction of face B from +x (interior angle at the corner = 180 - this)."""
    curtain: tuple[tuple[float, float], ...] = ()
    """Plan points (x, y), metres, that the wall runs on to after face B's end: the
    further faces of a curtain wall (the large preset); empty for the one bastion.
    Each face's outward side is on its right, as A's and B's are."""
    scarp_top_m: float = 2.3
    """Height of the top of the sloped scarp, where the stone cordon runs."""
    scarp_batter: float = 0.22
    """Horizontal set-back of the scarp per metre of height."""
    wall_batter: float = 0.04
    """Set-back of the upper wall per metre of height."""
    cordon_radius_m: float = 0.12
    undulation_m: float = 0.03
    """Amplitude of the face's bulges (non-planar masonry)."""
    crack_s0_m: float = -1.0
    """Mean position of the through crack along face A."""
    crack_path: np.ndarray = dataclasses.field(repr=False)
    """(N, 3): z_m, centre s_m, gap width_m of the crack, every ~4 mm of height."""
    markers: tuple[MarkerPlacement, ...] = ()
    sensors: tuple[SensorPlacement, ...] = ()
    epochs: tuple[Epoch, ...] = ()
    motion: Motion
    noise_seed: int = 0
    """Seed of the textures (procedural noise)."""

    @property
    def s_corner_m(self) -> float:
        return self.corner_x_m

    @property
    def s_max_m(self) -> float:
        s = self.corner_x_m + self.flank_length_m
        return s + float(sum(self.curtain_lengths_m()))

    def flank_end_xy(self) -> np.ndarray:
        """(2,) plan point where face B ends."""
        a = np.radians(self.flank_angle_deg)
        return np.array([self.corner_x_m, 0.0]) + self.flank_length_m * np.array(
            [np.cos(a), np.sin(a)]
        )

    def curtain_lengths_m(self) -> np.ndarray:
        """Lengths of the faces after face B (see `curtain`)."""
        if not self.curtain:
            return np.zeros(0)
        pts = np.vstack([self.flank_end_xy(), np.array(self.curtain, float)])
        return np.linalg.norm(np.diff(pts, axis=0), axis=1)

    def vertex_s_m(self) -> np.ndarray:
        """Arc length s of every plan vertex: the west end, the salient corner, face
        B's end, then the curtain's points; the last is `s_max_m`."""
        s_b = self.corner_x_m + self.flank_length_m
        return np.r_[self.s_min_m, self.corner_x_m, s_b, s_b + np.cumsum(self.curtain_lengths_m())]

    @property
    def reference_epoch(self) -> str:
        return self.epochs[0].date

    def crack_at(self, z_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(centre s, gap width) of the crack at heights z, metres."""
        z = np.asarray(z_m, dtype=float)
        p = self.crack_path
        return np.interp(z, p[:, 0], p[:, 1]), np.interp(z, p[:, 0], p[:, 2])

    def crack_frame(self) -> np.ndarray:
        """T_site_crack (4x4) at the reference epoch: origin at the crack's foot on
        the wall surface; x = opening direction (normal to the crack plane, from the
        stable towards the moving block), y = along the crack (up), z = out of the
        wall plane (outward normal of face A)."""
        T = np.eye(4)
        T[:3, 0] = (1.0, 0.0, 0.0)
        T[:3, 1] = (0.0, 0.0, 1.0)
        T[:3, 2] = (0.0, -1.0, 0.0)
        s0, _ = self.crack_at(0.0)
        T[:3, 3] = (float(s0), -self.setback_m(0.0), 0.0)
        return T

    def setback_m(self, z_m: np.ndarray | float) -> np.ndarray:
        """Outward offset of the face from its plan line at height z (scarp, batter,
        cordon): positive = towards the outside."""
        z = np.asarray(z_m, dtype=float)
        b = self.wall_batter * (self.height_m - z)
        b = b + self.scarp_batter * np.clip(self.scarp_top_m - z, 0.0, None)
        r = self.cordon_radius_m
        dz = np.clip((z - self.scarp_top_m) / r, -1.0, 1.0)
        return b + r * np.sqrt(1.0 - dz**2) * 0.8


def _epoch_dates(preset: Preset) -> list[dt.date]:
    if preset in ("quick", "large"):
        # The reference survey, a summer epoch (crack closed by the heat, plus the
        # trend) and an autumn one after the anomaly.
        return [REFERENCE_DATE, dt.date(2026, 6, 15), dt.date(2026, 10, 15)]
    out = [REFERENCE_DATE]
    for m in range(1, 12):
        out.append(dt.date(2026, m, 15 if m != 11 else 16))
    return out


def _crack_path(rng: np.random.Generator, height_m: float, s0: float) -> np.ndarray:
    z = np.arange(0.0, height_m + 0.3, 0.004)
    n = len(z)
    # Meander: a smooth random walk (tens of cm over the height) plus jagged
    # brick-scale steps (mm to cm): cracks in brickwork zig-zag around units.
    walk = np.cumsum(rng.normal(0, 1, n))
    walk = np.convolve(walk - walk.mean(), np.ones(151) / 151, mode="same")
    walk = 0.12 * walk / (np.abs(walk).max() + 1e-9)
    jag = np.convolve(rng.normal(0, 1, n), np.ones(5) / 5, mode="same")
    jag = 0.004 * jag / jag.std()
    steps = 0.01 * np.sin(z / 0.068 * np.pi + rng.uniform(0, 6)) * rng.uniform(0.5, 1.0)
    s = s0 + walk + jag + steps
    # Gap: wider at the top (the block rotates out), mm to a few cm, irregular.
    base = 0.003 + 0.02 * (z / height_m) ** 1.5
    wob = np.convolve(rng.normal(0, 1, n), np.ones(41) / 41, mode="same")
    w = base * (1.0 + 0.35 * wob / (np.abs(wob).max() + 1e-9))
    w = w + np.abs(np.convolve(rng.normal(0, 0.0008, n), np.ones(3) / 3, mode="same"))
    return np.stack([z, s, np.clip(w, 0.002, 0.04)], axis=1)


def _free_height(markers: list[MarkerPlacement], target: float, cordon_z: float) -> float:
    """The height nearest `target` at least 6 cm clear of every marker plate."""
    cand = np.arange(0.35, 3.6, 0.005)
    ok = np.abs(cand - cordon_z) > 0.22
    for m in markers:
        ok &= np.abs(cand - m.z_m) > m.size_m * 0.75 + 0.08
    if not ok.any():
        return target
    return float(cand[ok][np.argmin(np.abs(cand[ok] - target))])


def make_layout(preset: Preset = "quick", seed: int = 0) -> Layout:
    """The site for `seed`: deterministic, cheap."""
    if preset not in ("quick", "full", "large"):
        raise ValueError(f"preset must be 'quick', 'full' or 'large', not {preset!r}")
    rng = np.random.default_rng([seed, 1729])
    height = 6.5
    s0 = float(rng.uniform(-1.8, -0.4))
    path = _crack_path(rng, height, s0)
    # the geometry alone, to place markers and sensors on; its motion is drawn below
    still = Motion(
        k_open_mm_per_degc=0.0,
        k_rot_deg_per_degc=0.0,
        trend_mm_per_year=(0.0, 0.0, 0.0),
        anomaly_time=dt.datetime.combine(REFERENCE_DATE, dt.time(), dt.UTC),
        anomaly_mm=(0.0, 0.0, 0.0),
        anomaly_rot_deg=(0.0, 0.0, 0.0),
        thermal_tau_days=1.0,
    )
    probe = Layout(preset=preset, seed=seed, crack_s0_m=s0, crack_path=path, motion=still)

    # Six pairs stacked along the crack, the highest about 3.3 m up, four on the
    # sloped scarp and two above the cordon (so the markers are not coplanar).
    slots = np.array([0.6, 1.05, 1.5, 1.95, 2.8, 3.3]) + rng.uniform(-0.04, 0.04, 6)
    slot_of_pair = rng.permutation(6)
    markers: list[MarkerPlacement] = []
    for k, (sid, mid, size) in enumerate(PAIRS):
        z = float(slots[slot_of_pair[k]])
        sc, _ = probe.crack_at(z)
        dist = float(rng.uniform(0.3, 0.58))
        if size > 0.15:
            dist = max(dist, 0.42)
        half = dist / 2
        dz = float(rng.uniform(-0.05, 0.05))
        shift = float(rng.uniform(-0.03, 0.03))
        sides: tuple[tuple[int, MarkerBlock, float], ...] = (
            (sid, "stable", -1.0),
            (mid, "moving", 1.0),
        )
        for mk_id, block, sign in sides:
            markers.append(
                MarkerPlacement(
                    id=mk_id,
                    size_m=size,
                    block=block,
                    s_m=float(sc) + shift + sign * half,
                    z_m=z - sign * dz / 2,
                    roll_deg=float(rng.normal(0, 2.0)),
                    surveyed=mk_id in (27, 3, 25),
                )
            )
    # The crackmeter goes where no marker plate is, near chest height.
    z_cm = _free_height(markers, float(rng.uniform(1.3, 1.7)), probe.scarp_top_m)
    sensors = (
        SensorPlacement(id="TH1", kind="temperature_humidity", s_m=s0 - 2.5, z_m=2.0),
        SensorPlacement(id="CM1", kind="crackmeter", s_m=float(probe.crack_at(z_cm)[0]), z_m=z_cm),
        SensorPlacement(id="TL1", kind="tiltmeter", s_m=s0 + 2.2, z_m=3.0),
    )

    dates = _epoch_dates(preset)
    n_ep = len(dates)
    anomaly_index = 2 if n_ep == 3 else int(rng.integers(5, n_ep - 2))
    epochs = []
    for i, d in enumerate(dates):
        start = dt.datetime(d.year, d.month, d.day, 9, 30, tzinfo=dt.UTC) + dt.timedelta(
            minutes=float(rng.uniform(0, 90))
        )
        epochs.append(
            Epoch(
                date=d.isoformat(),
                start=start,
                survey=i == 0,
                anomaly=i == anomaly_index,
                sun_strength=float(rng.choice([0.15, 0.6, 1.0, 1.0])) if i else 1.0,
                exposure_bias_ev=float(rng.normal(0, 0.25)),
            )
        )
    prev, cur = epochs[anomaly_index - 1].start, epochs[anomaly_index].start
    t_anom = prev + (cur - prev) * float(rng.uniform(0.3, 0.8))
    motion = Motion(
        k_open_mm_per_degc=float(rng.uniform(0.012, 0.02)),
        k_rot_deg_per_degc=float(rng.uniform(0.0006, 0.001)),
        trend_mm_per_year=(
            float(rng.uniform(0.6, 1.2)),
            float(-rng.uniform(0.1, 0.4)),
            float(rng.uniform(-0.2, 0.2)),
        ),
        anomaly_time=t_anom,
        anomaly_mm=(
            float(rng.uniform(2.0, 4.0)),
            float(-rng.uniform(0.5, 1.5)),
            float(rng.uniform(0.3, 1.0)),
        ),
        # A small rotation: 0.03° about the crack's foot already adds ~1.7 mm of
        # opening 3.3 m up.
        anomaly_rot_deg=(
            float(rng.uniform(-0.02, 0.02)),
            float(rng.uniform(-0.02, 0.02)),
            float(-rng.uniform(0.02, 0.04)),
        ),
        thermal_tau_days=3.0,
    )
    out = dataclasses.replace(
        probe,
        markers=tuple(markers),
        sensors=sensors,
        epochs=tuple(epochs),
        motion=motion,
        noise_seed=int(rng.integers(0, 2**31 - 1)),
    )
    return _with_curtain(out) if preset == "large" else out


#: The large preset's plan after face B's end (7, 5.2): a 20 m curtain, a bastion
#: (two 8 m faces meeting in a 70° salient), a 20 m curtain, a smaller bastion (two
#: 7 m faces) and a last 12 m of curtain: 100 m of wall from the west end.
CURTAIN_PLAN: tuple[tuple[float, float], ...] = (
    (27.0, 5.196),
    (31.589, -1.357),
    (36.177, 5.196),
    (56.177, 5.196),
    (60.677, -0.166),
    (65.177, 5.196),
    (77.177, 5.196),
)
TARGET_IDS = (41, 42, 43, 44, 45, 46)
"""The large preset's single 0.2 m markers along the curtain (scale checks along
100 m of wall; the six pairs across the crack stay on face A; 40 is the
close-up panel's)."""


def _with_curtain(layout: Layout) -> Layout:
    """The large preset: the bastion of `layout` continued by `CURTAIN_PLAN`, with
    single markers spread along it. Drawn from its own generator so that the
    bastion, its crack, markers and motion are the quick preset's of the same seed."""
    long = dataclasses.replace(layout, curtain=CURTAIN_PLAN)
    rng = np.random.default_rng([layout.seed, 1730])
    s_v = long.vertex_s_m()
    # One target per face from face B on, mid-face, between 1.5 and 3.5 m up.
    faces = [(float(a), float(b)) for a, b in zip(s_v[1:-1], s_v[2:], strict=True)]
    step = max(1, len(faces) // len(TARGET_IDS))
    targets = tuple(
        MarkerPlacement(
            id=mk_id,
            size_m=0.2,
            block="moving",
            s_m=float(a + (b - a) * rng.uniform(0.35, 0.65)),
            z_m=float(rng.uniform(1.5, 3.5)),
            roll_deg=float(rng.normal(0, 2.0)),
        )
        for mk_id, (a, b) in zip(TARGET_IDS, faces[::step], strict=False)
    )
    return dataclasses.replace(long, markers=long.markers + targets)
