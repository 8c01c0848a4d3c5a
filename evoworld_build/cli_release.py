"""``evoworld audit`` and ``evoworld release`` (build, verify): thin wrappers over
:mod:`audits.runner` and :mod:`evoworld_build.release`."""

from __future__ import annotations

import tempfile
from pathlib import Path

import click

from . import catalog, config, pipeline, release
from .cli_build import _known_scene, _publish_outputs, read_seed
from .errors import AuditError
from .stages import config_hash, run_pipeline

SEED_HELP = "File holding the secret root seed (default $EVOWORLD_SEED_FILE; else the public dev seed)."


def _seed(seed_file: Path | None) -> int:
    return read_seed(seed_file)


@click.command("audit")
@click.argument("path", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--seed-file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              envvar="EVOWORLD_SEED_FILE", help=SEED_HELP)
@click.option("--private", "private_dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
              default=None, help="Private evaluator bundle of a release (default: <release>-private).")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Where to write audit_manifest.parquet and audit_summary.json (default PATH/audit, or the "
                   "private bundle's audit/ for a release).")
@click.option("--check", "checks", multiple=True, help="Run only these checks or families (repeatable).")
@click.option("--review-log", "review_logs", multiple=True, type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Filled human review log(s) (evoworld review sample) to report (repeatable).")
def audit_command(path: Path, seed_file: Path | None, private_dir: Path | None, out: Path | None,
                  checks: tuple[str, ...], review_logs: tuple[Path, ...]) -> None:
    """Audit a built scene folder (<out>/<scene>) or a release folder; exit 1 on a blocking failure."""
    from audits import inputs, review, runner

    inp = inputs.load(path, _seed(seed_file), private_dir)
    report = runner.run(inp, list(checks) or None)
    runner.add_rows(report, review.review_rows(list(review_logs)) if review_logs else [])
    if out is None:
        out = (inp.private_root / "audit") if inp.private_root else (path / "audit" if inp.layout == "build"
                                                                    else path.with_name(path.name + "-audit"))
    written = runner.write_manifest(report, out)
    click.echo(runner.format_table(report))
    click.echo(f"manifest: {written['manifest']}")
    if not report.passed:
        names = ", ".join(s.check for s in report.blocking_failures)
        raise AuditError(f"blocking audit checks failed: {names} (see {written['manifest']})")


def build_scenes(scene_ids: list[str], *, root_seed: int, cache: Path | None, staging: Path,
                 queries_per_day: int | None) -> list[release.SceneBuild]:
    """Build each scene as ``evoworld build-scene`` does and publish it under ``staging``."""
    builds = []
    overrides = {"queries_per_scene_day": queries_per_day} if queries_per_day else None
    for sid in scene_ids:
        _known_scene(sid, None)
        cfg = pipeline.build_config(sid, external=False, task_overrides=overrides)
        result = run_pipeline(pipeline.build_scene_stages(external=False), config=cfg, root_seed=root_seed,
                              cache=cache or config.cache_dir(), external=pipeline.external_inputs(None))
        _publish_outputs(result.outputs, staging / sid)
        builds.append(release.SceneBuild(sid, staging / sid, config_hash(cfg)))
        click.echo(f"built {sid}")
    return builds


@click.group("release", invoke_without_command=True)
@click.option("--version", "version", default=None, help="Release version MAJOR.MINOR.PATCH.")
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Folder to write the release into.")
@click.option("--scene", "scenes", multiple=True, help="Scene ids (repeatable; default: the default house).")
@click.option("--seed-file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              envvar="EVOWORLD_SEED_FILE", help=SEED_HELP)
@click.option("--cache", type=click.Path(path_type=Path), default=None, help="Stage cache folder.")
@click.option("--queries-per-day", type=click.IntRange(1, 1000), default=None,
              help="Query groups per scene-day (default from manifests/tasks/tasks.json).")
@click.pass_context
def release_group(ctx: click.Context, version: str | None, out: Path | None, scenes: tuple[str, ...],
                  seed_file: Path | None, cache: Path | None, queries_per_day: int | None) -> None:
    """Build, audit and write a versioned release: evoworld release --version X.Y.Z --out DIR."""
    if ctx.invoked_subcommand is not None:
        return
    if version is None or out is None:
        raise click.UsageError("evoworld release needs --version X.Y.Z and --out DIR (or a subcommand: verify)")
    release.check_version(version)
    root_seed = _seed(seed_file)
    scene_ids = list(scenes) or [catalog.default_scene_id()]
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".staging-", dir=out) as tmp:
        builds = build_scenes(scene_ids, root_seed=root_seed, cache=cache, staging=Path(tmp),
                              queries_per_day=queries_per_day)
        res = release.make_release(version, out, builds, root_seed=root_seed, echo=click.echo)
    click.echo(f"release {version}: {res.public_dir} (private bundle: {res.private_dir})")
    for cfg, by_split in sorted(res.sizes.items()):
        click.echo(f"  {cfg:8s} " + "  ".join(f"{s}={n}" for s, n in sorted(by_split.items())))
    click.echo(f"  excluded before release: {len(res.excluded)} episodes; audit passed: {res.audit_passed}")


@release_group.command("verify")
@click.argument("folder", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--seed-file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              envvar="EVOWORLD_SEED_FILE", help=SEED_HELP)
@click.option("--private", "private_dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
              default=None, help="Private evaluator bundle (default: <folder>-private).")
def verify_command(folder: Path, seed_file: Path | None, private_dir: Path | None) -> None:
    """Re-check a release's checksums, schemas, Croissant metadata and every audit."""
    from audits import inputs, runner

    problems = release.verify_files(folder)
    for p in problems:
        click.echo(f"  file problem: {p}")
    inp = inputs.load_release(folder, private_dir or inputs.default_private_dir(folder), _seed(seed_file))
    report = runner.run(inp)
    click.echo(runner.format_table(report))
    if problems or not report.passed:
        names = ", ".join(s.check for s in report.blocking_failures)
        raise AuditError(f"release verify failed: {len(problems)} file problems; blocking audits failed: "
                         f"{names or 'none'}")
    click.echo(f"release {folder} verified: checksums, schemas, Croissant and audits pass")


@click.group("review")
def review_group() -> None:
    """Human spot checks of a stratified episode sample."""


@review_group.command("sample")
@click.argument("path", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--n", "n", type=click.IntRange(1, 10000), default=20, show_default=True, help="Items to sample.")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Folder for the review packet.")
@click.option("--seed-file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              envvar="EVOWORLD_SEED_FILE", help=SEED_HELP)
@click.option("--private", "private_dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
              default=None, help="Private evaluator bundle of a release (default: <release>-private).")
def review_sample_command(path: Path, n: int, out: Path, seed_file: Path | None, private_dir: Path | None) -> None:
    """Write review sheets (summary, map, history timeline, relocation causes) and a review log."""
    from audits import inputs, review

    log = review.write_packet(inputs.load(path, _seed(seed_file), private_dir), n, out)
    click.echo(f"review packet: {out} (fill in {log}, then `evoworld audit PATH --review-log {log}`)")
