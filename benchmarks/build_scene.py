"""End-to-end seconds per stage for the default house, scene index (and priors) cached.

Usage: python benchmarks/build_scene.py [--queries-per-day N] [--cache DIR] [--seed N]

The first run fills the cache for the stages that do not depend on the root seed (scene,
scene_index, priors); the measured run uses a fresh root seed, so worlds, patrol and
episodes all run. Goal (issue 6): <= 60 s on 2 cores with the scene index cached.

Each stage is reported in wall seconds and in CPU seconds (``time.process_time`` of this
process plus the CPU of any finished child processes): on a shared machine the wall time
depends on the load, the CPU time much less so. A stage's row also holds the runner's work
just before it (the first row: hashing the external inputs for the cache keys).
"""

from __future__ import annotations

import argparse
import atexit
import resource
import shutil
import tempfile
import time
from pathlib import Path

from evoworld_build import catalog, pipeline
from evoworld_build.stages import StageRecord, run_pipeline


def _cpu() -> float:
    """CPU seconds of this process and its waited-for children (user + system)."""
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


class _StageClock:
    """Wall and CPU seconds between consecutive stage callbacks of :func:`run_pipeline`."""

    def __init__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), _cpu()
        self.rows: list[tuple[StageRecord, float, float]] = []

    def __call__(self, record: StageRecord) -> None:
        wall, cpu = time.perf_counter(), _cpu()
        self.rows.append((record, wall - self.wall, cpu - self.cpu))
        self.wall, self.cpu = wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--queries-per-day", type=int, default=None)
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--seed", type=int, default=10_000_002, help="root seed of the measured run")
    args = ap.parse_args()
    cache = args.cache
    if cache is None:
        cache = Path(tempfile.mkdtemp(prefix="evoworld-bench-"))
        atexit.register(shutil.rmtree, cache, ignore_errors=True)
    scene = catalog.default_scene_id()
    overrides = {"queries_per_scene_day": args.queries_per_day} if args.queries_per_day else None
    cfg = pipeline.build_config(scene, external=False, task_overrides=overrides)
    stages = pipeline.build_scene_stages(external=False)
    inputs = pipeline.external_inputs(None)
    run_pipeline(stages[:3], config=cfg, root_seed=10_000_001, cache=cache, external=inputs)
    clock = _StageClock()
    start_wall, start_cpu = clock.wall, clock.cpu
    run_pipeline(stages, config=cfg, root_seed=args.seed, cache=cache, external=inputs, on_stage=clock)
    total_wall, total_cpu = time.perf_counter() - start_wall, _cpu() - start_cpu
    print(f"default house {scene}, queries/day {cfg['tasks']['queries_per_scene_day']}, cache {cache}")
    print(f"  {'stage':12s} {'cache':5s} {'wall s':>8s} {'cpu s':>8s}  counts")
    for r, wall, cpu in clock.rows:
        counts = ", ".join(f"{k}={v}" for k, v in r.counts.items())
        print(f"  {r.stage:12s} {r.cache:5s} {wall:8.2f} {cpu:8.2f}  {counts}")
    print(f"end to end with the scene index cached: wall {total_wall:.2f} s, cpu {total_cpu:.2f} s (goal <= 60 s)")


if __name__ == "__main__":
    main()
