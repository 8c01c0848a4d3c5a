"""Seconds to patrol 90 days of the default house (the three paired worlds of its household).

Prints, for one run on this machine:

* ``scene index``: loading (or preparing, first run) the default house's SceneIndex; not
  part of the patrol, cached under ``--index-dir``;
* ``household``: drawing the household and generating its paired worlds (issue 5's code);
* ``map``: the public patrol map (viewpoint geometry, slot visibility ray cast, geodesic
  travel matrix), built once per scene and shared by the three worlds;
* per world: wall and CPU seconds of ``patrol_world`` for the horizon, views, rows, and
  rows per second.

Usage: ``python benchmarks/patrol.py [--days 90] [--index-dir DIR] [--repeat 1]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from evoworld_build import catalog, config, household, params, patrol, replay, worlds
from evoworld_build.errors import EvoWorldError
from evoworld_build.observation import ObservationModel, WorldTimeline


def load_index(folder: Path) -> tuple[replay.SceneIndex, float]:
    t0 = time.perf_counter()
    try:
        index = replay.SceneIndex.load(folder)
    except EvoWorldError:
        scene = catalog.load(catalog.default_scene_id(), config.cache_dir() / "scenes")
        index = replay.prepare(scene)
        index.save(folder)
    return index, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=int, default=params.value("build/default", "days"))
    ap.add_argument("--index-dir", type=Path,
                    default=config.cache_dir() / "bench" / f"{catalog.default_scene_id()}-index")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    seed = params.value("build/default", "dev_root_seed")

    index, t_index = load_index(args.index_dir)
    print(f"scene index {index.scene_id}: {t_index:.2f} s (load or prepare)")

    t0 = time.perf_counter()
    priors = household.HouseholdPriors.fallback_only()
    space = household.PlacementSpace.from_scene_index(index)
    profile = household.draw_household(priors, space, root_seed=seed)
    pw = worlds.generate(profile, space, priors, root_seed=seed, days=args.days)
    doc = household.profile_document(profile, space, priors)
    print(f"household {profile.household_id}: {len(profile.objects)} objects, {time.perf_counter() - t0:.2f} s")

    t0 = time.perf_counter()
    model = ObservationModel(index)
    pp = patrol.PatrolParams.from_manifest()
    pmap = patrol.PatrolMap.build(index, model, pp, model.state_ids(seed))
    print(f"map: {len(pmap.vp_rows)} viewpoints x {pmap.n_states} states, {time.perf_counter() - t0:.2f} s")

    total = 0.0
    for variant in worlds.VARIANTS:
        events = worlds.world_event_table(pw, variant)
        timeline = WorldTimeline.from_profile(index, doc, events)
        best_wall, best_cpu, res = float("inf"), float("inf"), None
        for _ in range(args.repeat):
            w0, c0 = time.perf_counter(), time.process_time()
            res = patrol.patrol_world(index, timeline, root_seed=seed, world_id=worlds.world_id(pw, variant),
                                      household_id=profile.household_id, days=args.days, params=pp,
                                      model=model, pmap=pmap)
            best_wall = min(best_wall, time.perf_counter() - w0)
            best_cpu = min(best_cpu, time.process_time() - c0)
        s = res.stats
        total += best_wall
        print(f"{variant:8s} {args.days} days: {best_wall:6.2f} s wall, {best_cpu:6.2f} s cpu; "
              f"{s['patrols']} patrols, {s['views']} views, {s['rows']} rows "
              f"({s['rows'] / best_wall:,.0f} rows/s; {s['seen']} seen, {s['notseen']} notseen, "
              f"{s['false_alarms']} false alarms, {s['misses']} misses)")
    print(f"total patrol (3 worlds, 1 process): {total:.2f} s")


if __name__ == "__main__":
    main()
