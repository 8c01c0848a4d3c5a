"""Paths and environment settings, in one place so tests can monkeypatch them.

Environment variables:
- ``EVOWORLD_SHARED``: the shared data folder (real sources and scenes); default ``<repo>/../shared``.
- ``EVOWORLD_CACHE``: the stage cache; default ``<repo>/.cache/evoworld``.
- ``EVOWORLD_OUT``: where builds are written; default ``<repo>/build``.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import SharedDataMissingError, UsageError, describe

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


def scene_build_dirs(build_dir: str | Path, tree: str, *, scene_id: str | None = None,
                     fix: str = "run `evoworld build-scene` first, or check the scene id") -> list[Path]:
    """Scene folders of a build that hold ``tree`` (``public`` or ``private``): the folder itself
    when it is one scene (``OUT/<scene>``), else its children (``OUT``); optionally one scene."""
    root = Path(build_dir)
    if not root.is_dir():
        raise UsageError(describe("build folder not found", file=root,
                                  fix="pass --build OUT (the build-scene --out folder)"))
    found = [root] if (root / tree).is_dir() else sorted(p for p in root.iterdir() if (p / tree).is_dir())
    if scene_id is not None:
        found = [p for p in found if p.name == scene_id]
    if not found:
        raise UsageError(describe(f"no scene build with a {tree} tree in this folder", file=root, record=scene_id,
                                  expected=f"OUT/<scene>/{tree}/<split>/<family>/part-*.parquet", found="none",
                                  fix=fix))
    return found
