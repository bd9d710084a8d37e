"""Fortezza: 3D documentation and structural monitoring of architectural heritage."""

__version__ = "0.1.0"
