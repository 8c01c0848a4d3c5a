"""``evoworld audit`` and ``evoworld release`` (build, verify): thin wrappers over
:mod:`audits.runner` and :mod:`evoworld_build.release`."""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any

import click

from . import catalog, config, executors, pipeline, release, scale
from .cli_build import read_seed
from .errors import AuditError, SceneError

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
                 queries_per_day: int | None, executor: Any = None) -> list[release.SceneBuild]:
    """Build, publish and audit each scene under ``staging`` (as ``evoworld build-scene``
    does, plus the scene's audit); raises SceneError when a scene fails."""
    builds, failed, _ = executors.build_scenes(scene_ids, root_seed=root_seed, cache=cache or config.cache_dir(),
                                               staging=staging, queries_per_day=queries_per_day,
                                               executor=executor or executors.LocalExecutor(1))
    if failed:
        raise SceneError("; ".join(f"scene {k} failed: {v}" for k, v in sorted(failed.items())))
    return builds


def _progress_bar(scene_ids: list[str]):
    """One bar over every scene's stages and audit, then the release steps; with time left."""
    from tqdm import tqdm

    per_scene = len(pipeline.build_scene_stages(external=False)) + 1
    done: dict[str, int] = {}
    bar = tqdm(total=len(scene_ids) * per_scene + len(RELEASE_STEPS), desc="release", unit="step",
               dynamic_ncols=True)

    def on_progress(sid: str, step: str) -> None:
        n = per_scene - done.get(sid, 0) if step == "cached" else 1
        done[sid] = done.get(sid, 0) + n
        bar.set_postfix_str(f"{sid} {step}")
        bar.update(n)

    def on_done(outcome) -> None:
        rest = per_scene - done.get(outcome.scene_id, 0)  # a failed scene skips its remaining steps
        if rest > 0:
            done[outcome.scene_id] = per_scene
            bar.update(rest)
        if not outcome.ok:
            bar.write(f"scene {outcome.scene_id} FAILED: {outcome.reason}")

    def on_step(step: str) -> None:
        bar.set_postfix_str(step)
        bar.update(1)

    return bar, on_progress, on_done, on_step


#: The release steps after the scenes (one bar tick each; see release.make_release).
RELEASE_STEPS = ("scene audits", "shards", "scene products", "release audit", "card and checksums")


def _scene_ids(scenes: tuple[str, ...], manifest: Path | None) -> list[str]:
    if scenes and manifest:
        raise click.UsageError("give scenes with --scene or with --scenes-manifest, not both")
    if manifest is not None:
        return scale.load_scene_manifest(manifest)
    return list(scenes) or [catalog.default_scene_id()]


@click.group("release", invoke_without_command=True)
@click.option("--version", "version", default=None, help="Release version MAJOR.MINOR.PATCH.")
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Folder to write the release into.")
@click.option("--scene", "scenes", multiple=True, help="Scene ids (repeatable; default: the default house).")
@click.option("--scenes-manifest", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="JSON file listing the scenes (e.g. manifests/release/paper_scale.json: the 54-scene release).")
@click.option("--seed-file", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              envvar="EVOWORLD_SEED_FILE", help=SEED_HELP)
@click.option("--cache", type=click.Path(path_type=Path), default=None, help="Stage cache folder.")
@click.option("--queries-per-day", type=click.IntRange(1, 1000), default=None,
              help="Query groups per scene-day (default from manifests/tasks/tasks.json).")
@click.option("--executor", type=click.Choice(list(executors.EXECUTORS)), default="local", show_default=True,
              help="Where scenes are built: a local process pool, or Ray.")
@click.option("--workers", type=click.IntRange(1, 4096), default=None,
              help="Scenes built at once (default: CPU count; for Ray: no cap, or the local Ray's CPUs).")
@click.option("--address", default=None, help="Ray cluster to use (e.g. auto or head:6379; default: start a "
                                              "local Ray for the run). Only with --executor ray.")
@click.option("--staging", type=click.Path(path_type=Path), default=None,
              help="Folder for built scenes (default OUT/.staging-<name>-<version>); a rerun resumes from it.")
@click.option("--keep-staging", is_flag=True, help="Keep the staging folder after a successful release.")
@click.option("--solvability/--no-solvability", default=False, show_default=True,
              help="Run the solvability gate over the built scenes before the merge (Oracle Current State on every "
                   "retained test episode; reference agent and baselines on a paired sample) and put its tables in "
                   "the dataset card; the release fails if the gate does. `make release` turns it on.")
@click.pass_context
def release_group(ctx: click.Context, version: str | None, out: Path | None, scenes: tuple[str, ...],
                  scenes_manifest: Path | None, seed_file: Path | None, cache: Path | None,
                  queries_per_day: int | None, executor: str, workers: int | None, address: str | None,
                  staging: Path | None, keep_staging: bool, solvability: bool) -> None:
    """Build, audit and write a versioned release: evoworld release --version X.Y.Z --out DIR.

    Scenes are built in parallel (one unit = one scene and its three worlds), each audited
    once; a build killed at any point resumes when rerun with the same arguments and ends
    with the same bytes. A scene that fails is reported with its reason and left out.
    """
    if ctx.invoked_subcommand is not None:
        return
    if version is None or out is None:
        raise click.UsageError("evoworld release needs --version X.Y.Z and --out DIR (or a subcommand: verify)")
    release.check_version(version)
    root_seed = _seed(seed_file)
    release.check_release_seed(root_seed)
    scene_ids = _scene_ids(scenes, scenes_manifest)
    ex = executors.make_executor(executor, workers=workers, address=address)
    out.mkdir(parents=True, exist_ok=True)
    public_dir, _ = release.folder_names(out, version)
    staging = staging or out / f".staging-{public_dir.name}"
    start = time.perf_counter()
    # one run per release folder, and per staging folder, at a time
    with release.release_lock(out, public_dir), release.staging_lock(staging):
        bar, on_progress, on_done, on_step = _progress_bar(scene_ids)
        try:
            builds, failed, outcomes = executors.build_scenes(
                scene_ids, root_seed=root_seed, cache=cache or config.cache_dir(), staging=staging,
                queries_per_day=queries_per_day, executor=ex, on_progress=on_progress, on_done=on_done)
            report = None
            if solvability and builds:
                bar.write("solvability gate over the built scenes ...")
                report = release.release_solvability(builds, staging / "_solvability", root_seed=root_seed,
                                                     echo=bar.write)
            res = release.make_release(version, out, builds, root_seed=root_seed, echo=bar.write,
                                       failed_scenes=failed, on_step=on_step, workers=ex.workers,
                                       solvability=report)
        finally:
            bar.close()
        if not keep_staging:
            shutil.rmtree(staging, ignore_errors=True)
    click.echo(f"release {version}: {res.public_dir} (private bundle: {res.private_dir}) "
               f"in {time.perf_counter() - start:.0f} s")
    for cfg, by_split in sorted(res.sizes.items()):
        click.echo(f"  {cfg:8s} " + "  ".join(f"{s}={n}" for s, n in sorted(by_split.items())))
    click.echo(f"  excluded before release: {len(res.excluded)} episodes; audit passed: {res.audit_passed}")
    ok = [o.summary for o in outcomes if o.ok]
    changes = {v: sum(s["state_changes"].get(v, 0) for s in ok) for v in ("routine", "random")}
    tasks = sum(n for cfg, by in res.sizes.items() if cfg != release.HISTORY for n in by.values())
    click.echo(f"  {len(ok)} scenes, {sum(s['days'] for s in ok)} scene-days, state changes (world events) "
               f"routine {changes['routine']} / random {changes['random']}, {tasks} tasks")
    for sid, reason in sorted(res.failed_scenes.items()):
        click.echo(f"  WARNING: scene {sid} failed and is not in the release: {reason}")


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
