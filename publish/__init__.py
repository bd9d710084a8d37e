"""Publishing a site: georeferenced exports (LAS/LAZ, E57, PLY, OBJ in a projected CRS)
and OGC 3D Tiles."""
