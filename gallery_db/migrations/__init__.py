"""Alembic migrations of the gallery schema (run by ``facebooth db upgrade``)."""
