"""Shared fixtures. Tests that need the real data in ../shared fail (not skip) when it is missing."""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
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


@functools.cache
def shared_stage_cache() -> Path:
    """One stage cache for every test build of the session.

    Stages that do not depend on the root seed (scene, scene_index, priors) are then built
    once per session instead of once per test module. Removed when the session ends.
    """
    path = Path(tempfile.mkdtemp(prefix="evoworld-test-cache-"))
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path
