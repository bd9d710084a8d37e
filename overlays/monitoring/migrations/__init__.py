"""Alembic migrations of the monitoring store, run by `store.open_store` on open."""
