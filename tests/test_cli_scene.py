"""``evoworld scene list|show|validate`` through click's CliRunner."""

from __future__ import annotations

import json
import shutil

from click.testing import CliRunner

from evoworld_build import catalog
from evoworld_build.cli_scene import scene_group


def _run(*args):
    return CliRunner().invoke(scene_group, list(args), catch_exceptions=False)


def test_list_prints_the_catalog_with_the_default():
    res = _run("list")
    assert res.exit_code == 0
    assert f"{catalog.default_scene_id()}" in res.output and "(default)" in res.output
    assert "64 scenes (54 release, 10 held out)" in res.output
    assert "0 release" in _run("list", "--split", "heldout").output


def test_show_prints_rooms_furniture_and_receptacle_counts(tmp_path):
    res = _run("show", "--work-dir", str(tmp_path))
    assert res.exit_code == 0, res.output
    out = res.output
    assert f"scene {catalog.default_scene_id()}" in out
    assert "rooms (" in out and "living_room" in out and "m^2" in out
    assert "furniture (" in out and "receptacles (" in out and "interior" in out
    assert "exclusions (0): none" in out


def test_validate_catalog_houses_and_a_real_dataset(tmp_path, scenes_root):
    res = _run("validate", "--work-dir", str(tmp_path), "evo-house-000", "evo-heldout-000")
    assert res.exit_code == 0 and "2/2 scenes valid" in res.output
    root = scenes_root / "habitat-sim-test-assets" / "test_assets" / "dataset_tests" / "dataset_0"
    res = _run("validate", "--scene-root", str(root), "--all")
    assert res.exit_code == 0 and "ok   dataset_test_scene" in res.output
    res = _run("list", "--scene-root", str(root))
    assert "dataset_test_scene" in res.output


def test_validate_reports_exclusions_and_fails_on_broken_scenes(tmp_path, scenes_root):
    src = scenes_root / "habitat-sim-test-assets" / "test_assets" / "dataset_tests" / "dataset_0"
    root = tmp_path / "ds"
    shutil.copytree(src, root)
    cfg = root / "objects" / "dataset_test_object1.object_config.json"
    doc = json.loads(cfg.read_text())
    doc["user_defined"] = {"receptacle_aabb_far": {"position": [9, 9, 9], "scale": [0.1, 0.1, 0.1]}}
    cfg.write_text(json.dumps(doc))
    res = _run("validate", "--scene-root", str(root), "--all", "--verbose-exclusions")
    assert res.exit_code == 0
    assert "receptacle:outside_parent" in res.output and "excluded receptacle" in res.output
    res = CliRunner().invoke(scene_group, ["validate", "--scene-root", str(root), "--all", "--strict"])
    assert res.exit_code != 0 and "FAIL dataset_test_scene" in res.output
    cfg.write_text("{ not json")
    res = CliRunner().invoke(scene_group, ["validate", "--scene-root", str(root), "--all"])
    # the dataset itself cannot be indexed: a SceneError (the top-level CLI prints it as one line)
    assert res.exit_code != 0
    assert "malformed JSON" in str(res.exception) and "dataset_test_object1.object_config.json:1" in str(res.exception)


def test_unknown_scene_fails_with_one_line(tmp_path):
    res = CliRunner().invoke(scene_group, ["show", "no-such-house", "--work-dir", str(tmp_path)])
    assert res.exit_code != 0 and "unknown scene id" in str(res.exception)
