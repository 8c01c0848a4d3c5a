"""Shared inputs of the observation and patrol tests: a real catalog house and worlds on it.

``small_house_index()`` prepares the smallest built-in procedural house (``evo-house-000``,
program 3, a few seconds) once per test process. ``synthetic_world`` writes world events in
the documented ``world_event`` schema with real slot ids of that index, so the patrol can be
tested before (and independently of) the household generator.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile

import numpy as np

from evoworld_build import catalog, observation, replay, schemas
from evoworld_build.seeding import rng

SMALL_HOUSE = "evo-house-000"
CATEGORIES = ("mug", "book", "remote", "plate", "bottle", "keys", "laptop", "towel")


@functools.cache
def small_house_index() -> replay.SceneIndex:
    folder = tempfile.mkdtemp(prefix="evoworld-patrol-tests-")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return replay.prepare(catalog.load(SMALL_HOUSE, folder))


def synthetic_world(index: replay.SceneIndex, *, n_objects: int = 30, days: int = 2, moves_per_day: int = 30,
                    seed: int = 1, world_id: str = "wld_test", variant: str = "routine",
                    extra_events: list[tuple[float, str, str | None]] = ()):
    """(ObjectSet, initial slots, world_event table or None) of a world on ``index``.

    Objects start on distinct random slots and move to random free slots (``carried``
    in between for every third move); ``extra_events`` appends ``(t, object_id, slot_id)``.
    """
    g = rng(seed, "synthetic-world")
    slots = index.slots.slot_id.to_numpy()
    objs = [{"object_id": f"obj_{i:03d}", "category": CATEGORIES[i % len(CATEGORIES)]} for i in range(n_objects)]
    start = g.choice(len(slots), n_objects, replace=False)
    initial = {o["object_id"]: str(slots[k]) for o, k in zip(objs, start, strict=True)}
    events: list[tuple[float, str, str | None]] = []
    if variant != "static":
        cur = dict(initial)
        for k, t in enumerate(np.sort(g.uniform(0, days * 86400.0, moves_per_day * days))):
            o = objs[int(g.integers(n_objects))]["object_id"]
            if k % 3 == 0:
                events.append((float(t), o, None))
                cur[o] = None
                continue
            free = sorted(set(slots.tolist()) - {s for s in cur.values() if s})
            to = free[int(g.integers(len(free)))]
            events.append((float(t), o, to))
            cur[o] = to
    events += list(extra_events)
    events.sort(key=lambda e: e[0])
    cat = {o["object_id"]: o["category"] for o in objs}
    rows = [{"world_id": world_id, "variant": variant, "event_index": k, "t": t, "day": int(t // 86400),
             "object_id": o, "category": cat[o], "from_state": "st_prev", "to_state": s or observation.CARRIED,
             "cause": "activity", "mobility": "routine", "slot_id": s}
            for k, (t, o, s) in enumerate(events)]
    table = schemas.table_from_rows("world_event", rows) if rows else None
    return observation.ObjectSet.from_rows(objs), initial, table


def synthetic_residents(index: replay.SceneIndex, *, n_residents: int = 2, days: int = 2, seed: int = 1,
                        household_id: str = "hh_test"):
    """A ``resident_event`` table (documented schema) of residents staying in real regions of ``index``.

    Each resident's day is a sequence of stays of 20-90 minutes, tiling the whole day, in
    regions of the index (or ``outside`` for about one stay in eight) with activities of
    the normalized ontology (``away`` outside).
    """
    g = rng(seed, "synthetic-residents")
    regions = sorted({str(r) for r in index.receptacles.region_id if r})
    acts = [a for a in observation.observable_activities() if a not in ("leaving_home", "entering_home")]
    rows = []
    for r in range(n_residents):
        rid = f"res_{r}"
        t, k = 0.0, 0
        while t < days * 86400.0:
            dur = float(g.uniform(1200.0, 5400.0))
            out = g.random() < 0.125
            region = "outside" if out else regions[int(g.integers(len(regions)))]
            rows.append({"household_id": household_id, "resident_id": rid, "stay_index": k, "day": int(t // 86400),
                         "t_start": t, "t_end": min(t + dur, days * 86400.0), "region_id": region,
                         "room_type": "outside" if out else region.rstrip("_0123456789"),
                         "activity": "away" if out else acts[int(g.integers(len(acts)))], "meal": None,
                         "kind": "activity", "counted": True})
            t, k = t + dur, k + 1
    return schemas.table_from_rows("resident_event", rows)
