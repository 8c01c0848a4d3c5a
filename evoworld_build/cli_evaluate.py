"""``evoworld evaluate``: the private evaluator from the command line (thin wrapper).

Wire into ``evoworld_build/cli.py`` with ``main.add_command(evaluate)`` (import
``from .cli_evaluate import evaluate``).
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from .errors import UsageError


@click.command("evaluate")
@click.option("--split", required=True, type=click.Choice(["train", "val", "test"]), help="Split to score.")
@click.option("--agent", "agent", default=None, help='Agent program for N1-N5, e.g. "python my_agent.py".')
@click.option("--predictions", type=click.Path(path_type=Path), default=None,
              help="P-track prediction file (.parquet or .jsonl).")
@click.option("--build", "build", required=True, type=click.Path(path_type=Path),
              help="Build folder (build-scene --out, or one scene folder in it).")
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="Results folder.")
@click.option("--seed-file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Secret root seed of the build (releases); default: the development seed.")
@click.option("--limit", type=int, default=None, help="Only the first N episodes (by id) - for a quick check.")
@click.option("--time-limit", "time_limit", type=float, default=None,
              help="Per-episode agent wall-clock limit (s); default from manifests/evaluation.")
@click.option("--summarize-only", is_flag=True, help="Re-summarize a stopped agent run from --out without running.")
def evaluate(split: str, agent: str | None, predictions: Path | None, build: Path, out: Path,
             seed_file: Path | None, limit: int | None, time_limit: float | None, summarize_only: bool) -> None:
    """Score a submission privately: --predictions FILE (P track) or --agent "<command>" (N1-N5)."""
    from . import evaluator

    if (agent is None) == (predictions is None) and not summarize_only:
        msg = "give exactly one of --agent \"<command>\" (N1-N5) or --predictions FILE (P track)"
        raise UsageError(msg)
    if predictions is not None:
        res = evaluator.evaluate_predictions(build, split, predictions, out_dir=out)
        title = f"P track, {split}: {res['episodes']} episodes, {res['rows']} rows"
    elif summarize_only:
        res = evaluator.summarize_run(build, split, out, limit=limit)
        title = f"N1-N5, {split}: {res['completed']} of {res['total']} episodes completed"
    else:
        seed = None
        if seed_file is not None:
            from .cli_build import read_seed

            seed = read_seed(seed_file)
        res = evaluator.evaluate_agent(build, split, agent, out_dir=out, root_seed=seed, limit=limit,
                                       time_limit_s=time_limit)
        title = (f"N1-N5, {split}: {res['completed']} of {res['total']} episodes completed, "
                 f"agent failures {json.dumps(res['agent_failures'])}")
    click.echo(title)
    click.echo((out / "summary.md").read_text(encoding="utf-8") if (out / "summary.md").is_file() else "")
    click.echo(f"results: {out / 'summary.json'}")
