"""``evoworld validate-solvability``: the oracle gate, baseline / reference scores, the paper's tables.

Thin wrapper over :func:`evoworld_build.solvability.validate`. Wire into
``evoworld_build/cli.py`` by adding ``("evoworld_build.cli_validate", "validate_solvability")``
to ``SUBCOMMANDS``.
"""

from __future__ import annotations

from pathlib import Path

import click


@click.command("validate-solvability")
@click.option("--build", "build", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Build folder (build-scene --out, or one scene folder in it). With >= 2 scenes in it the "
                   "prediction table adds leave-one-scene-out columns.")
@click.option("--split", default="test", show_default=True, type=click.Choice(["train", "val", "test"]),
              help="Split the agents and the prediction table are scored on (baselines are fitted on train).")
@click.option("--limit", type=click.IntRange(1, None), default=None,
              help="Agents: this many episodes per protocol, as whole paired groups (default from "
                   "manifests/baselines/baselines.json gate_sample_per_protocol).")
@click.option("--all-episodes", is_flag=True, help="Agents on every episode of the split (no sample).")
@click.option("--oracle-limit", type=click.IntRange(1, None), default=None,
              help="Oracle on a paired sample per protocol instead of every retained episode (quick checks).")
@click.option("--oracle-split", "oracle_splits", multiple=True, type=click.Choice(["train", "val", "test"]),
              help="Splits the oracle gate covers (repeatable; default every split).")
@click.option("--methods", default=None,
              help="Comma-separated methods to run (default all: uniform, last_seen, object_frequency, "
                   "time_frequency, markov, instance_hotspot, history_role, reference, reference_<variant>).")
@click.option("--no-reference", is_flag=True, help="Skip the reference agent even when it is available.")
@click.option("--seed-file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Secret root seed of the build (releases); default: the development seed.")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Report folder (private: per-episode logs name true states).")
def validate_solvability(build: Path, split: str, limit: int | None, all_episodes: bool, oracle_limit: int | None,
                         oracle_splits: tuple[str, ...], methods: str | None, no_reference: bool,
                         seed_file: Path | None, out: Path) -> None:
    """Oracle gate (exit 1 unless Oracle Current State solves every retained episode) and tables."""
    from . import solvability

    seed = None
    if seed_file is not None:
        from .cli_build import read_seed

        seed = read_seed(seed_file)
    per_protocol = None if all_episodes else (limit or solvability.gate_sample_default())
    report = solvability.validate(build, out, split=split, limit=per_protocol, root_seed=seed,
                                  oracle_splits=list(oracle_splits) or None, oracle_limit=oracle_limit,
                                  methods=[m.strip() for m in methods.split(",")] if methods else None,
                                  with_reference=not no_reference, echo=click.echo)
    click.echo((out / "solvability.md").read_text(encoding="utf-8"))
    click.echo(f"report: {out / 'solvability.json'}")
    solvability.require_gate(report, out)
