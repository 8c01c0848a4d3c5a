"""End to end: `evoworld build-scene` on the built-in default house, as `make build-scene` runs it."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from evoworld_build import catalog, cli


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    base = tmp_path_factory.mktemp("build")
    scene = catalog.default_scene_id()
    args = ["build-scene", scene, "--out", str(base / "out"), "--cache", str(base / "cache")]
    first = CliRunner().invoke(cli.main, args)
    assert first.exit_code == 0, first.output
    second = CliRunner().invoke(cli.main, args)
    assert second.exit_code == 0, second.output
    return base, scene, first, second


def test_report_lists_every_stage(built):
    base, scene, first, _ = built
    report = json.loads((base / "out" / scene / "build_report.json").read_text())
    assert set(report["stages"]) >= {"scene", "scene_index"}
    assert report["stages"]["scene_index"]["slots"] > 0
    assert "build report for" in first.output


def test_rerun_is_all_cache_hits(built):
    base, scene, _, _ = built
    log = json.loads((base / "out" / scene / "run_log.json").read_text())
    assert {s["cache"] for s in log["stages"]} == {"hit"}


def test_map_png_is_written(built):
    base, scene, _, _ = built
    png = base / "out" / scene / "stages" / "scene_index" / f"{scene}_map.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unknown_scene_is_a_usage_error():
    result = CliRunner().invoke(cli.main, ["build-scene", "no-such-house"])
    assert result.exit_code == 2 and "unknown scene 'no-such-house'" in result.output
    assert catalog.default_scene_id() in result.output


def test_missing_scene_lists_the_scenes():
    result = CliRunner().invoke(cli.main, ["build-scene"])
    assert result.exit_code == 2 and catalog.default_scene_id() in result.output
