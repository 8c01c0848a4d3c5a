"""Paths and environment settings, in one place so tests can monkeypatch them.

Environment variables:
- ``EVOWORLD_SHARED``: the shared data folder (real sources and scenes); default ``<repo>/../shared``.
- ``EVOWORLD_CACHE``: the stage cache; default ``<repo>/.cache/evoworld``.
- ``EVOWORLD_OUT``: where builds are written; default ``<repo>/build``.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import SharedDataMissingError

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_DIR.parent
SCHEMAS_DIR = REPO_ROOT / "schemas"
MANIFESTS_DIR = REPO_ROOT / "manifests"
ADAPTERS_DIR = REPO_ROOT / "adapters"


def shared_root(required: bool = True) -> Path:
    """The ``shared`` folder beside the repository (or ``$EVOWORLD_SHARED``).

    Raises :class:`SharedDataMissingError` with the paths tried when it is absent and
    ``required`` is true; tests rely on that message instead of skipping silently.
    """
    env = os.environ.get("EVOWORLD_SHARED")
    path = Path(env) if env else REPO_ROOT.parent / "shared"
    if not path.is_dir() and required:
        msg = (
            f"shared data folder not found at {path} "
            f"({'from $EVOWORLD_SHARED' if env else 'expected beside the repository'}). "
            "Fix: clone the project next to its shared/ folder or set EVOWORLD_SHARED."
        )
        raise SharedDataMissingError(msg)
    return path


def sources_root() -> Path:
    """``shared/sources``: the real human-activity dataset files."""
    return shared_root() / "sources"


def scenes_root() -> Path:
    """``shared/scenes``: real habitat/HSSD scene files for reader tests."""
    return shared_root() / "scenes"


def cache_dir() -> Path:
    """Stage cache folder (content-addressed)."""
    return Path(os.environ.get("EVOWORLD_CACHE", REPO_ROOT / ".cache" / "evoworld"))


def output_dir() -> Path:
    """Default build output folder."""
    return Path(os.environ.get("EVOWORLD_OUT", REPO_ROOT / "build"))
