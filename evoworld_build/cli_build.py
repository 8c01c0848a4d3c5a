"""``evoworld build-scene``: run every stage for one scene, with a progress bar and a report."""

from __future__ import annotations


import time
from pathlib import Path

import click

from . import catalog, config, params, pipeline
from .errors import ConfigError, UsageError
from .parquet_io import atomic_write_json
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
def build_scene(scene_id: str | None, out: Path | None, scene_root: Path | None,
                seed_file: Path | None, cache: Path | None) -> None:
    """Build SCENE_ID end to end: every stage, cached, with a build report."""
    if scene_id is None:
        ids = " ".join(e.scene_id for e in catalog.load_catalog())
        msg = f"build-scene needs a SCENE_ID. Available: {ids} (default {catalog.default_scene_id()})"
        raise UsageError(msg)
    _known_scene(scene_id, scene_root)
    out = out or config.output_dir()
    root_seed = read_seed(seed_file)
    cfg = pipeline.build_config(scene_id, external=scene_root is not None)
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
    atomic_write_json(scene_out / "build_report.json", report)
    _publish_outputs(result.outputs, scene_out)
    click.echo(f"build report for {scene_id} ({report['seconds']} s):")
    for r in result.records:
        counts = ", ".join(f"{k}={v}" for k, v in r.counts.items())
        click.echo(f"  {r.stage:12s} {r.cache:4s} {r.seconds:8.2f} s  {counts}")
    click.echo(f"outputs in {scene_out}")



def _publish_outputs(outputs: dict[str, Path], scene_out: Path) -> None:
    """Link each stage's cached output folder under the scene's output folder."""
    stages_dir = scene_out / "stages"
    stages_dir.mkdir(parents=True, exist_ok=True)
    for name, path in outputs.items():
        link = stages_dir / name
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(Path(path).resolve(), target_is_directory=True)
