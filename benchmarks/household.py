"""Seconds to generate the household and 90 days x 3 paired worlds of the default house.

Inputs (the default house's SceneIndex and the priors fitted from the real sources) are
loaded first and not timed; then the profile draw, the resident layer, the routine world,
the random control (the static world is free) are timed, best of ``--repeat`` runs.
Goal (issue 5): <= 5 s on 2 cores. Also prints the process CPU seconds (robust to other
load on a shared machine) and the load average. Run: ``.venv/bin/python benchmarks/household.py``.
"""

from __future__ import annotations

import argparse
import time

from evoworld_build import household, params, worlds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--days", type=int, default=90)
    ap.add_argument("--seed", type=int, default=None)
    args = ap.parse_args()
    seed = args.seed if args.seed is not None else int(params.value("build/default", "dev_root_seed"))
    t0 = time.perf_counter()
    inp = household.load_inputs()
    t_in = time.perf_counter() - t0
    best: dict[str, float] = {}
    cpu = float("inf")
    for _ in range(args.repeat):
        c0 = time.process_time()
        t = time.perf_counter()
        prof = household.draw_household(inp.priors, inp.space, root_seed=seed, scene_id=inp.scene_id)
        t1 = time.perf_counter()
        acts, stays, _ = worlds.simulate_residents(prof, inp.space, inp.priors, root_seed=seed, days=args.days)
        t2 = time.perf_counter()
        routine = worlds.simulate_objects(prof, inp.space, inp.priors, acts, stays, root_seed=seed, days=args.days)
        t3 = time.perf_counter()
        worlds.randomize(routine, prof, inp.space, root_seed=seed, days=args.days)
        t4 = time.perf_counter()
        cpu = min(cpu, time.process_time() - c0)
        for k, v in (("profile", t1 - t), ("residents", t2 - t1), ("routine", t3 - t2), ("random", t4 - t3),
                     ("total", t4 - t)):
            best[k] = min(best.get(k, float("inf")), v)
    print(f"scene {inp.scene_id}: {len(prof.residents)} residents, {len(prof.objects)} objects, {args.days} days, "
          f"{len(routine.events)} routine state changes (inputs loaded in {t_in:.1f} s, not timed)")
    print(f"seconds (best of {args.repeat}): " + ", ".join(f"{k} {v:.2f}" for k, v in best.items()))
    print(f"household_90d_3worlds_s {best['total']:.2f}  (goal <= 5.0)")
    # on a shared machine the wall time includes waiting for a core; the CPU time does not
    print(f"household_90d_3worlds_cpu_s {cpu:.2f}  (process CPU seconds of the same run; load {_load()})")


def _load() -> str:
    import os

    try:
        return ", ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


if __name__ == "__main__":
    main()
