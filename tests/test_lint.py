"""No random draw escapes the seed tree: ruff's banned-api rule over the library code."""

from __future__ import annotations

import subprocess
import sys

from evoworld_build.config import REPO_ROOT

LIBRARY = ["evoworld_build", "adapters", "audits"]


def _ruff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", *args],
                          cwd=REPO_ROOT, capture_output=True, text=True, check=False)


def test_library_has_no_unseeded_randomness():
    result = _ruff("--select", "TID251", *LIBRARY)
    assert result.returncode == 0, result.stdout + result.stderr


def test_the_ban_catches_global_numpy_and_random(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import random\nimport numpy as np\nnp.random.seed(1)\nx = np.random.default_rng()\n")
    result = _ruff("--select", "TID251", "--config", str(REPO_ROOT / "pyproject.toml"), str(bad))
    assert result.returncode == 1
    for banned in ("`random`", "numpy.random.seed", "numpy.random.default_rng"):
        assert banned in result.stdout, result.stdout
