"""Site frame (local East-North-Up, metres) ↔ WGS84, exactly (no flat-earth shortcut).

The site frame is ENU at `GeodeticOrigin` (latitude, longitude, ellipsoidal altitude).
ENU → ECEF is a rotation and a translation; ECEF → geodetic uses Bowring's
iteration (sub-millimetre after three rounds at any altitude a drone flies).
"""

from __future__ import annotations

import math

import numpy as np

from fortezza.config import GeodeticOrigin

WGS84_A = 6378137.0
WGS84_F = 1 / 298.257223563
WGS84_E2 = WGS84_F * (2 - WGS84_F)


def geodetic_to_ecef(lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
    """(3,) ECEF metres of a WGS84 position."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = WGS84_A / math.sqrt(1 - WGS84_E2 * math.sin(lat) ** 2)
    return np.array(
        [
            (n + alt_m) * math.cos(lat) * math.cos(lon),
            (n + alt_m) * math.cos(lat) * math.sin(lon),
            (n * (1 - WGS84_E2) + alt_m) * math.sin(lat),
        ]
    )


def ecef_to_geodetic(p: np.ndarray) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m) of an ECEF point."""
    x, y, z = (float(v) for v in p)
    lon = math.atan2(y, x)
    r = math.hypot(x, y)
    lat = math.atan2(z, r * (1 - WGS84_E2))
    for _ in range(5):
        n = WGS84_A / math.sqrt(1 - WGS84_E2 * math.sin(lat) ** 2)
        alt = r / math.cos(lat) - n
        lat = math.atan2(z, r * (1 - WGS84_E2 * n / (n + alt)))
    n = WGS84_A / math.sqrt(1 - WGS84_E2 * math.sin(lat) ** 2)
    alt = r / math.cos(lat) - n
    return math.degrees(lat), math.degrees(lon), alt


def R_ecef_enu(lat_deg: float, lon_deg: float) -> np.ndarray:
    """3×3 rotation taking ENU vectors to ECEF (columns: east, north, up)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sl, cl, sp, cp = math.sin(lon), math.cos(lon), math.sin(lat), math.cos(lat)
    return np.array([[-sl, -sp * cl, cp * cl], [cl, -sp * sl, cp * sl], [0.0, cp, sp]])


def site_to_wgs84(origin: GeodeticOrigin, p_site_m) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, ellipsoidal alt_m) of a site-frame point (ENU metres)."""
    o = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    return ecef_to_geodetic(
        o + R_ecef_enu(origin.lat_deg, origin.lon_deg) @ np.asarray(p_site_m, float)
    )


def wgs84_to_site(
    origin: GeodeticOrigin, lat_deg: float, lon_deg: float, alt_m: float
) -> np.ndarray:
    """(3,) site-frame ENU metres of a WGS84 position."""
    o = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.alt_m)
    d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - o
    return R_ecef_enu(origin.lat_deg, origin.lon_deg).T @ d
