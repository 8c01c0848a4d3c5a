"""The stages of ``evoworld build-scene`` and how they connect.

Each stage function is pure in the stage-runner sense (:mod:`evoworld_build.stages`): it
reads its declared inputs, writes into ``ctx.out`` and returns row counts. The list
:func:`build_scene_stages` is the single place that says which stage feeds which.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from . import (
    accounting,
    catalog,
    config,
    household,
    params,
    parquet_io,
    patrol,
    priors,
    queries,
    replay,
    scene_map,
    schemas,
    seeding,
    shards,
    tasks,
    tolerances,
    worlds,
)
from .observation import ObservationModel, ResidentTimeline, WorldTimeline
from .stages import Stage, StageContext, config_hash

SCENE_ROOT_INPUT = "scene_root"  # external input: a user's hssd-hab folder (optional)
SOURCES_INPUT = "sources"  # external input: the raw source datasets (shared/sources)


def _load_scene(ctx: StageContext):
    """The Scene of this build: a built-in house materialized by the ``scene`` stage, or the user's."""
    sid = ctx.config["scene_id"]
    if SCENE_ROOT_INPUT in ctx.inputs:
        return catalog.load_external(ctx.inputs[SCENE_ROOT_INPUT], sid)
    return catalog.load(sid, ctx.inputs["scene"])


def scene_stage(ctx: StageContext) -> dict[str, int]:
    """Write the built-in house in hssd layout (nothing to do for a user's scene root)."""
    if ctx.config.get("scene_source") == "external":
        return {"files": 0}
    config_path, _ = catalog.materialize(ctx.config["scene_id"], ctx.out)
    files = [p for p in config_path.parent.rglob("*") if p.is_file()]
    return {"files": len(files)}


def scene_index_stage(ctx: StageContext) -> dict[str, int]:
    """Physical replay: navigable floor, slots, viewpoints, visibility; plus the map PNG."""
    scene = _load_scene(ctx)
    rp = tolerances.params_from_dict(ctx.config["replay"])
    index = replay.prepare(scene, rp)
    index.save(ctx.out / "index")
    scene_map.write_map(scene, index, ctx.out / f"{scene.scene_id}_map.png")
    kept = len(index.kept_receptacles())
    return {"receptacles_kept": kept, "receptacles_excluded": len(index.excluded_receptacles()),
            "slots": len(index.slots), "viewpoints": len(index.viewpoints)}


def priors_stage(ctx: StageContext) -> dict[str, int]:
    """Ingest every present source, write the accounting manifests and fit the household priors."""
    _, fit, manifests = accounting.accounting(sources_root=ctx.inputs[SOURCES_INPUT])
    accounting.write_manifests(manifests, ctx.out / "sources")
    priors.write_priors(fit, ctx.out / "priors.json")
    fitted = sum(1 for p in fit.doc["parameters"].values() if p["status"] == "fitted")
    return {"sources_present": sum(1 for m in manifests.values() if m.get("status") == "present"),
            "parameters": len(fit.doc["parameters"]), "fitted": fitted}


def _index(ctx: StageContext) -> replay.SceneIndex:
    return replay.SceneIndex.load(ctx.inputs["scene_index"] / "index")


def worlds_stage(ctx: StageContext) -> dict[str, int]:
    """The household of the scene and its paired static / routine / random worlds."""
    scene, index = _load_scene(ctx), _index(ctx)
    hp = household.HouseholdPriors.from_document(priors.load_priors(ctx.inputs["priors"] / "priors.json"))
    space = household.PlacementSpace.from_scene_index(index, scene)
    profile = household.draw_household(hp, space, root_seed=ctx.root_seed, scene_id=scene.scene_id)
    pw = worlds.generate(profile, space, hp, root_seed=ctx.root_seed, days=ctx.config["benchmark"]["days"])
    worlds.write_worlds(pw, ctx.out)
    ids = {v: worlds.world_id(pw, v) for v in worlds.VARIANTS}
    parquet_io.atomic_write_json(ctx.out / "world_ids.json", ids)
    counts = {f"events_{v}": len(pw.worlds[v].events) for v in worlds.VARIANTS}
    return {"residents": len(profile.residents), "objects": len(profile.objects), **counts}


def _world_inputs(ctx: StageContext) -> tuple[dict, dict, dict]:
    folder = ctx.inputs["worlds"]
    profile = parquet_io.read_json(folder / "household_profile.json", schema="household_profile")
    events = {v: parquet_io.read_table(folder / "worlds" / f"{v}.parquet", schema="world_event")
              for v in worlds.VARIANTS}
    ids = parquet_io.read_json(folder / "world_ids.json")
    return profile, events, ids


def patrol_stage(ctx: StageContext) -> dict[str, int]:
    """Patrol every world as it evolves: public and private observation logs.

    With ``observation.frames`` in the config (``{"every": N, "width": W, "height": H}``;
    absent by default) it also renders a depth + instance frame at every N-th view:
    ``public/frames/<frame_id>.npz`` (depth, detector-qualified instances, pose, t: the
    robot's own sensor history) and ``private/frames/<frame_id>.npz`` (ground-truth instances).
    """
    index = _index(ctx)
    profile, events, ids = _world_inputs(ctx)
    pp = patrol.PatrolParams.from_manifest()
    spec = patrol.frame_spec(ctx.config["observation"].get("frames"))
    counts = {}
    # The same residents live in the paired worlds: one timeline (private, detector side only).
    stays = parquet_io.read_table(ctx.inputs["worlds"] / "residents.parquet", schema="resident_event")
    hh = str(profile["household_id"])
    residents = ResidentTimeline.from_table(index, stays, root_seed=ctx.root_seed, household_id=hh,
                                            where="residents.parquet")
    timelines = {v: WorldTimeline.from_profile(index, profile, events[v], where=f"world {v}") for v in worlds.VARIANTS}
    results = patrol.patrol_worlds(index, timelines, root_seed=ctx.root_seed, world_ids=ids, household_id=hh,
                                   days=ctx.config["benchmark"]["days"], params=pp, model=ObservationModel(index),
                                   residents=residents, frames=spec)
    for v, res in results.items():
        parquet_io.write_table(res.public, ctx.out / "public" / f"{v}.parquet", schema="observation",
                               tree="public")
        parquet_io.write_table(res.private, ctx.out / "private" / f"{v}.parquet", schema="observation",
                               tree="private")
        counts[f"rows_{v}"] = res.public.num_rows
        if spec is not None:
            counts[f"frames_{v}"] = patrol.write_frames(res.frames, ctx.out / "public" / "frames",
                                                        ctx.out / "private" / "frames")
    return counts


def episodes_stage(ctx: StageContext) -> dict[str, int]:
    """Queries, validity, tasks and splits; written as public and private shards."""
    index = _index(ctx)
    profile, events, world_ids = _world_inputs(ctx)
    obs = {v: parquet_io.read_table(ctx.inputs["patrol"] / "public" / f"{v}.parquet", schema="observation")
           for v in worlds.VARIANTS}
    sid = ctx.config["scene_id"]
    heldout = ctx.config["scene_split"] == "heldout"
    bench = ctx.config["benchmark"]
    hw = queries.HouseholdWorlds(sid, heldout, profile, events, obs, ctx.root_seed,
                                 days=bench["days"], world_ids=world_ids).attach(index)
    tp = queries.TaskParams.from_manifest(ctx.config["tasks"])
    sampled = queries.sample_queries(hw, tp, ctx.rng(sid, "queries"))
    kept, rejected = queries.admit(hw, index, sampled, tp, lambda i: ctx.rng(sid, "start", i))
    kept, straddling = tasks.assign_splits(hw, kept)
    rejected.update(straddling)
    eps = tasks.build_episodes(hw, index, kept, tp, k=bench["history_capacity_k"],
                               success_radius_m=bench["success_radius_m"],
                               schema_version=schemas.schema_version("episode_public"))
    rejected.update(eps.rejected)
    chash = config_hash(ctx.config)
    _write_shards(ctx.out, eps, root_seed=ctx.root_seed, config_hash=chash, patrol_dir=ctx.inputs["patrol"])
    parquet_io.atomic_write_json(ctx.out / "episodes_report.json", {
        "queries_sampled": len(sampled), "groups_kept": len(kept) - sum(eps.rejected.values()),
        "rejections": dict(sorted(rejected.items())),
        "episodes": {f"{fam}/{split}": n for (fam, split), n in sorted(eps.counts.items())}})
    return {"queries": len(sampled), "groups": len(kept) - sum(eps.rejected.values()),
            "rejected": sum(rejected.values()),
            "episodes": eps.public.num_rows}


def _write_shards(out: Path, eps: tasks.EpisodeSet, *, root_seed: int, config_hash: str,
                  patrol_dir: Path) -> None:
    import pyarrow.compute as pc

    frames = patrol_dir / "public" / "frames"

    for split in sorted(set(eps.public["split"].to_pylist())):
        in_split = pc.equal(eps.public["split"], split)
        pub = eps.public.filter(in_split)
        ids = pub["episode_id"]
        priv = eps.private.filter(pc.is_in(eps.private["episode_id"], value_set=ids))
        for family in sorted(set(pub["task_type"].to_pylist())):
            fam = pc.equal(pub["task_type"], family)
            fpub = pub.filter(fam)
            fpriv = priv.filter(pc.is_in(priv["episode_id"], value_set=fpub["episode_id"]))
            shards.write_family(out, split, family, fpub, fpriv, root_seed=root_seed, config_hash=config_hash)
        hist_ids = pc.unique(pc.list_flatten(pub["history_evidence_ids"]))
        rows = eps.history_rows.filter(pc.is_in(eps.history_rows["evidence_id"], value_set=hist_ids))
        rows = rows.sort_by([("evidence_id", "ascending")])
        order = seeding.secret_permutation(root_seed, rows.num_rows, "history", split)
        parquet_io.write_table(rows.take(order), shards.shard_path(out, "public", split, "history", 0),
                               schema="observation", tree="public", config_hash=config_hash,
                               extra={"seed_commitment": seeding.public_seed_commitment(root_seed)})
        if frames.is_dir():  # rendered only on request (build-scene --frame-every)
            ids = rows["frame_id"].to_pylist()
            patrol.copy_frames(frames, ids, out / "public" / split / "frames")
            patrol.copy_frames(patrol_dir / "private" / "frames", ids, out / "private" / split / "frames")


def build_config(scene_id: str, *, external: bool,
                 task_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The run configuration: every authored parameter the stages depend on."""
    return {
        "scene_id": scene_id,
        "scene_source": "external" if external else "catalog",
        "replay": params.values(tolerances.MANIFEST),
        "scene_split": _scene_split(scene_id, external),
        "benchmark": {k: v for k, v in params.values("build/default").items() if k != "dev_root_seed"},
        "household": {n: params.values(f"household/{n}") for n in
                      ("behaviour", "calibration", "definitions", "object_categories", "priors_fallback")},
        "observation": {n: params.values(f"observation/{n}") for n in ("detector", "patrol")},
        "tasks": {**params.values("tasks/tasks"), **(task_overrides or {})},
    }


def _scene_split(scene_id: str, external: bool) -> str:
    """``release`` or ``heldout`` for a catalog house; a user's own scene counts as release."""
    return "release" if external else catalog.entry(scene_id).split


def build_scene_stages(*, external: bool) -> list[Stage]:
    scene_inputs = ("scene", SCENE_ROOT_INPUT) if external else ("scene",)
    return [
        Stage("scene", scene_stage, config_keys=("scene_id", "scene_source"), uses_seed=False),
        Stage("scene_index", scene_index_stage, inputs=scene_inputs,
              config_keys=("scene_id", "replay"), uses_seed=False),
        Stage("priors", priors_stage, inputs=(SOURCES_INPUT,), uses_seed=False),
        Stage("worlds", worlds_stage, inputs=(*scene_inputs, "scene_index", "priors"),
              config_keys=("scene_id", "benchmark", "household")),
        Stage("patrol", patrol_stage, inputs=("scene_index", "worlds"),
              config_keys=("benchmark", "observation")),
        Stage("episodes", episodes_stage, inputs=("scene_index", "worlds", "patrol"),
              config_keys=("scene_id", "scene_split", "benchmark", "tasks")),
    ]


def external_inputs(scene_root: Path | None) -> dict[str, Path]:
    """External inputs of a build: the raw sources, and the user's scene root if any."""
    inputs = {SOURCES_INPUT: config.sources_root()}
    if scene_root is not None:
        inputs[SCENE_ROOT_INPUT] = Path(scene_root)
    return inputs
