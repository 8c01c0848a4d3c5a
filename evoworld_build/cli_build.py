"""``evoworld build-scene``: run every stage for one scene, with a progress bar and a report."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import click

from audits import seed_leak

from . import __version__, catalog, config, params, pipeline, seeding
from .errors import ConfigError, LeakageError, UsageError
from .parquet_io import atomic_write_json, read_json
from .stages import StageRecord, config_hash, run_pipeline, write_run_log

#: Seeds below this are refused for builds: a short seed is found by trying them all.
MIN_ROOT_SEED = 10**6


def read_seed(seed_file: Path | None) -> int:
    """The root seed: from ``--seed-file`` (a release) or the public development seed."""
    if seed_file is None:
        return int(params.value("build/default", "dev_root_seed"))
    text = seed_file.read_text(encoding="utf-8").strip()
    if not text.isdigit() or int(text) < MIN_ROOT_SEED:
        msg = (f"{seed_file}: expected one integer >= {MIN_ROOT_SEED} (the secret root seed), "
               f"found {len(text)} characters that are not such a number")
        raise ConfigError(msg)
    return int(text)


def _frame_size(text: str) -> dict[str, int]:
    """``WxH`` -> {"width": W, "height": H} (the patrol stage's frame config)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--frame-size must look like 160x120 (width x height), found {text!r}") from None
    if w < 8 or h < 8:
        raise UsageError(f"--frame-size must be at least 8x8 pixels, found {text!r}")
    return {"width": w, "height": h}


def _known_scene(scene_id: str, scene_root: Path | None) -> None:
    if scene_root is not None:
        return
    ids = [e.scene_id for e in catalog.load_catalog()]
    if scene_id not in ids:
        msg = (f"unknown scene '{scene_id}'. Built-in scenes: {', '.join(ids)} "
               f"(default {catalog.default_scene_id()}); for your own hssd-hab pass --scene-root")
        raise UsageError(msg)


@click.command("build-scene")
@click.argument("scene_id", required=False)
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Output folder (default ./build).")
@click.option("--scene-root", type=click.Path(exists=True, path_type=Path), default=None,
              help="A habitat/HSSD scene dataset (hssd-hab) to read SCENE_ID from.")
@click.option("--seed-file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="File holding the secret root seed (releases).")
@click.option("--cache", type=click.Path(path_type=Path), default=None,
              help="Stage cache folder (default $EVOWORLD_CACHE or .cache/evoworld).")
@click.option("--queries-per-day", type=click.IntRange(1, 1000), default=None,
              help="Query groups per scene-day (default from manifests/tasks/tasks.json).")
@click.option("--frame-every", type=click.IntRange(min=0), default=0, show_default=True,
              help="Render a depth + instance frame at every N-th patrol view (0: none).")
@click.option("--frame-size", default="160x120", show_default=True, help="Frame width x height in pixels.")
@click.option("--solvability/--no-solvability", default=True, show_default=True,
              help="Run the solvability gate after the build (Oracle Current State on every retained test "
                   "episode; reference agent and baselines on a paired sample); the build fails if the gate does.")
def build_scene(scene_id: str | None, out: Path | None, scene_root: Path | None,
                seed_file: Path | None, cache: Path | None, queries_per_day: int | None,
                frame_every: int, frame_size: str, solvability: bool) -> None:
    """Build SCENE_ID end to end: every stage, cached, with a build report."""
    if scene_id is None:
        ids = " ".join(e.scene_id for e in catalog.load_catalog())
        msg = f"build-scene needs a SCENE_ID. Available: {ids} (default {catalog.default_scene_id()})"
        raise UsageError(msg)
    _known_scene(scene_id, scene_root)
    out = out or config.output_dir()
    root_seed = read_seed(seed_file)
    overrides = {"queries_per_scene_day": queries_per_day} if queries_per_day else None
    cfg = pipeline.build_config(scene_id, external=scene_root is not None, task_overrides=overrides)
    if frame_every:
        cfg["observation"]["frames"] = {"every": frame_every, **_frame_size(frame_size)}
    stages = pipeline.build_scene_stages(external=scene_root is not None)
    from tqdm import tqdm

    bar = tqdm(total=len(stages), desc=f"build {scene_id}", unit="stage")

    def progress(record: StageRecord) -> None:
        bar.set_postfix_str(f"{record.stage} ({record.cache})")
        bar.update(1)

    start = time.perf_counter()
    result = run_pipeline(stages, config=cfg, root_seed=root_seed,
                          cache=cache or config.cache_dir(),
                          external=pipeline.external_inputs(scene_root), on_stage=progress)
    bar.close()
    scene_out = Path(out) / scene_id
    write_run_log(result, scene_out / "run_log.json")
    report = {"scene_id": scene_id, "config_hash": config_hash(cfg),
              "seconds": round(time.perf_counter() - start, 3),
              "stages": {r.stage: {"cache": r.cache, "seconds": r.seconds, **r.counts}
                         for r in result.records},
              "outputs": {name: str(path) for name, path in result.outputs.items()}}
    episodes = read_json(result.outputs["episodes"] / "episodes_report.json")
    report["episodes"] = episodes
    _publish_outputs(result.outputs, scene_out)
    leaks = seed_leak.find_seed_anywhere(sorted((scene_out / "public").rglob("*.*")), root_seed)
    if leaks:
        msg = (f"the root seed can be read from public files: {leaks[:5]}. Nothing was released; "
               "report this as a bug (a private value reached the public tree)")
        raise LeakageError(msg)
    if solvability:
        from . import solvability as gate

        t0 = time.perf_counter()
        # the gate's invalid simulator episodes leave the build before the agents are scored
        report["solvability"] = gate.build_report_section(scene_out, root_seed=root_seed, echo=click.echo)
        report["solvability_seconds"] = round(time.perf_counter() - t0, 3)
    atomic_write_json(scene_out / "build_report.json", report)
    atomic_write_json(scene_out / "build_manifest.json", build_manifest(scene_id, cfg, root_seed, result),
                      schema="build_manifest")
    _echo_report(report, result.records, scene_out)
    if solvability:
        gate.require_build_section(report["solvability"])


def build_manifest(scene_id: str, cfg: dict, root_seed: int, result) -> dict:
    """The private record of a build: the seed (secret), its salt, config and run log."""
    return {"schema": "build_manifest", "code_version": __version__, "root_seed": root_seed,
            "seed_salt": seeding.commitment_salt(root_seed),
            "seed_commitment": seeding.public_seed_commitment(root_seed),
            "config": cfg, "config_hash": config_hash(cfg), "scenes": [scene_id],
            "stages": result.log_dict()["stages"]}


def _echo_report(report: dict, records: list[StageRecord], scene_out: Path) -> None:
    click.echo(f"build report for {report['scene_id']} ({report['seconds']} s):")
    for r in records:
        counts = ", ".join(f"{k}={v}" for k, v in r.counts.items())
        click.echo(f"  {r.stage:12s} {r.cache:4s} {r.seconds:8.2f} s  {counts}")
    eps = report["episodes"]
    by_split: dict[str, dict[str, int]] = {}
    for key, n in eps["episodes"].items():
        family, split = key.split("/")
        by_split.setdefault(family, {})[split] = n
    click.echo("  episodes by protocol and split (train / val / test):")
    for family in sorted(by_split):
        row = by_split[family]
        click.echo(f"    {family:4s} {row.get('train', 0):7d} {row.get('val', 0):7d} {row.get('test', 0):7d}")
    click.echo(f"  query groups: {eps['queries_sampled']} sampled, {eps['groups_kept']} kept; rejected by reason:")
    for reason, n in eps["rejections"].items():
        click.echo(f"    {reason}: {n}")
    _echo_solvability(report.get("solvability"))
    click.echo(f"outputs in {scene_out} (public/, private/, build_report.json, run_log.json; "
               "build_manifest.json holds the secret seed: keep it private)")



def _echo_solvability(section: dict | None) -> None:
    """The gate's verdict and the paired-world SR of each method (build_report.json has the rest)."""
    from .solvability import format_gain

    if not section:
        return
    g = section["gate"]
    click.echo(f"  solvability gate: {'passed' if g['passed'] else 'FAILED'}: the oracle solved {g['solved']} of "
               f"{g['episodes']} episodes ({g['scope']})")
    if g.get("unsolvable_removed"):
        click.echo(f"  {g['unsolvable_removed']} episodes no agent can solve (invalid simulator episodes) were "
                   f"removed with their pair groups: {g['episodes_removed']} episodes")
    for row in section.get("paired_worlds", []):
        sr = " / ".join("-" if row.get(f"{v}_sr_pct") is None else f"{row[f'{v}_sr_pct']:.1f}"
                        for v in ("static", "routine", "random"))
        click.echo(f"    {row['label'][:40]:40s} SR static / routine / random: {sr}")
    gains = section.get("paired_gains") or {}
    for row in gains.get("rows", []):
        click.echo(f"    {row['label'][:40]:40s} gain over {gains['gain_reference']} routine / random: "
                   f"{format_gain(row['routine'])} / {format_gain(row['random'])}; "
                   f"routine - random {format_gain(row['routine_minus_random'])}")


def _publish_outputs(outputs: dict[str, Path], scene_out: Path) -> None:
    """Copy the shard trees out of the cache; link each stage's cached folder for inspection."""
    for tree in ("public", "private"):
        _replace_tree(outputs["episodes"] / tree, scene_out / tree)
    shutil.copyfile(outputs["scene_index"] / f"{scene_out.name}_map.png", scene_out / "map.png")
    stages_dir = scene_out / "stages"
    stages_dir.mkdir(parents=True, exist_ok=True)
    for name, path in outputs.items():
        link = stages_dir / name
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(Path(path).resolve(), target_is_directory=True)


def _replace_tree(src: Path, dst: Path) -> None:
    """Copy folder ``src`` to ``dst`` so that ``dst`` is never half-written (copy, then rename)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent))
    try:
        shutil.copytree(src, tmp / "tree")
        old = dst.with_name(f".{dst.name}.old")
        if dst.exists():
            shutil.rmtree(old, ignore_errors=True)
            dst.rename(old)
        (tmp / "tree").rename(dst)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
