"""Shared fixtures: where the research data sets are (skip with a reason where absent)."""

from __future__ import annotations

import pytest

from facebooth.evaluate._data import datasets_root


@pytest.fixture(scope="session")
def datasets():
    """The read-only research data folder; the test is skipped when it is absent."""
    root = datasets_root()
    if root is None:
        pytest.skip(
            "research data sets not found (set FACEBOOTH_DATA or provide ../shared/datasets)"
        )
    return root


def require_dataset(root, name):
    """Return ``root / name``, skipping the test with a reason when it is missing."""
    path = root / name
    if not path.exists():
        pytest.skip(f"data set {name!r} not found under {root}")
    return path


@pytest.fixture(autouse=True, scope="session")
def _private_key_dir(tmp_path_factory):
    """Key files of test galleries go to a temporary folder, never the user's config folder.

    One folder for the whole session: galleries built once by module-scoped fixtures must
    find their key files in every test that uses them.
    """
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FACEBOOTH_KEY_DIR", str(tmp_path_factory.mktemp("keys")))
        mp.delenv("FACEBOOTH_MASTER_KEY", raising=False)
        yield


@pytest.fixture(autouse=True, scope="session")
def _private_cache_dir(tmp_path_factory):
    """The booth's caches (calibration look-up tables) go to a temporary folder too."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FACEBOOTH_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))
        yield
