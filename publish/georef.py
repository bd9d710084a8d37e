"""Site frame ↔ a projected coordinate reference system (CRS) of the user's choice.

The site frame is East-North-Up at `site.origin` (WGS84, `fortezza.config.GeodeticOrigin`);
`overlays.missions.geodesy` takes it to ECEF exactly, and pyproj takes ECEF to the
chosen CRS (an EPSG code such as ``EPSG:32632``, UTM 32N, or a WKT). Heights are
WGS84 ellipsoidal heights: a geoid model would need grids that are not shipped here,
so a CRS with a vertical component is refused rather than silently approximated.

A map projection is not affine, but over a site (≤ a few hundred metres) it is
affine to well under a millimetre; `GeorefTransform` writes that affine map, fitted
on the site's extent, with its largest error measured on a denser grid, so that a
GIS user can apply it without Fortezza. The files themselves are written through the
exact transform, point by point.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyproj
from pyproj.exceptions import CRSError

from fortezza.config import GeodeticOrigin
from fortezza.errors import UserError
from fortezza.io import atomic_write_json, read_json
from fortezza.site import SiteFolder

logger = logging.getLogger(__name__)

GEOREFERENCED_SOURCES = frozenset({"markers+survey", "markers+gps", "gps", "gcps+wgs84"})
"""`model/transform.json` sources whose site frame is ENU at `site.origin`."""

FORMAT = "fortezza-georef"
VERSION = 1
OFFSET_ROUND_M = 1000.0
"""Offsets are whole kilometres: readable, and coordinates minus the offset stay below
a few km, where float32 (PLY, E57's points) still resolves 0.5 mm."""


def T_ecef_site(origin: GeodeticOrigin) -> np.ndarray:
    """4×4: site frame (ENU at `origin`, metres) → ECEF (EPSG:4978), metres: the
    origin's ECEF position (pyproj) and the ENU axes there (columns east, north, up)."""
    to_ecef = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    lat, lon = np.radians(origin.lat_deg), np.radians(origin.lon_deg)
    sl, cl, sp, cp = np.sin(lon), np.cos(lon), np.sin(lat), np.cos(lat)
    T = np.eye(4)
    T[:3, :3] = [[-sl, -sp * cl, cp * cl], [cl, -sp * sl, cp * sl], [0.0, cp, sp]]
    T[:3, 3] = to_ecef.transform(origin.lon_deg, origin.lat_deg, origin.alt_m)
    return T


def parse_crs(code: str) -> pyproj.CRS:
    """A 2D projected CRS from an EPSG code (``EPSG:32632`` or ``32632``) or a WKT;
    raises `UserError` naming what is wrong."""
    text = str(code).strip()
    try:
        crs = (
            pyproj.CRS.from_epsg(int(text)) if text.isdigit() else pyproj.CRS.from_user_input(text)
        )
    except (CRSError, ValueError) as e:
        raise UserError(
            f"--crs {code!r}: not a coordinate reference system pyproj knows ({e})"
        ) from None
    if crs.is_compound or crs.is_vertical or len(crs.axis_info) != 2:
        raise UserError(
            f"--crs {code!r} ({crs.name}): give a 2D projected CRS; heights are written as "
            "WGS84 ellipsoidal heights (no geoid grids here to make them orthometric)"
        )
    if not crs.is_projected:
        raise UserError(
            f"--crs {code!r} ({crs.name}) is not a projected CRS (metres east/north), "
            "e.g. EPSG:32632 (WGS 84 / UTM zone 32N)"
        )
    return crs


def crs_label(crs: pyproj.CRS) -> str:
    """``EPSG:32632`` where the CRS has an EPSG code, else its name."""
    code = crs.to_epsg()
    return f"EPSG:{code}" if code is not None else crs.name


@dataclass(frozen=True)
class SiteCRS:
    """The exact map between the site frame and `crs`, through the site's origin."""

    origin: GeodeticOrigin
    crs: pyproj.CRS

    @functools.cached_property
    def _fwd(self) -> pyproj.Transformer:
        return pyproj.Transformer.from_crs("EPSG:4978", self.crs.to_3d(), always_xy=True)

    @functools.cached_property
    def _inv(self) -> pyproj.Transformer:
        return pyproj.Transformer.from_crs(self.crs.to_3d(), "EPSG:4978", always_xy=True)

    @functools.cached_property
    def _ecef(self) -> tuple[np.ndarray, np.ndarray]:
        T = T_ecef_site(self.origin)
        return T[:3, 3], T[:3, :3]

    def site_to_crs(self, p_site_m: np.ndarray) -> np.ndarray:
        """(N, 3) easting, northing, ellipsoidal height (m) of (N, 3) site-frame points."""
        o, R = self._ecef
        X = np.atleast_2d(np.asarray(p_site_m, np.float64)) @ R.T + o
        e, n, h = self._fwd.transform(X[:, 0], X[:, 1], X[:, 2])
        out = np.column_stack([e, n, h])
        if not np.isfinite(out).all():
            raise UserError(
                f"{crs_label(self.crs)}: the site (origin {o}) lies outside this CRS's area"
            )
        return out

    def crs_to_site(self, q: np.ndarray) -> np.ndarray:
        """Inverse of `site_to_crs`: (N, 3) site-frame metres."""
        o, R = self._ecef
        q = np.atleast_2d(np.asarray(q, np.float64))
        x, y, z = self._inv.transform(q[:, 0], q[:, 1], q[:, 2])
        return (np.column_stack([x, y, z]) - o) @ R

    def offset(self) -> np.ndarray:
        """(3,) a round offset near the site origin, metres in the CRS (height 0)."""
        e, n, _ = self.site_to_crs(np.zeros(3))[0]
        return np.array([np.round(e / OFFSET_ROUND_M), np.round(n / OFFSET_ROUND_M), 0.0]) * (
            OFFSET_ROUND_M
        )


@dataclass(frozen=True, kw_only=True)
class GeorefTransform:
    """What `georef.json` holds: the site frame ↔ CRS map, for tools without Fortezza.

    `A_crs_site` (3×4): ``x_crs = A[:, :3] @ x_site + A[:, 3]`` (easting, northing,
    ellipsoidal height), least-squares over `extent_site_m`; `max_affine_error_m`:
    its largest distance to the exact transform on a 9×9×9 grid over that extent.
    `offset_crs_m`: subtracted from the coordinates of the files that say so."""

    crs: str
    crs_wkt: str
    origin: GeodeticOrigin
    extent_site_m: tuple[tuple[float, float, float], tuple[float, float, float]]
    A_crs_site: tuple[tuple[float, ...], ...]
    max_affine_error_m: float
    offset_crs_m: tuple[float, float, float]
    scale_factor: float
    """Point scale factor of the projection at the origin (distances on the map / on
    the ground)."""
    convergence_deg: float
    """Meridian convergence at the origin: angle from the CRS's grid north to true
    north, degrees."""

    def apply(self, p_site_m: np.ndarray) -> np.ndarray:
        A = np.asarray(self.A_crs_site)
        return np.atleast_2d(p_site_m) @ A[:, :3].T + A[:, 3]

    def invert(self, q_crs_m: np.ndarray) -> np.ndarray:
        A = np.asarray(self.A_crs_site)
        return (np.atleast_2d(q_crs_m) - A[:, 3]) @ np.linalg.inv(A[:, :3]).T


def fit_transform(sc: SiteCRS, extent_site_m: np.ndarray, offset: np.ndarray) -> GeorefTransform:
    """The affine approximation of `sc` over `extent_site_m` ((2, 3) min, max)."""
    lo, hi = np.asarray(extent_site_m, float)
    pad = np.maximum(hi - lo, 1.0) * 0.05
    lo, hi = lo - pad, hi + pad

    def grid(n: int) -> np.ndarray:
        axes = [np.linspace(lo[k], hi[k], n) for k in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)

    P = grid(5)
    Q = sc.site_to_crs(P)
    M = np.column_stack([P, np.ones(len(P))])
    A = np.linalg.lstsq(M, Q, rcond=None)[0].T  # (3, 4)
    P9 = grid(9)
    err = np.linalg.norm(np.column_stack([P9, np.ones(len(P9))]) @ A.T - sc.site_to_crs(P9), axis=1)
    o = sc.origin
    f = pyproj.Proj(sc.crs).get_factors(o.lon_deg, o.lat_deg)
    return GeorefTransform(
        crs=crs_label(sc.crs),
        crs_wkt=sc.crs.to_wkt(),
        origin=o,
        extent_site_m=(tuple(map(float, lo)), tuple(map(float, hi))),  # type: ignore[arg-type]
        A_crs_site=tuple(tuple(float(v) for v in row) for row in A),
        max_affine_error_m=float(err.max()),
        offset_crs_m=tuple(float(v) for v in offset),  # type: ignore[arg-type]
        scale_factor=float(f.meridional_scale),
        convergence_deg=float(f.meridian_convergence),
    )


def write_transform(path: Path, t: GeorefTransform) -> None:
    """`georef.json`: the site frame ↔ CRS transform (format version inside)."""
    body: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "crs": t.crs,
        "crs_wkt": t.crs_wkt,
        "heights": "WGS84 ellipsoidal, metres",
        "origin": {
            "lat_deg": t.origin.lat_deg,
            "lon_deg": t.origin.lon_deg,
            "alt_m": t.origin.alt_m,
        },
        "site_frame": "East-North-Up at origin, metres",
        "extent_site_m": t.extent_site_m,
        "A_crs_site": t.A_crs_site,
        "A_note": "x_crs = A[:, :3] @ x_site + A[:, 3] (easting, northing, height)",
        "max_affine_error_m": t.max_affine_error_m,
        "offset_crs_m": t.offset_crs_m,
        "offset_note": "subtracted from the coordinates of the PLY, OBJ and E57 points",
        "scale_factor": t.scale_factor,
        "convergence_deg": t.convergence_deg,
    }
    atomic_write_json(path, body)


def load_transform(path: Path) -> GeorefTransform:
    d = read_json(path)
    if d.get("format") != FORMAT or d.get("version") != VERSION:
        raise UserError(f"{path}: not a {FORMAT} v{VERSION} file")
    return GeorefTransform(
        crs=d["crs"],
        crs_wkt=d["crs_wkt"],
        origin=GeodeticOrigin(**d["origin"]),
        extent_site_m=tuple(map(tuple, d["extent_site_m"])),  # type: ignore[arg-type]
        A_crs_site=tuple(map(tuple, d["A_crs_site"])),
        max_affine_error_m=d["max_affine_error_m"],
        offset_crs_m=tuple(d["offset_crs_m"]),
        scale_factor=d["scale_factor"],
        convergence_deg=d["convergence_deg"],
    )


def georeferenced_origin(site: SiteFolder) -> GeodeticOrigin:
    """The site's origin, once the model is known to be in ENU at it; else `UserError`."""
    cfg = site.load_config()
    if cfg.site.origin is None:
        raise UserError(
            f"{site.config_path}: no [site.origin] (latitude, longitude, altitude): the site "
            "frame is local and cannot be georeferenced; add the origin and rebuild the model"
        )
    from reconstruct.io import load_scale_info

    tpath = site.model_dir / "transform.json"
    if not tpath.is_file():
        raise UserError(f"{tpath}: no model yet; run `fortezza reconstruct {site.root}` first")
    source = load_scale_info(site).source
    if source not in GEOREFERENCED_SOURCES:
        raise UserError(
            f"{tpath}: the model's frame is {source!r}, not tied to the site's origin "
            f"(needs one of {', '.join(sorted(GEOREFERENCED_SOURCES))}: surveyed marker "
            "corners or the photos' GPS); it cannot be placed in a CRS"
        )
    return cfg.site.origin
