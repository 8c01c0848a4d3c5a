"""The CLI prints one line on errors, exits 1 (2 for usage errors), shows tracebacks with -v."""

from __future__ import annotations

from click.testing import CliRunner

from evoworld_build import cli
from evoworld_build.errors import SceneError, UsageError


@cli.main.command("_raise-scene-error", hidden=True)
def _boom() -> None:
    raise SceneError("house.json field 'rooms': expected a list, found 'x'")


@cli.main.command("_raise-usage-error", hidden=True)
def _usage() -> None:
    raise UsageError("unknown scene 'nope'; available: a, b")


def test_error_is_one_line_and_exit_1():
    result = CliRunner().invoke(cli.main, ["_raise-scene-error"])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert lines[0] == "error: house.json field 'rooms': expected a list, found 'x'"
    assert "Traceback" not in result.output


def test_usage_error_exits_2():
    result = CliRunner().invoke(cli.main, ["_raise-usage-error"])
    assert result.exit_code == 2 and "available: a, b" in result.output


def test_verbose_shows_the_traceback():
    result = CliRunner().invoke(cli.main, ["--verbose", "_raise-scene-error"])
    assert result.exit_code == 1
    assert isinstance(result.exception, SceneError)


def test_click_usage_errors_exit_2():
    result = CliRunner().invoke(cli.main, ["schemas", "show"])
    assert result.exit_code == 2


def test_schemas_list_and_show():
    runner = CliRunner()
    out = runner.invoke(cli.main, ["schemas", "list"]).output
    assert "episode_public" in out and "private" in out
    show = runner.invoke(cli.main, ["schemas", "show", "episode_private"])
    assert show.exit_code == 0 and "current_state" in show.output
    missing = runner.invoke(cli.main, ["schemas", "show", "nope"])
    assert missing.exit_code == 2 and "unknown schema 'nope'" in missing.output


def test_every_command_group_is_registered():
    import importlib

    for module, attr in cli.SUBCOMMANDS:
        command = getattr(importlib.import_module(module), attr)
        assert cli.main.commands[command.name] is command
