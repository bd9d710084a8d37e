"""Drawable overlays: plain objects with `install(server)` that add themselves to a
viser server (cracks, marker pairs, sensors, pilot viewpoints)."""
