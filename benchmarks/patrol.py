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

``--stages OUT/<scene>/stages`` instead times the build's own patrol stage inputs (its scene
index, household, worlds and resident stays): :func:`patrol.patrol_worlds` as the build runs
it (the three worlds in parallel workers; ``--workers 1`` in turn), printing wall time,
CPU time (this process plus its workers) and a content digest of each world's object rows
(the columns of observation schema 1.0, activity rows left out), for before/after checks.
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


OBJECT_COLUMNS = ("evidence_id", "household_id", "t", "object_id", "state_id", "outcome", "confidence", "coverage",
                  "new_coverage", "camera_pose", "source", "frame_id", "world_id", "true_visible_fraction")


def object_rows_digest(private) -> str:
    """sha256 (16 hex) of a private observation table's object rows in schema-1.0 columns."""
    import hashlib

    import pyarrow as pa
    import pyarrow.compute as pc

    t = private.filter(pc.not_equal(private["outcome"], "activity"))
    t = pa.table({c: t[c].combine_chunks() for c in OBJECT_COLUMNS})
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, t.schema) as w:
        w.write_table(t)
    return hashlib.sha256(sink.getvalue().to_pybytes()).hexdigest()[:16]


def bench_stages(stages: Path, days: int, workers: int | None) -> None:
    import resource

    from evoworld_build import parquet_io

    seed = params.value("build/default", "dev_root_seed")
    index = replay.SceneIndex.load(stages / "scene_index" / "index")
    wf = stages / "worlds"
    profile = parquet_io.read_json(wf / "household_profile.json", schema="household_profile")
    ids = parquet_io.read_json(wf / "world_ids.json")
    stays = parquet_io.read_table(wf / "residents.parquet", schema="resident_event")
    timelines = {v: WorldTimeline.from_profile(index, profile, parquet_io.read_table(
        wf / "worlds" / f"{v}.parquet", schema="world_event")) for v in worlds.VARIANTS}
    ru = lambda who: resource.getrusage(who)  # noqa: E731
    c0 = ru(resource.RUSAGE_SELF), ru(resource.RUSAGE_CHILDREN)
    w0 = time.perf_counter()
    res = patrol.patrol_worlds(index, timelines, root_seed=seed, world_ids=ids, household_id=profile["household_id"],
                               days=days, residents=stays, workers=workers)
    wall = time.perf_counter() - w0
    c1 = ru(resource.RUSAGE_SELF), ru(resource.RUSAGE_CHILDREN)
    cpu = sum((b.ru_utime + b.ru_stime) - (a.ru_utime + a.ru_stime) for a, b in zip(c0, c1, strict=True))
    print(f"patrol stage ({len(res)} worlds x {days} days, workers={workers or 'auto'}): {wall:.2f} s wall, "
          f"{cpu:.2f} s cpu (process + workers)")
    for v, r in res.items():
        s = r.stats
        print(f"{v:8s} {s['views']} views, {s['rows']} rows ({s['activity']} activity), "
              f"object rows digest {object_rows_digest(r.private)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=int, default=params.value("build/default", "days"))
    ap.add_argument("--stages", type=Path, default=None, help="a build's OUT/<scene>/stages folder")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--index-dir", type=Path,
                    default=config.cache_dir() / "bench" / f"{catalog.default_scene_id()}-index")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    if args.stages is not None:
        bench_stages(args.stages, args.days, args.workers)
        return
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
