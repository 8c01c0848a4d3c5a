"""End-to-end seconds per stage for the default house, scene index (and priors) cached.

Usage: python benchmarks/build_scene.py [--queries-per-day N] [--cache DIR]

The first run fills the cache for the stages that do not depend on the root seed (scene,
scene_index, priors); the measured run uses a fresh root seed, so worlds, patrol and
episodes all run. Goal (issue 6): <= 60 s on 2 cores with the scene index cached.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from evoworld_build import catalog, pipeline
from evoworld_build.stages import run_pipeline


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--queries-per-day", type=int, default=None)
    ap.add_argument("--cache", type=Path, default=None)
    args = ap.parse_args()
    cache = args.cache or Path(tempfile.mkdtemp(prefix="evoworld-bench-"))
    scene = catalog.default_scene_id()
    overrides = {"queries_per_scene_day": args.queries_per_day} if args.queries_per_day else None
    cfg = pipeline.build_config(scene, external=False, task_overrides=overrides)
    stages = pipeline.build_scene_stages(external=False)
    inputs = pipeline.external_inputs(None)
    run_pipeline(stages[:3], config=cfg, root_seed=10_000_001, cache=cache, external=inputs)
    start = time.perf_counter()
    result = run_pipeline(stages, config=cfg, root_seed=10_000_002, cache=cache, external=inputs)
    total = time.perf_counter() - start
    print(f"default house {scene}, queries/day {cfg['tasks']['queries_per_scene_day']}")
    for r in result.records:
        counts = ", ".join(f"{k}={v}" for k, v in r.counts.items())
        print(f"  {r.stage:12s} {r.cache:4s} {r.seconds:8.2f} s  {counts}")
    print(f"end to end with the scene index cached: {total:.2f} s (goal <= 60 s)")


if __name__ == "__main__":
    main()
