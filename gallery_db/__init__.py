"""The gallery store: SQLAlchemy 2 models, a repository API, Alembic migrations.

SQLite by default, PostgreSQL for several booths.
"""

__all__: list[str] = []
