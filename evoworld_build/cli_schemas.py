"""``evoworld schemas ...``: inspect the record schemas and validate files against them."""

from __future__ import annotations

from pathlib import Path

import click

from . import parquet_io, schemas


@click.group("schemas")
def schemas_group() -> None:
    """List and check the JSON Schemas that define every record."""


@schemas_group.command("list")
def list_schemas() -> None:
    """Every schema with its version and column count by visibility."""
    for name in schemas.available():
        vis = schemas.visibility(name)
        counts = {v: sum(1 for x in vis.values() if x == v) for v in schemas.VISIBILITIES}
        summary = ", ".join(f"{n} {v}" for v, n in counts.items() if n)
        click.echo(f"{name:24s} v{schemas.schema_version(name):8s} {summary}")


@schemas_group.command("show")
@click.argument("name")
def show_schema(name: str) -> None:
    """Columns of schema NAME: arrow type, unit, visibility, description."""
    for col, spec in schemas.properties(name).items():
        unit = spec.get("x-unit", "")
        click.echo(f"{col:24s} {spec['x-arrow-type']:28s} {unit:4s} {spec['x-visibility']:9s} "
                   f"{spec['description']}")


@schemas_group.command("validate")
@click.argument("path", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--schema", "name", required=True, help="Schema name, e.g. episode_public.")
def validate_file(path: Path, name: str) -> None:
    """Check a Parquet or JSON file against schema NAME."""
    if path.suffix == ".parquet":
        # read_table checks the stamp and the type of every column present; a full
        # (private-tree) file must also have every column.
        table = parquet_io.read_table(path, schema=name)
        if parquet_io.file_stamp(path).get("tree") != "public":
            schemas.check_table(name, table, where=str(path))
        click.echo(f"{path}: {table.num_rows} rows match {name} v{schemas.schema_version(name)}")
    else:
        parquet_io.read_json(path, schema=name)
        click.echo(f"{path}: matches {name} v{schemas.schema_version(name)}")
