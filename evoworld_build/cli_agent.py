"""``evoworld agent fit``: fit the reference agent's belief model (thin wrapper over
:func:`evoworld_build.belief.fit_from_build`).

Wire with ``("evoworld_build.cli_agent", "agent_group")`` in ``cli.SUBCOMMANDS``.
"""

from __future__ import annotations

import json
from pathlib import Path

import click


@click.group("agent")
def agent_group() -> None:
    """The reference belief/filter agent: fit its model (then run agents/reference.py)."""


@agent_group.command("fit")
@click.option("--build", "build", required=True, type=click.Path(path_type=Path),
              help="Build folder (build-scene --out, or one scene folder in it). Only public/ is read.")
@click.option("--scene", "scene_id", default=None, help="Fit on this scene only (default: every scene).")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Model file to write (JSON).")
def fit_command(build: Path, scene_id: str | None, out: Path) -> None:
    """Fit rho, the relocation mixture and K(dt) on train days, select smoothing on val days and
    fit the miss-rate calibrator on val observations; PUBLIC shards only."""
    from .belief import fit_from_build

    model = fit_from_build(build, scene_id)
    model.save(out)
    click.echo(json.dumps(model.meta, sort_keys=True, indent=2))
    click.echo(f"model: {out}")
    click.echo(f'run: python agents/reference.py --model {out} --variant full')
