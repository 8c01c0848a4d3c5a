"""``evoworld export``: write a build in another layout (the paper's reference code's)."""

from __future__ import annotations

from pathlib import Path

import click

from .cli_build import read_seed


@click.command("export")
@click.argument("scene_out", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--layout", type=click.Choice(["reference"]), required=True,
              help="reference: the native JSONL layout and field names of the paper's code.")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Public export folder.")
@click.option("--private-out", type=click.Path(path_type=Path), default=None,
              help="Also write the evaluator rows here (must be outside --out).")
@click.option("--seed-file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="The build's secret root seed (default: the public development seed).")
def export_command(scene_out: Path, layout: str, out: Path, private_out: Path | None,
                   seed_file: Path | None) -> None:
    """Export SCENE_OUT (a build/<scene> folder) so reference-code agents can run on it."""
    from .export import export_reference

    del layout  # one layout for now; the option keeps the command extensible
    counts = export_reference(scene_out, out, root_seed=read_seed(seed_file), private_out=private_out)
    click.echo(f"exported {sum(counts.values())} episodes ({', '.join(f'{k} {v}' for k, v in counts.items())})"
               f" to {out}" + (f"; evaluator rows to {private_out}" if private_out else ""))
