"""One real build of the default house per test session, shared by the evaluator tests.

The build (``evoworld build-scene <default> --queries-per-day 2``) runs once per process
(memoized), whichever of tests/test_env.py and tests/test_evaluator.py asks first.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

from click.testing import CliRunner

from evoworld_build import catalog, cli
from tests.conftest import shared_stage_cache


@functools.cache
def built_scene() -> Path:
    """``OUT/<scene>`` of a fresh quick build (in a temporary folder kept for the session)."""
    base = Path(tempfile.mkdtemp(prefix="evoworld-eval-build-"))
    atexit.register(shutil.rmtree, base, ignore_errors=True)
    scene = catalog.default_scene_id()
    args = ["build-scene", scene, "--out", str(base / "out"), "--cache", str(shared_stage_cache()),
            "--queries-per-day", "2", "--no-solvability"]
    result = CliRunner().invoke(cli.main, args)
    assert result.exit_code == 0, result.output
    return base / "out" / scene
