"""The ``evoworld`` command line: thin click wrappers over the library.

Any :class:`~evoworld_build.errors.EvoWorldError` is printed as one line and exits 1
(2 for usage errors such as an unknown scene); ``--verbose`` shows the traceback.
Progress bars live here only.
"""

from __future__ import annotations

import importlib
import logging
import sys

import click

from . import __version__
from .errors import EvoWorldError, UsageError

#: Command groups contributed by other modules: (module, attribute). Literal, no discovery.
SUBCOMMANDS: tuple[tuple[str, str], ...] = (
    ("evoworld_build.cli_schemas", "schemas_group"),
    ("evoworld_build.cli_build", "build_scene"),
    ("evoworld_build.cli_scene", "scene_group"),
    ("evoworld_build.cli_sources", "sources_group"),
    ("evoworld_build.cli_patrol", "patrol_group"),
    ("evoworld_build.cli_world", "world_group"),
    ("evoworld_build.cli_evaluate", "evaluate"),
    ("evoworld_build.cli_release", "audit_command"),
    ("evoworld_build.cli_release", "release_group"),
    ("evoworld_build.cli_release", "review_group"),
    ("evoworld_build.cli_export", "export_command"),
    ("evoworld_build.cli_agent", "agent_group"),
    ("evoworld_build.cli_validate", "validate_solvability"),
)


class EvoWorldGroup(click.Group):
    """Turns library errors into one line and an exit code instead of a traceback."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except EvoWorldError as exc:
            if ctx.obj and ctx.obj.get("verbose"):
                raise
            click.echo(f"error: {exc}", err=True)
            if not (ctx.obj and ctx.obj.get("verbose")):
                click.echo("(run with --verbose to see the full traceback)", err=True)
            ctx.exit(2 if isinstance(exc, UsageError) else 1)


@click.group(cls=EvoWorldGroup)
@click.option("--verbose", "-v", is_flag=True, help="Show tracebacks and debug logs.")
@click.version_option(__version__, prog_name="evoworld")
@click.pass_context
def main(ctx: click.Context, verbose: bool) -> None:
    """Build, audit, publish and score EvoWorld-Bench."""
    ctx.ensure_object(dict)
    ctx.obj["verbose"] = verbose
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


#: Commands attached to a group defined elsewhere: (group module, group, module, command).
GROUP_EXTENSIONS: tuple[tuple[str, str, str, str], ...] = (
    ("evoworld_build.cli_scene", "scene_group", "evoworld_build.cli_replay", "prepare_command"),
    ("evoworld_build.cli_scene", "scene_group", "evoworld_build.cli_replay", "render_command"),
)


def _register() -> None:
    for module, attr in SUBCOMMANDS:
        main.add_command(getattr(importlib.import_module(module), attr))
    for group_module, group, module, attr in GROUP_EXTENSIONS:
        target = getattr(importlib.import_module(group_module), group)
        target.add_command(getattr(importlib.import_module(module), attr))


_register()

if __name__ == "__main__":  # pragma: no cover
    main()
