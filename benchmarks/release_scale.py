"""Paper-scale release benchmark: build the 54-scene manifest with 1 and 2 workers.

Prints scene-days, state changes, tasks, wall time, peak memory (RSS summed over the whole
process tree: driver, pool workers or Ray processes) and the speed-up from 1 to 2 workers.

The seed-independent stages (scene, scene_index, priors) are built first into a warm
cache ("with scene indexes cached"); every timed run gets its own copy of that warm cache,
so each run computes every root-seeded stage (worlds, patrol, episodes), the per-scene
audits and the merge itself.

    python benchmarks/release_scale.py --workers 2 --speedup-scenes 6   # 54 scenes on 2 workers; 1 vs 2 on 6
    python benchmarks/release_scale.py                         # the full 54 scenes with 1 and with 2 workers
    python benchmarks/release_scale.py --scenes 6 --queries-per-day 2 --workers 1,2
    python benchmarks/release_scale.py --executor ray --workers 2

``--scenes N`` takes N scenes of the manifest spread evenly over it (held-out homes
included) and extrapolates the wall time to the whole manifest. ``--speedup-scenes N`` times
the full scene list once, with the largest worker count, and measures the speed-up between
the worker counts on N scenes only (so a 2-core machine need not build 54 scenes twice).

Measured on this project's idle 2-core machine (2026-12-14, commit efd070f, ``--workers 2``):
54/54 scenes, 4,860 scene-days, 1,473,029 dynamic state changes, 1,534,818 tasks; wall 23.5 min
(scenes 19.0, merge + release audit + card 4.5), peak RSS 4.2 GiB. Speed-up from 1 to 2
workers on 4 scenes (commit f4358c5, which fixed one CPU per unit): 1.81x (scene phase 2.04x).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from evoworld_build import config, executors, pipeline, release, scale
from evoworld_build.stages import run_pipeline

#: A benchmark seed: not secret (this file is public), but not one of the public seeds the
#: release refuses either. Never release with it.
BENCH_SEED = 58213300917


def tree_rss_bytes(root_pid: int) -> int:
    """RSS (bytes) of ``root_pid`` and all its descendants, from /proc."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    page = os.sysconf("SC_PAGE_SIZE")
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat", "rb") as fh:
                stat = fh.read().rsplit(b")", 1)[1].split()
            with open(f"/proc/{d}/statm", "rb") as fh:
                rss[int(d)] = int(fh.read().split()[1]) * page
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(int(stat[1]), []).append(int(d))
    total, todo = 0, [root_pid]
    while todo:
        pid = todo.pop()
        total += rss.get(pid, 0)
        todo.extend(children.get(pid, []))
    return total


class PeakSampler:
    """Samples the process tree's RSS every ``every`` seconds in a thread; ``peak`` in bytes."""

    def __init__(self, every: float = 0.5) -> None:
        self.every, self.peak, self._stop = every, 0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, tree_rss_bytes(os.getpid()))
            self._stop.wait(self.every)

    def __enter__(self) -> PeakSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _warm_one(args: tuple[str, str, int | None]) -> str:
    sid, cache, qpd = args
    job = scale.SceneJob(sid, BENCH_SEED, cache, "", qpd)
    stages = [s for s in pipeline.build_scene_stages(external=False) if not s.uses_seed]
    run_pipeline(stages, config=scale.scene_config(job), root_seed=BENCH_SEED, cache=Path(cache),
                 external=pipeline.external_inputs(None))
    return sid


def warm_cache(scene_ids: list[str], cache: Path, workers: int, qpd: int | None) -> float:
    """Build the seed-independent stages of every scene; returns seconds."""
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(_warm_one, [(s, str(cache), qpd) for s in scene_ids]))
    return time.perf_counter() - start


def pick(scene_ids: list[str], n: int | None) -> list[str]:
    """``n`` scenes spread evenly over the manifest (all of them when ``n`` is None)."""
    if not n or n >= len(scene_ids):
        return list(scene_ids)
    step = len(scene_ids) / n
    return [scene_ids[min(len(scene_ids) - 1, round(i * step + step / 2))] for i in range(n)]


def _cpu_s() -> float:
    """User + system CPU seconds of this process and its finished children (pool workers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def one_run(scene_ids: list[str], warm: Path, base: Path, executor, qpd: int | None) -> dict:
    cache = base / "cache"
    for stage in ("scene", "scene_index", "priors"):
        if (warm / stage).is_dir():
            shutil.copytree(warm / stage, cache / stage, symlinks=True, dirs_exist_ok=True)
    cpu0 = _cpu_s()
    start = time.perf_counter()
    with PeakSampler() as sampler:
        builds, failed, outcomes = executors.build_scenes(scene_ids, root_seed=BENCH_SEED, cache=cache,
                                                          staging=base / "staging", queries_per_day=qpd,
                                                          executor=executor)
        built = time.perf_counter() - start
        res = release.make_release("0.0.1", base / "out", builds, root_seed=BENCH_SEED, failed_scenes=failed,
                                   workers=executor.workers)
    wall = time.perf_counter() - start
    cpu = _cpu_s() - cpu0
    ok = [o.summary for o in outcomes if o.ok]
    changes = {v: sum(s["state_changes"].get(v, 0) for s in ok) for v in ("static", "routine", "random")}
    tasks = sum(n for cfg, by in res.sizes.items() if cfg != "history" for n in by.values())
    return {"scenes": len(ok), "failed": failed, "scene_days": sum(s["days"] for s in ok), "changes": changes,
            "tasks": tasks, "excluded": len(res.excluded), "wall_s": wall, "build_s": built,
            "release_s": wall - built, "cpu_s": cpu, "load": os.getloadavg()[0], "peak_rss_gib": sampler.peak / 2**30,
            "unit_s": sorted(s.get("seconds", 0.0) for s in ok)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--manifest", type=Path, default=config.MANIFESTS_DIR / "release" / "paper_scale.json")
    ap.add_argument("--scenes", type=int, default=None, help="Use N scenes of the manifest (default: all).")
    ap.add_argument("--scene-ids", default=None,
                    help="Comma-separated catalog scene ids to use instead of --scenes (e.g. ones already warm).")
    ap.add_argument("--queries-per-day", type=int, default=None, help="Default: manifests/tasks/tasks.json.")
    ap.add_argument("--workers", default="1,2", help="Comma-separated worker counts to time (default 1,2).")
    ap.add_argument("--executor", choices=executors.EXECUTORS, default="local")
    ap.add_argument("--address", default=None, help="Ray cluster address (with --executor ray).")
    ap.add_argument("--warm-cache", type=Path, default=None,
                    help="Cache holding the seed-independent stages (built if missing; default: a temp folder).")
    ap.add_argument("--speedup-scenes", type=int, default=None,
                    help="Run the full list once with the largest --workers count and compare the worker "
                         "counts on this many scenes (spread over the manifest) instead.")
    ap.add_argument("--keep", action="store_true", help="Keep the run folders (printed).")
    args = ap.parse_args()

    all_ids = scale.load_scene_manifest(args.manifest)
    ids = args.scene_ids.split(",") if args.scene_ids else pick(all_ids, args.scenes)
    counts = [int(w) for w in args.workers.split(",")]
    tmp = Path(tempfile.mkdtemp(prefix="evoworld-release-scale-"))
    warm = args.warm_cache or tmp / "warm"
    print(f"manifest {args.manifest.name}: {len(all_ids)} scenes; benchmarking {len(ids)}: {' '.join(ids)}")
    print(f"queries per scene-day: {args.queries_per_day or 'manifest default'}; executor {args.executor}")
    t = warm_cache(ids, warm, max(counts), args.queries_per_day)
    print(f"warm cache (scene, scene_index, priors): {t:.0f} s -> {warm}")
    plan = [(ids, w) for w in counts]
    if args.speedup_scenes:
        sub = pick(all_ids, args.speedup_scenes)
        plan = [(ids, max(counts))] + [(sub, w) for w in counts]
    results, speed = {}, {}
    for k, (run_ids, w) in enumerate(plan):
        ex = (executors.LocalExecutor(w) if args.executor == "local"
              else executors.RayExecutor(workers=w, address=args.address))
        r = one_run(run_ids, warm, tmp / f"run{k}-w{w}", ex, args.queries_per_day)
        if not args.speedup_scenes:
            results[w] = r
        elif k > 0:
            speed[w] = r
        print(f"\n{len(run_ids)} scenes, {w} worker(s), {args.executor}:")
        print(f"  scenes built {r['scenes']} (failed: {r['failed'] or 'none'}); scene-days {r['scene_days']}")
        print(f"  state changes: routine {r['changes']['routine']}, random {r['changes']['random']}, "
              f"static {r['changes']['static']} (dynamic = routine + random = "
              f"{r['changes']['routine'] + r['changes']['random']})")
        print(f"  tasks released {r['tasks']} (excluded by audits {r['excluded']})")
        print(f"  wall {r['wall_s']:.1f} s (scenes {r['build_s']:.1f} s, merge + release audit + card "
              f"{r['release_s']:.1f} s); per-unit s: min {r['unit_s'][0]:.0f} max {r['unit_s'][-1]:.0f}")
        print(f"  peak RSS of the process tree {r['peak_rss_gib']:.2f} GiB")
        print(f"  CPU {r['cpu_s']:.0f} s (driver + finished local workers; Ray workers not counted); "
              f"machine load average at the end {r['load']:.1f} (other users' work slows wall time)")
        if len(run_ids) < len(all_ids) and r["scenes"]:
            per_scene = r["build_s"] / r["scenes"]
            full = per_scene * len(all_ids) + r["release_s"] * len(all_ids) / r["scenes"]
            print(f"  extrapolated to {len(all_ids)} scenes (linear in scenes): {full / 60:.1f} min wall; "
                  f"{r['cpu_s'] * len(all_ids) / r['scenes'] / 60:.1f} CPU-min")
    pair = speed if args.speedup_scenes else results
    if 1 in pair and 2 in pair:
        n = pair[2]["scenes"]
        print(f"\nspeed-up 1 -> 2 workers ({n} scenes): {pair[1]['wall_s'] / pair[2]['wall_s']:.2f}x "
              f"(scene phase {pair[1]['build_s'] / pair[2]['build_s']:.2f}x)")
    if args.keep:
        print(f"run folders: {tmp}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
