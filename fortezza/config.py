"""`site.toml`: the configuration of one heritage site.

Every field is documented where it is declared; `docs/site-folder.md` shows a
complete example. Configs are frozen dataclasses validated by pydantic, so a
malformed file is rejected with a message that names the bad field
(``cameras.0.width: Input should be greater than 0``).

Frames and units: positions are metres in the *site frame*, a local East-North-Up
frame whose origin is `Site.origin` (WGS84). Marker side lengths are metres,
distances reported by the pipeline are millimetres (``*_mm``).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import tomllib
from pathlib import Path
from typing import Any, Literal

import tomli_w
from pydantic import ConfigDict, Field, TypeAdapter, ValidationError
from pydantic.dataclasses import dataclass

from fortezza.errors import UserError

_STRICT = ConfigDict(extra="forbid")

SensorKind = Literal["temperature_humidity", "crackmeter", "tiltmeter", "other"]
CameraModel = Literal["SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV"]
CrackKind = Literal["through", "hairline"]


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class GeodeticOrigin:
    """WGS84 position of the site frame's origin (East-North-Up axes)."""

    lat_deg: float = Field(ge=-90, le=90)
    """Latitude, degrees."""
    lon_deg: float = Field(ge=-180, le=180)
    """Longitude, degrees."""
    alt_m: float = 0.0
    """Ellipsoidal altitude, metres."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class Site:
    """Who and where the site is."""

    name: str = Field(min_length=1)
    """Display name, e.g. "Fortezza Vecchia, Bastione della Canaviglia"."""
    description: str = ""
    """Plain-language text shown to the public in the viewer."""
    origin: GeodeticOrigin | None = None
    """Geodetic origin of the site frame; None for a purely local frame."""
    reference_epoch: str | None = None
    """ISO date of the reference survey epoch (the photos the model is built from);
    None means the earliest folder under `photos/`."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class Camera:
    """One camera body + lens. Intrinsics are optional: without `params` they are
    estimated by structure-from-motion, starting from the EXIF focal length."""

    id: str = Field(min_length=1)
    """Name used by `photos` to refer to this camera, e.g. "canon_eos_m_24mm"."""
    make_model: str = ""
    """EXIF "Make Model" string the photos of this camera carry (for matching)."""
    width: int = Field(gt=0)
    """Image width, pixels (full resolution)."""
    height: int = Field(gt=0)
    """Image height, pixels."""
    sensor_width_mm: float | None = Field(default=None, gt=0)
    """Physical sensor width, mm."""
    sensor_height_mm: float | None = Field(default=None, gt=0)
    """Physical sensor height, mm."""
    focal_length_mm: float | None = Field(default=None, gt=0)
    """Nominal focal length, mm."""
    model: CameraModel = "OPENCV"
    """COLMAP camera model of `params`."""
    params: tuple[float, ...] | None = None
    """Calibrated COLMAP parameters at full resolution (OPENCV: fx, fy, cx, cy, k1,
    k2, p1, p2). When given, intrinsics are held fixed in SfM."""
    calibration: str | None = None
    """Path (relative to the site folder) of a calibration JSON written by
    `fortezza calibrate`; overrides `params`."""
    response: str | None = None
    """How the photos' values relate to light, for the marker corners
    (`reconstruct.tone`): "srgb", "linear" (a linear TIFF or RAW conversion),
    "gamma 2.2" (any exponent), or the path (relative to the site folder) of a curve
    file: 256 lines, the linear light (0–1) of each encoded value 0–255. None: measured
    on the markers themselves (or on the ChArUco board of `calibration`)."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class Marker:
    """One square fiducial glued to the structure."""

    id: int = Field(ge=0)
    """ArUco id in `Markers.dictionary`."""
    size_m: float = Field(gt=0)
    """Side length of the black square (outer edge), metres."""
    side: str | None = None
    """Which block of the structure it sits on, e.g. "west" / "east" (informative)."""
    stable: bool = False
    """True for a marker on a part of the structure assumed not to move (the
    reference side of a crack): epochs are registered on the stable markers."""
    surveyed_corners: tuple[tuple[float, float, float], ...] | None = None
    """Corners (top-left, top-right, bottom-right, bottom-left as seen facing the
    marker), metres, site frame, measured by total station or GNSS. Markers with
    surveyed corners fix the site frame of the model; others only its scale."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class Markers:
    """Marker dictionary and the list of markers of the site."""

    dictionary: str = "DICT_4X4_50"
    """OpenCV predefined dictionary name (cv2.aruco.DICT_*)."""
    list: tuple[Marker, ...] = ()
    """Every marker of the site; detections of other ids are reported and ignored."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class Pair:
    """Two markers glued on either side of a crack."""

    id: str = Field(min_length=1)
    """Name, e.g. "27-20"."""
    markers: tuple[int, int]
    """(reference marker id, moving marker id)."""
    crack: str | None = None
    """Id of the crack the pair spans (`Crack.id`); without one (or without its
    polyline) the opening is measured along the line between the two markers."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class Crack:
    """A crack under watch."""

    id: str = Field(min_length=1)
    """Name, e.g. "C1"."""
    name: str = ""
    """Plain-language label."""
    kind: CrackKind = "through"
    """"through": a crack splitting the wall (watched by marker pairs);
    "hairline": a fine crack whose width is measured from close-ups."""
    polyline: tuple[tuple[float, float, float], ...] = ()
    """Points along the crack on the surface, metres, site frame (optional)."""
    width_limit_mm: float | None = Field(default=None, gt=0)
    """Width above which the crack is in alert (e.g. 0.3)."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class Sensor:
    """A sensor fixed on the structure, with readings in a CSV file."""

    id: str = Field(min_length=1)
    """Name, e.g. "TH1"."""
    kind: SensorKind
    """What it measures."""
    position: tuple[float, float, float]
    """Metres, site frame."""
    csv: str
    """Readings, path relative to the site folder; first column ISO timestamp,
    then one column per quantity, header row with units in brackets, e.g.
    `time,temperature [°C],humidity [%]`."""
    crack: str | None = None
    """Crack the sensor watches (crackmeters)."""
    silent_after_hours: float | None = Field(default=None, gt=0)
    """Longer than this without a reading (until the monitor runs) gives the sensor
    the status "no data" (None: not checked)."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class Thresholds:
    """Alert limits (docs/monitoring.md). The fixed limits and the rate limits apply
    to every series, seasonal or not; the seasonal residual is judged once a year
    of data gives a seasonal model. Each limit is judged with the measure's σ at
    `alert_confidence`."""

    opening_watch_mm: float = Field(default=0.5, gt=0)
    """Change of opening against the reference epoch that puts a pair on watch."""
    opening_alert_mm: float = Field(default=1.0, gt=0)
    """Change of opening that raises an alert."""
    rotation_alert_deg: float = Field(default=0.1, gt=0)
    """Change of relative rotation that raises an alert."""
    width_alert_mm: float = Field(default=0.3, gt=0)
    """Fine-crack width that raises an alert (design limit)."""
    seasonal_sigma: float = Field(default=4.5, gt=0)
    """Residual, in standard deviations of the seasonal model, that raises an alert
    (4.5: chosen on simulated monthly series, docs/bench/monitoring.md)."""
    rate_alert_mm_per_year: float = Field(default=0.1, gt=0)
    """Rate of opening (or widening) over the last year that raises an alert, and
    the rise of that rate over the years before (acceleration) that does."""
    rate_alert_deg_per_year: float = Field(default=0.05, gt=0)
    """Rate of rotation or tilt that raises an alert (and its rise, likewise)."""
    alert_confidence: float = Field(default=0.99, gt=0.5, lt=1)
    """One-sided confidence at which a limit must be exceeded to raise an alert;
    beyond a limit only within the uncertainty is a watch."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class EmailTarget:
    """An e-mail notification target (SMTP). Credentials come from the environment
    variables named here, never from site.toml."""

    host: str = Field(min_length=1)
    """SMTP server."""
    port: int = Field(default=587, gt=0, lt=65536)
    starttls: bool = True
    """Upgrade the connection with STARTTLS (port 587); False for a local relay."""
    sender: str = Field(min_length=3)
    """From address."""
    to: tuple[str, ...] = Field(min_length=1)
    """Recipients."""
    username_env: str | None = None
    """Environment variable holding the SMTP user name (None: no login)."""
    password_env: str | None = None
    """Environment variable holding the SMTP password."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class WebhookTarget:
    """A webhook notification target: a JSON POST per event."""

    url: str = Field(pattern=r"^https?://")
    """Endpoint (put no secret in it: use `token_env`)."""
    token_env: str | None = None
    """Environment variable holding a token sent as ``Authorization: Bearer``."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class Notify:
    """Who is told when an alert starts or ends (docs/monitoring.md)."""

    email: tuple[EmailTarget, ...] = ()
    webhook: tuple[WebhookTarget, ...] = ()
    include_watch: bool = False
    """Notify watch episodes too (default: alerts only)."""
    max_age_days: float = Field(default=30.0, gt=0)
    """Events older than this before the newest value of their series are not sent
    (a first configuration does not mail the whole history)."""
    attempts: int = Field(default=3, ge=1, le=10)
    """Tries per event and target in one run; a failed event is tried again next run."""
    retry_delay_s: float = Field(default=2.0, ge=0)
    """Pause between tries."""
    timeout_s: float = Field(default=10.0, gt=0)


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class TourStop:
    """A saved viewpoint of the public guided tour."""

    title: str
    text: str = ""
    position: tuple[float, float, float]
    """Camera position, metres, site frame."""
    look_at: tuple[float, float, float]
    """Point looked at, metres, site frame."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class TourText:
    """One tour stop's title and text in another language."""

    title: str
    text: str = ""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class Translation:
    """The public texts of `site.toml` in one more language: `[i18n.<code>]`, the code an
    ISO 639-1 language (`it`). What is left out shows in the original (the fixed words
    of the viewer are its own catalogue, `viewer/i18n.py`)."""

    name: str | None = None
    """The site's name."""
    description: str | None = None
    """The public description."""
    tour: tuple[TourText, ...] = ()
    """The `[[tour]]` stops' titles and texts, in the same order (`[[i18n.it.tour]]`)."""
    cracks: dict[str, str] = dataclasses.field(default_factory=dict)
    """Crack id → its name (`[i18n.it.cracks]`, `C1 = "Lesione principale"`)."""


@dataclass(frozen=True, kw_only=True, config=_STRICT)
class SiteConfig:
    """Everything in `site.toml`."""

    site: Site
    cameras: tuple[Camera, ...] = ()
    markers: Markers = dataclasses.field(default_factory=Markers)
    pairs: tuple[Pair, ...] = ()
    cracks: tuple[Crack, ...] = ()
    sensors: tuple[Sensor, ...] = ()
    thresholds: Thresholds = dataclasses.field(default_factory=Thresholds)
    notify: Notify = dataclasses.field(default_factory=Notify)
    tour: tuple[TourStop, ...] = ()
    i18n: dict[str, Translation] = dataclasses.field(default_factory=dict)
    """The public texts in more languages, by language code (`[i18n.it]`)."""

    def __post_init__(self) -> None:
        ids = [m.id for m in self.markers.list]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"markers.list: duplicate marker id(s) {dup}")
        for i, m in enumerate(self.markers.list):
            if m.surveyed_corners is not None and len(m.surveyed_corners) != 4:
                raise ValueError(f"markers.list.{i}.surveyed_corners: expected 4 corners")
        known_cracks = {c.id for c in self.cracks}
        for i, p in enumerate(self.pairs):
            for mid in p.markers:
                if mid not in ids:
                    raise ValueError(f"pairs.{i}.markers: marker id {mid} is not in markers.list")
            if p.crack is not None and p.crack not in known_cracks:
                raise ValueError(f"pairs.{i}.crack: no crack with id {p.crack!r}")
        for code, tr in self.i18n.items():
            if not (len(code) == 2 and code.isascii() and code.isalpha() and code.islower()):
                raise ValueError(f"i18n.{code}: expected a two-letter language code (it, fr)")
            if len(tr.tour) > len(self.tour):
                raise ValueError(
                    f"i18n.{code}.tour: {len(tr.tour)} stops, but [[tour]] has {len(self.tour)}"
                )
            for cid in tr.cracks:
                if cid not in known_cracks:
                    raise ValueError(f"i18n.{code}.cracks: no crack with id {cid!r}")
        if self.site.reference_epoch is not None:
            try:
                dt.date.fromisoformat(self.site.reference_epoch)
            except ValueError as e:
                raise ValueError(
                    f"site.reference_epoch: {self.site.reference_epoch!r} is not an ISO date"
                ) from e

    def marker(self, marker_id: int) -> Marker | None:
        return next((m for m in self.markers.list if m.id == marker_id), None)


_ADAPTER = TypeAdapter(SiteConfig)


def _format_validation_error(path: Path, e: ValidationError) -> str:
    lines = []
    for err in e.errors():
        loc = ".".join(str(p) for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        lines.append(f"{loc}: {msg}" if loc else msg)
    return f"{path}: invalid site configuration: " + "; ".join(lines)


def parse_config(data: dict[str, Any], *, source: Path = Path("site.toml")) -> SiteConfig:
    try:
        return _ADAPTER.validate_python(data)
    except ValidationError as e:
        raise UserError(_format_validation_error(source, e)) from None


def load_config(path: Path) -> SiteConfig:
    """Read and validate a `site.toml`; raises `UserError` naming the bad field."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{path}: no site configuration here (is this a site folder?)") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise UserError(f"{path}: not valid TOML: {e}") from None
    return parse_config(data, source=path)


def _drop_none(obj: Any) -> Any:
    """Without None values, nor empty lists (an inline `pairs = []` would make the
    `[[pairs]]` blocks a user appends invalid TOML)."""
    if isinstance(obj, dict):
        return {
            k: _drop_none(v)
            for k, v in obj.items()
            if v is not None and not (isinstance(v, list | tuple) and not v)
        }
    if isinstance(obj, list | tuple):
        return [_drop_none(v) for v in obj]
    return obj


def _toml_tables(prefix: str, obj: dict[str, Any]) -> list[str]:
    """TOML of one table: its plain values, then its tables, then its arrays of tables
    as `[[prefix.key]]` blocks (never inline, so that more can be appended by hand)."""

    def is_aot(v: Any) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    plain = {k: v for k, v in obj.items() if not isinstance(v, dict) and not is_aot(v)}
    out = [tomli_w.dumps(plain).rstrip()] if plain else []
    for k, v in obj.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and v:
            out += ["", f"[{key}]", *_toml_tables(key, v)]
        elif is_aot(v):
            for item in v:
                out += ["", f"[[{key}]]", *_toml_tables(key, item)]
    return out


def config_to_toml(cfg: SiteConfig) -> str:
    data = dataclasses.asdict(cfg)
    if cfg.notify == Notify():
        del data["notify"]  # no targets: no section
    if not cfg.i18n:
        del data["i18n"]
    return "\n".join(_toml_tables("", _drop_none(data))).lstrip() + "\n"


def save_config(cfg: SiteConfig, path: Path) -> None:
    from fortezza.io import atomic_write_text

    atomic_write_text(path, config_to_toml(cfg))
