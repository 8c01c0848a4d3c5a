"""Shared fixtures. Tests that need the real data in ../shared fail (not skip) when it is missing."""

from __future__ import annotations

from pathlib import Path

import pytest

from evoworld_build import config


@pytest.fixture(scope="session")
def shared_root() -> Path:
    """The ``shared`` folder beside the repository; fails loudly when it is missing."""
    try:
        return config.shared_root()
    except FileNotFoundError as exc:
        pytest.fail(str(exc), pytrace=False)


@pytest.fixture(scope="session")
def sources_root(shared_root: Path) -> Path:
    return shared_root / "sources"


@pytest.fixture(scope="session")
def scenes_root(shared_root: Path) -> Path:
    return shared_root / "scenes"


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Every test gets its own stage cache and output folder, never the user's."""
    base = tmp_path_factory.mktemp("evoworld")
    monkeypatch.setenv("EVOWORLD_CACHE", str(base / "cache"))
    monkeypatch.setenv("EVOWORLD_OUT", str(base / "out"))
    monkeypatch.setenv("TQDM_DISABLE", "1")
