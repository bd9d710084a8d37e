"""The overlays as a georeferenced layer: cracks, marker pairs and sensors as GeoJSON
(RFC 7946: longitude, latitude, WGS84 ellipsoidal height in metres), each with its
latest status and figures, for a 3D Tiles export or any GIS.

Cracks are drawn where site.toml's `polyline` puts them; a pair at the midpoint of
its two markers (latest epoch that measured them); a sensor at its `position`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fortezza.config import GeodeticOrigin
from overlays.missions.geodesy import site_to_wgs84
from viewer.data import SiteData


def _lonlath(origin: GeodeticOrigin, p_site_m: Any) -> list[float]:
    lat, lon, h = site_to_wgs84(origin, np.asarray(p_site_m, float))
    return [round(lon, 9), round(lat, 9), round(h, 4)]


def overlays_geojson(data: SiteData, origin: GeodeticOrigin) -> dict[str, Any]:
    """A FeatureCollection of every crack with a polyline, every measured pair and
    every sensor; `properties.kind` is crack, pair or sensor."""
    feats: list[dict[str, Any]] = []
    for c in data.cfg.cracks:
        if len(c.polyline) < 2:
            continue
        w = data.width_state(c.id, None)
        feats.append(
            {
                "type": "Feature",
                "geometry": {
                    "type": "LineString",
                    "coordinates": [_lonlath(origin, p) for p in c.polyline],
                },
                "properties": {
                    "kind": "crack",
                    "id": c.id,
                    "name": c.name,
                    "status": data.crack_status(c.id, None),
                    "max_width_mm": w.max_width_mm if w else None,
                },
            }
        )
    for p in data.cfg.pairs:
        s = data.pair_state(p.id, None)
        if s is None or s.T_site_ref is None or s.T_site_moving is None:
            continue
        mid = (s.T_site_ref[:3, 3] + s.T_site_moving[:3, 3]) / 2
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": _lonlath(origin, mid)},
                "properties": {
                    "kind": "pair",
                    "id": p.id,
                    "crack": p.crack,
                    "status": data.pair_status(p.id, None),
                    "epoch": s.epoch,
                    "distance_mm": s.distance_mm,
                    "opening_mm": s.opening_mm,
                },
            }
        )
    for sn in data.cfg.sensors:
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": _lonlath(origin, sn.position)},
                "properties": {
                    "kind": "sensor",
                    "id": sn.id,
                    "sensor_kind": sn.kind,
                    "status": data.sensor_status(sn.id, None),
                },
            }
        )
    return {"type": "FeatureCollection", "name": data.cfg.site.name, "features": feats}
