"""``evoworld world generate|report|ceiling``: thin click wrappers over :mod:`household`, :mod:`worlds`
and :mod:`world_report` (and :mod:`ceiling`).

Wire with ``("evoworld_build.cli_world", "world_group")`` in ``cli.SUBCOMMANDS``.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from . import config
from .errors import UsageError


def _common(f):
    f = click.option("--days", type=int, default=None, help="Days to generate (default: manifests/build days, 90).")(f)
    f = click.option("--seed", type=int, default=None,
                     help="Root seed (default: the public development seed of manifests/build/default.json).")(f)
    f = click.option("--priors", "priors_path", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                     default=None, help="Priors document (default: manifests/priors/priors.json, else fitted now).")(f)
    f = click.option("--shift", type=click.Choice(["none", "phase", "return_delay", "destination", "combined"]),
                     default="none", show_default=True, help="Behaviour-shift variant from the shift day on.")(f)
    return click.argument("scene_id", required=False)(f)


def _generate(scene_id, seed, days, priors_path, shift):
    from . import household, params, worlds

    seed = int(seed if seed is not None else params.value("build/default", "dev_root_seed"))
    days = int(days if days is not None else params.value("build/default", "days"))
    if days < 1:
        msg = f"--days must be >= 1, found {days}"
        raise UsageError(msg)
    inp = household.load_inputs(scene_id, priors_path)
    profile = household.draw_household(inp.priors, inp.space, root_seed=seed, scene_id=inp.scene_id)
    pw = worlds.generate(profile, inp.space, inp.priors, root_seed=seed, days=days,
                         shift=worlds.ShiftSpec.from_definitions(shift))
    return inp, pw


@click.group("world")
def world_group() -> None:
    """Household and paired static/routine/random worlds."""


@world_group.command("generate")
@_common
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder (default: <output dir>/scenes/<scene>/worlds[-<shift>]).")
def generate_cmd(scene_id, seed, days, priors_path, shift, out) -> None:
    """Generate the household profile, resident stays and the three paired worlds."""
    from . import worlds

    inp, pw = _generate(scene_id, seed, days, priors_path, shift)
    out = out or config.output_dir() / "scenes" / inp.scene_id / ("worlds" if shift == "none" else f"worlds-{shift}")
    paths = worlds.write_worlds(pw, out)
    click.echo(f"{inp.scene_id}: {len(pw.profile.residents)} residents, {len(pw.profile.objects)} objects, {pw.days} days; "
               f"events static/routine/random = {len(pw.worlds['static'].events)}/{len(pw.worlds['routine'].events)}/"
               f"{len(pw.worlds['random'].events)}")
    click.echo(f"  inputs: {inp.notes['space']}; priors {inp.notes['priors']}")
    for path in paths.values():
        click.echo(f"  wrote {path}")


@world_group.command("report")
@_common
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for report.json and the heatmap PNG (default: <output dir>/scenes/<scene>/world_report).")
@click.option("--grounding/--no-grounding", default=True, show_default=True,
              help="Compare activity durations with the real ARAS traces (reads sources/aras).")
@click.option("--shift-diagnostic/--no-shift-diagnostic", "with_shift", default=False, show_default=True,
              help="Also regenerate under each behaviour shift and score the time-of-day predictor.")
def report_cmd(scene_id, seed, days, priors_path, shift, out, grounding, with_shift) -> None:
    """Print the realized statistics, fairness, learnability, grounding and parameter provenance.

    The worlds are regenerated from the same inputs and seed (generation is deterministic and
    takes seconds), so the report always describes exactly what `world generate` writes.
    """
    from . import world_report
    from .parquet_io import atomic_write_json

    inp, pw = _generate(scene_id, seed, days, priors_path, shift)
    out = out or config.output_dir() / "scenes" / inp.scene_id / "world_report"
    rep = world_report.build_report(pw, out_dir=out, with_grounding=grounding, with_shift=with_shift)
    rep["inputs"] = inp.notes
    from audits import behaviour

    rep["audits"] = behaviour.run([pw])
    atomic_write_json(out / "report.json", json.loads(json.dumps(rep, default=_jsonable)))
    click.echo(world_report.format_report(rep))
    click.echo("behavioural audits:")
    for row in rep["audits"]:
        click.echo(f"  {'pass' if row['passed'] else 'FAIL'}  {row['check']:32s} value {row['value']}  "
                   f"threshold {row['threshold']}  {row['detail'][:150]}")
    click.echo(f"inputs: {inp.notes['space']}; priors {inp.notes['priors']}")
    click.echo(f"wrote {out / 'report.json'}")


@world_group.command("ceiling")
@click.option("--build", "build", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Build folder (build-scene --out, or one scene folder in it).")
@click.option("--json", "json_out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also write the report here (private: it is computed from the true world states).")
def ceiling_cmd(build: Path, json_out: Path | None) -> None:
    """How far any belief could beat Last Seen in each world of a build (reads private truth).

    Scores Last Seen, a clock table fitted on the world's truth and next-state knowledge on
    the build's N1-N4 episodes, and prints the routine - random sequence gap: with a small gap
    the paired-world SR pattern has little room to show on this build.
    """
    from . import ceiling
    from .parquet_io import atomic_write_json

    rep = ceiling.ceiling(build)
    click.echo(ceiling.format_ceiling(rep))
    if json_out is not None:
        atomic_write_json(json_out, rep)
        click.echo(f"wrote {json_out}")


def _jsonable(x):
    import numpy as np

    if isinstance(x, np.integer | np.floating):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
