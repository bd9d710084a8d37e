"""Marker maps per epoch, registration, pair distances, crack opening and rotation."""
