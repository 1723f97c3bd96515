"""Gallery fixtures for these tests: see :mod:`tests.gallery_db._backends`."""

from tests.gallery_db import _backends

_postgres_admin = _backends._postgres_admin
db_url = _backends.db_url
gallery = _backends.gallery
