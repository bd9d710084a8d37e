"""Site frame ↔ WGS84 for the missions: `fortezza.geodesy` (moved there so that
`reconstruct` can place GCPs given in WGS84 too)."""

from fortezza.geodesy import site_to_wgs84, wgs84_to_site

__all__ = ["site_to_wgs84", "wgs84_to_site"]
