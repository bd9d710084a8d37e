"""The viser web viewer and its static export. Reads the site folder; never
imports `reconstruct`."""
