"""Alembic environment: run with the connection `store.open_store` hands over.

`config.attributes["connection"]` is set by `overlays.monitoring.store.migrate`; for
the alembic command line (developers writing a new revision) the URL comes from
`sqlalchemy.url`.
"""

from alembic import context
from sqlalchemy import create_engine

from overlays.monitoring.models import Base

config = context.config
target_metadata = Base.metadata


def _run(connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=connection.dialect.name == "sqlite",
    )
    with context.begin_transaction():
        context.run_migrations()


connection = config.attributes.get("connection")
if connection is not None:
    _run(connection)
else:
    url = config.get_main_option("sqlalchemy.url")
    if url is None:
        raise RuntimeError("alembic: no connection handed over and no sqlalchemy.url set")
    engine = create_engine(url)
    with engine.begin() as conn:
        _run(conn)
