"""One real release of the default house per test session (built with a secret test seed),
and helpers that copy it and plant leaks into the copy."""

from __future__ import annotations

import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from evoworld_build import catalog, parquet_io, release
from evoworld_build.observation import receptacle_state_id

#: Secret seed of the test release (not a public seed; long enough for cli_build.read_seed).
TEST_SEED = 73910028461


def build_release(base: Path, version: str = "0.1.0") -> tuple[Path, Path]:
    """Build the default house (2 query groups per day) and release it under ``base``, with the
    solvability gate and tables in its card (as ``make release`` does)."""
    from evoworld_build.cli_release import build_scenes

    staging = base / "staging"
    builds = build_scenes([catalog.default_scene_id()], root_seed=TEST_SEED, cache=base / "cache",
                          staging=staging, queries_per_day=2)
    report = release.release_solvability(builds, staging / "_solvability", root_seed=TEST_SEED)
    res = release.make_release(version, base / "out", builds, root_seed=TEST_SEED, solvability=report)
    _BUILDS[res.public_dir] = (builds, report)
    return res.public_dir, res.private_dir


#: The scene builds and the solvability report behind each release built here (by public folder).
_BUILDS: dict[Path, tuple[list, dict]] = {}


def builds_of(public: Path) -> tuple[list, dict]:
    """(scene builds, solvability report) the release in ``public`` was made from."""
    return _BUILDS[public]


def copy_release(public: Path, private: Path, dest: Path) -> tuple[Path, Path]:
    pub, priv = dest / public.name, dest / private.name
    shutil.copytree(public, pub)
    shutil.copytree(private, priv)
    return pub, priv


def rewrite(path: Path, fn) -> None:
    """Replace a Parquet file's table by ``fn(table)``, keeping its metadata (as a leaky writer would)."""
    t = pq.read_table(path)
    meta = t.schema.metadata
    new = fn(t)
    pq.write_table(new.replace_schema_metadata(meta), path)


def shard(root: Path, config: str, split: str) -> Path:
    return next((root / "data" / config).glob(f"{split}-*.parquet"))


def private_rows(priv: Path) -> pa.Table:
    return pa.concat_tables([pq.read_table(p) for p in sorted((priv / "data").rglob("*.parquet"))])


# -- the planted leaks ----------------------------------------------------------------


def plant_future_timestamp(pub: Path, priv: Path) -> str:
    """Move one referenced history row after its episode's query time; returns the episode id."""
    eps = pq.read_table(shard(pub, "P", "train"))
    r = eps.slice(0, 1).to_pylist()[0]
    ev = r["history_evidence_ids"][-1]

    def fn(t):
        i = t["evidence_id"].to_pylist().index(ev)
        ts = t["t"].to_numpy().copy()
        ts[i] = r["query_time"] + 3600.0
        return t.set_column(t.column_names.index("t"), "t", pa.array(ts))

    rewrite(shard(pub, "history", "train"), fn)
    return r["episode_id"]


def plant_private_column(pub: Path, priv: Path) -> str:
    path = shard(pub, "P", "train")
    answers = dict(zip(*[private_rows(priv)[c].to_pylist() for c in ("episode_id", "current_state")], strict=True))
    rewrite(path, lambda t: t.append_column("current_state",
                                            pa.array([answers[e] for e in t["episode_id"].to_pylist()])))
    return path.relative_to(pub).as_posix()


def plant_answer_correlated_id(pub: Path, priv: Path) -> None:
    """Episode ids whose first hex digit is the hidden world variant (public and private)."""
    p = private_rows(priv)
    code = {"static": "0", "routine": "1", "random": "2"}
    new = {e: "ep_" + code[v] + e[4:] for e, v in zip(p["episode_id"].to_pylist(), p["world_variant"].to_pylist(),
                                                       strict=True)}

    def fn(t):
        ids = pa.array([new[e] for e in t["episode_id"].to_pylist()])
        return t.set_column(t.column_names.index("episode_id"), "episode_id", ids)

    for root in (pub, priv):
        for path in sorted((root / "data").rglob("*.parquet")):
            if path.parent.name != "history":
                rewrite(path, fn)


def plant_cross_split_duplicate(pub: Path, priv: Path) -> str:
    """Move one train row into the test file (its pair group now spans two splits)."""
    train, test = shard(pub, "P", "train"), shard(pub, "P", "test")
    row = pq.read_table(train).slice(0, 1)
    gid = row["pair_group_id"][0].as_py()
    rewrite(train, lambda t: t.slice(1))
    moved = row.set_column(row.column_names.index("split"), "split", pa.array(["test"]))
    rewrite(test, lambda t: pa.concat_tables([t, moved.select(t.column_names).cast(t.schema)]))
    return gid


def plant_mismatched_pair(pub: Path, priv: Path) -> str:
    path = shard(pub, "P", "train")
    t = pq.read_table(path)
    gid = t["pair_group_id"][0].as_py()

    def fn(t):
        b = t["budget_path_m"].to_numpy().copy()
        b[0] += 1.0
        return t.set_column(t.column_names.index("budget_path_m"), "budget_path_m", pa.array(b))

    rewrite(path, fn)
    return gid


def plant_colliding_placement(pub: Path, priv: Path) -> str:
    """Add a world event that puts another object on a routine episode's target slot."""
    from evoworld_build.observation import WorldTimeline
    from evoworld_build.replay import SceneIndex

    scene = catalog.default_scene_id()
    sdir = priv / "scenes" / scene
    index = SceneIndex.load(sdir / "index")
    profile = parquet_io.read_json(sdir / "worlds" / "household_profile.json")
    wpath = sdir / "worlds" / "worlds" / "routine.parquet"
    events = parquet_io.read_table(wpath, schema="world_event")
    p = private_rows(priv)
    pub_rows = pa.concat_tables([pq.read_table(x, columns=["episode_id", "object_id", "query_time"])
                                 for x in sorted((pub / "data").rglob("*.parquet")) if x.parent.name != "history"])
    routine = p.filter(pc.equal(p["world_variant"], "routine"))
    eid = routine["episode_id"][0].as_py()
    r = pub_rows.filter(pc.equal(pub_rows["episode_id"], eid)).to_pylist()[0]
    tl = WorldTimeline.from_profile(index, profile, events)
    state = tl.state_at(r["query_time"])
    objs = tl.objects.object_ids
    target = objs.index(r["object_id"])
    other = next(o for o in range(len(objs)) if o != target and state[o] >= 0)
    slot = int(state[target])
    slots = index.slots
    rec = slots.receptacle_id.iloc[slot]
    from_state = receptacle_state_id(TEST_SEED, scene, slots.receptacle_id.iloc[int(state[other])])
    ev = events.slice(0, 1).to_pylist()[0]
    ev.update({"t": r["query_time"] - 1.0, "day": int((r["query_time"] - 1.0) // 86400), "object_id": objs[other],
               "category": tl.objects.categories[other], "from_state": from_state,
               "to_state": receptacle_state_id(TEST_SEED, scene, rec), "slot_id": slots.slot_id.iloc[slot]})
    rows = events.to_pylist() + [ev]
    rows.sort(key=lambda x: x["t"])
    for k, x in enumerate(rows):
        x["event_index"] = k
    from evoworld_build import schemas

    parquet_io.write_table(schemas.table_from_rows("world_event", rows), wpath, schema="world_event", tree="private")
    return eid


def plant_test_labels(pub: Path, priv: Path) -> str:
    """Fill the test split's training-label column with the answers (as a careless export would)."""
    path = shard(pub, "P", "test")
    answers = dict(zip(*[private_rows(priv)[c].to_pylist() for c in ("episode_id", "current_state")], strict=True))
    rewrite(path, lambda t: t.set_column(t.column_names.index("label_state"), "label_state",
                                         pa.array([answers[e] for e in t["episode_id"].to_pylist()], pa.string())))
    return path.relative_to(pub).as_posix()


PLANTS = {
    "future_timestamps": plant_future_timestamp,
    "analysis_labels_train_only": plant_test_labels,
    "private_columns": plant_private_column,
    "answer_correlation": plant_answer_correlated_id,
    "cross_split_duplicates": plant_cross_split_duplicate,
    "paired_variants_consistent": plant_mismatched_pair,
    "placement_collision_free": plant_colliding_placement,
}



_BUILT: dict[str, tuple[Path, Path]] = {}


def session_release(tmp_path_factory) -> tuple[Path, Path]:
    """The session's release (built once even when several test modules ask for it)."""
    if "r" not in _BUILT:
        _BUILT["r"] = build_release(tmp_path_factory.mktemp("release"))
    return _BUILT["r"]
