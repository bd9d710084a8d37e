"""The monitoring store (SQLite by default, PostgreSQL), sensors, seasonal baselines, alerts."""
