"""Reinspection viewpoints over anomalous areas and flight plans (QGroundControl .plan)."""
