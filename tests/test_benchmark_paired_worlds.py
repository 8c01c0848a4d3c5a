"""benchmarks/paired_worlds.py's transition table on hand-made records with a known answer."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("paired_worlds", ROOT / "benchmarks" / "paired_worlds.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_by_transition_pools_households_per_world_and_class():
    pw = _module()

    def rec(e, world, ok):
        return {"episode_id": e, "world_variant": world, "success": ok}

    records = {("house", 0): {"ls": [rec("a", "routine", False), rec("b", "routine", True)],
                              "ref": [rec("a", "routine", True), rec("b", "routine", True)]},
               ("house", 1): {"ls": [rec("a", "routine", False)], "ref": [rec("a", "routine", False)]}}
    # the same episode id in two households is two episodes, each with its own class
    classes = {("house", 0): {"a": "changed", "b": "unchanged"}, ("house", 1): {"a": "changed"}}
    lines = pw.by_transition(records, classes, ["ls", "ref"])
    assert lines[2:] == ["| routine | changed | 2 | 0.0 | 50.0 | +50.0 |",
                         "| routine | unchanged | 1 | 100.0 | 100.0 | +0.0 |"]


def test_code_fingerprint_names_the_commit_and_changes_with_the_working_tree():
    import subprocess

    pw = _module()
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
    commit, dirty = pw.code_fingerprint().split()
    assert commit == head.stdout.strip() and len(dirty) == 16
