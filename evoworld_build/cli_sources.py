"""``evoworld sources list|ingest|stats|accounting``: thin wrappers over the source library.

Wire into the CLI with ``("evoworld_build.cli_sources", "sources_group")`` in
``evoworld_build.cli.SUBCOMMANDS``. Every command takes ``--source NAME`` (repeatable;
default all registered adapters) and ``--strict`` (stop at the first malformed row).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import click

import adapters

from . import accounting as acc
from . import config

_SOURCE = click.option("--source", "sources", multiple=True, metavar="NAME",
                       help="Source adapter to run (repeatable); default: every registered one.")
_STRICT = click.option("--strict", is_flag=True, help="Stop at the first malformed row instead of quarantining it.")


def _names(sources: tuple[str, ...]) -> list[str]:
    for name in sources:
        adapters.get(name)  # unknown names raise UnknownAdapterError (one line, exit 1)
    return list(sources) or adapters.names()


def _echo_run(run: acc.SourceRun, manifest: dict) -> None:
    if run.status != "present":
        click.echo(f"{run.name}: {run.status} ({run.reason})")
        return
    kinds = ", ".join(f"{k} {n:,}" for k, n in manifest["events_by_kind"].items())
    click.echo(f"{run.name}: {manifest['n_std']:,} events from {len(manifest['files'])} files "
               f"({manifest['n_raw']:,} {manifest['raw_unit']}); {kinds}")
    click.echo(acc.format_quarantine(manifest))


@click.group("sources")
def sources_group() -> None:
    """Source datasets: adapters, normalized events, accounting and priors."""


@sources_group.command("list")
def list_cmd() -> None:
    """Registered adapters, their folders and whether their files are present."""
    root = config.sources_root()
    for name in adapters.names():
        try:
            adapter = adapters.get(name)
        except ImportError as exc:
            click.echo(f"{name:<12} unavailable  adapter cannot be imported: {exc}")
            continue
        folder = root / adapter.folder
        found = adapter.discover(folder) if folder.is_dir() else []
        state = f"present ({len(found)} files)" if found else "absent"
        click.echo(f"{name:<12} {state:<20} sources/{adapter.folder:<12} {adapter.role}")


@sources_group.command("ingest")
@_SOURCE
@_STRICT
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder (default: the build folder); writes <out>/sources/<name>/events.parquet.")
def ingest_cmd(sources: tuple[str, ...], strict: bool, out: Path | None) -> None:
    """Normalize sources into source_event Parquet files; print counts and quarantine."""
    from .parquet_io import write_table

    out = out if out is not None else config.output_dir()
    for name in _names(sources):
        run = acc.run_source(name, strict=strict)
        manifest = acc.source_manifest(run, None)
        _echo_run(run, manifest)
        if run.result is not None:
            path = write_table(run.result.table, out / "sources" / name / "events.parquet",
                               schema="source_event", tree="internal")
            click.echo(f"  wrote {path}")


@sources_group.command("stats")
@_SOURCE
@_STRICT
@click.option("--top", default=10, show_default=True, help="Unmapped terms to show per vocabulary kind.")
def stats_cmd(sources: tuple[str, ...], strict: bool, top: int) -> None:
    """Events per kind, raw counts, quarantine and the most frequent unmapped terms."""
    for name in _names(sources):
        run = acc.run_source(name, strict=strict)
        manifest = acc.source_manifest(run, None)
        _echo_run(run, manifest)
        for kind, terms in manifest["unmapped"].items():
            common = Counter(terms).most_common(top)
            shown = ", ".join(f"{t} ({n:,})" for t, n in common)
            click.echo(f"  unmapped {kind}: {len(terms):,} distinct; {shown}")


@sources_group.command("accounting")
@_SOURCE
@_STRICT
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for sources/<name>.json, sources/accounting.json and priors/priors.json "
                   "(default: the repository's manifests/).")
def accounting_cmd(sources: tuple[str, ...], strict: bool, out: Path | None) -> None:
    """Ingest, fit the household priors and print the paper's source table for what is present."""
    from .priors import write_priors

    out = out if out is not None else config.MANIFESTS_DIR
    runs, fit, manifests = acc.accounting(_names(sources), strict=strict)
    for name, run in runs.items():
        if run.status == "present":
            click.echo(acc.format_quarantine(manifests[name]))
    click.echo(acc.format_table(manifests))
    written = acc.write_manifests(manifests, out / "sources")
    written.append(write_priors(fit, out / "priors" / "priors.json"))
    fitted = sum(1 for p in fit.doc["parameters"].values() if p["status"] == "fitted")
    click.echo(f"priors: {fitted} of {len(fit.doc['parameters'])} parameters fitted, the rest authored fallbacks")
    for path in written:
        click.echo(f"  wrote {path}")
