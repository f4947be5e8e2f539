"""Alembic environment of the results database (``uncle_bench/results/migrations``).

:class:`uncle_bench.results.store.ResultStore` runs the migrations itself on open, through the
connection it passes in ``config.attributes["connection"]``. A developer adding a revision uses
the ``alembic`` command with ``-x url=sqlite:///some.sqlite`` (autogenerate compares the database
with :data:`uncle_bench.results.store.Base.metadata`).
"""

from alembic import context
from sqlalchemy import create_engine

from uncle_bench.results.store import Base

config = context.config
connection = config.attributes.get("connection")


def _run(conn) -> None:
    context.configure(connection=conn, target_metadata=Base.metadata)
    with context.begin_transaction():
        context.run_migrations()


if connection is not None:
    _run(connection)
else:
    url = context.get_x_argument(as_dictionary=True).get("url") or config.get_main_option(
        "sqlalchemy.url")
    if not url:
        raise SystemExit("pass the database: alembic -x url=sqlite:///PATH ...")
    with create_engine(url).begin() as conn:
        _run(conn)
