"""Site frame (local East-North-Up, metres) ↔ WGS84, with PROJ (pyproj).

The site frame is ENU at `GeodeticOrigin` (latitude, longitude, ellipsoidal
altitude). PROJ's pipeline ``cart`` (geodetic → ECEF) then ``topocentric`` (ECEF →
ENU at the origin) is exact: no flat-earth shortcut. Altitudes here are ellipsoidal
(WGS84); `formats` says which reference each flight file uses.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from pyproj import Transformer

from fortezza.config import GeodeticOrigin


@lru_cache(maxsize=16)
def _enu(lat_deg: float, lon_deg: float, alt_m: float) -> Transformer:
    # Input order (lat, lon, h) in degrees/metres; output ENU metres.
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=axisswap +order=2,1 "
        "+step +proj=unitconvert +xy_in=deg +xy_out=rad "
        "+step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={lat_deg!r} +lon_0={lon_deg!r} "
        f"+h_0={alt_m!r}"
    )


def _transformer(origin: GeodeticOrigin) -> Transformer:
    return _enu(float(origin.lat_deg), float(origin.lon_deg), float(origin.alt_m))


def site_to_wgs84(
    origin: GeodeticOrigin, p_site_m: Sequence[float] | np.ndarray
) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, ellipsoidal alt_m) of a site-frame point (ENU metres)."""
    x, y, z = (float(v) for v in np.asarray(p_site_m, dtype=float))
    lat, lon, alt = _transformer(origin).transform(x, y, z, direction="INVERSE")
    return float(lat), float(lon), float(alt)


def wgs84_to_site(
    origin: GeodeticOrigin, lat_deg: float, lon_deg: float, alt_m: float
) -> np.ndarray:
    """(3,) site-frame ENU metres of a WGS84 position (ellipsoidal altitude)."""
    return np.array(_transformer(origin).transform(lat_deg, lon_deg, alt_m), dtype=float)
