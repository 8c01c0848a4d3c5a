"""Export a build in the paper's reference-code layout, so agents written for it run on ours.

Layout (``research/reference-implementation.md`` sections 2-3), public part::

    <out>/manifest.json
    <out>/episodes/{train,val,test}.jsonl      native public episode rows
    <out>/scenes/<scene>/objects.json          [{object_id, category, candidate_states}]

and, only with ``private_out``, the evaluator's rows in a folder of their own (the
reference code shipped ``private/`` inside its release tree; we never do)::

    <private_out>/private/{train,val,test}.jsonl   same order and ids as episodes/

Field names follow the reference contract; values come from our public and private shards.
Frames are not rendered by default builds, so ``rgb``/``depth`` are null.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from . import params, parquet_io
from .errors import UsageError, describe
from .replay import SceneIndex
from .tasks import room_of

SPLITS = ("train", "val", "test")
HISTORY = "history"

#: Every public episode column and the reference field that carries it (the round trip).
PUBLIC_FIELD_MAP: dict[str, str] = {
    "episode_id": "id", "scene_id": "scene", "object_id": "target.object_id",
    "target_category": "target.category", "target_description": "target.description",
    "query_time": "query_time", "history_evidence_ids": "history[].evidence_id",
    "candidate_states": "candidate_states[].state_id", "start_pose": "start.position/rotation_wxyz",
    "budget_path_m": "navigation_budget.max_distance_m",
    "budget_inspections": "navigation_budget.max_inspections",
    "budget_time_s": "navigation_budget.max_seconds", "task_type": "task_type",
    "pair_group_id": "pair_group_id", "query_id": "query_id", "split": "split",
    "household_id": "household_id", "success_radius_m": "success_radius_m",
    "language_goal": "language_goal", "question": "question", "answer_type": "answer_type",
    "schema_version": "schema_version",
}


def yaw_pitch_quat_wxyz(yaw: float, pitch: float = 0.0) -> list[float]:
    """Rotation (w, x, y, z) of yaw about +z then pitch about the camera's y axis."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(-pitch / 2), math.sin(-pitch / 2)
    return [round(cy * cp, 6), round(-sy * sp, 6), round(cy * sp, 6), round(sy * cp, 6)]


def _read_tree(scene_out: Path, tree: str, split: str) -> pa.Table | None:
    files = sorted(p for p in (scene_out / tree / split).glob("*/*.parquet") if p.parent.name != HISTORY)
    tables = [pq.read_table(p) for p in files]
    return pa.concat_tables([t.replace_schema_metadata(None) for t in tables]) if tables else None


def _state_table(index: SceneIndex, root_seed: int, scene_id: str) -> dict[str, dict[str, Any]]:
    from .observation import receptacle_state_id

    out = {}
    vps = index.viewpoints.sort_values(["receptacle_id", "rank"]).groupby("receptacle_id").head(1)
    best = {r.receptacle_id: r for r in vps.itertuples()}
    for r in index.receptacles.itertuples():
        if r.status != "kept":
            continue
        v = best.get(r.receptacle_id)
        view = None if v is None else {"position": [float(v.x), float(v.y), float(v.z)],
                                       "rotation_wxyz": yaw_pitch_quat_wxyz(float(v.yaw), float(v.pitch))}
        out[receptacle_state_id(root_seed, scene_id, r.receptacle_id)] = {
            "room": room_of(r.region_id),
            "receptacle_category": r.name, "relation": "in" if r.kind == "interior" else "on",
            "viewpoint": view}
    return out


def public_row(ep: dict[str, Any], history: dict[str, dict[str, Any]], states: dict[str, dict[str, Any]],
               max_steps: int) -> dict[str, Any]:
    """One native public episode row from an ``episode_public`` row."""
    hist = []
    for e in ep["history_evidence_ids"] or []:
        h = history[e]
        pose = h["camera_pose"] or [math.nan] * 5
        row = {"evidence_id": e, "timestamp": h["t"], "rgb": None, "depth": None,
               "camera_pose": {"position": pose[:3], "rotation_wxyz": yaw_pitch_quat_wxyz(pose[3], pose[4])},
               "visible": h["outcome"] == "seen", "confidence": h["confidence"], "coverage": h["coverage"]}
        if row["visible"]:
            row["location"] = h["state_id"]
        hist.append(row)
    cands = [{"state_id": s, **states[s]} for s in ep["candidate_states"] if s != "unknown"]
    cands.append({"state_id": "unknown", "relation": "unobserved"})
    x, y, z, yaw = ep["start_pose"]
    out = {
        "id": ep["episode_id"], "scene": ep["scene_id"], "household_id": ep["household_id"],
        "target": {"object_id": ep["object_id"], "category": ep["target_category"],
                   "description": ep["target_description"]},
        "query_time": ep["query_time"], "history": hist, "candidate_states": cands,
        "start": {"view_id": f"start_{ep['episode_id']}", "position": [x, y, z],
                  "rotation_wxyz": yaw_pitch_quat_wxyz(yaw)},
        "navigation_budget": {"max_steps": max_steps, "max_distance_m": ep["budget_path_m"],
                              "max_inspections": ep["budget_inspections"], "max_seconds": ep["budget_time_s"]},
        "task_type": ep["task_type"], "pair_group_id": ep["pair_group_id"], "query_id": ep["query_id"],
        "split": ep["split"], "success_radius_m": ep["success_radius_m"],
        "schema_version": ep["schema_version"],
    }
    if ep["task_type"] == "VLN":
        out["language_goal"] = ep["language_goal"]
        out["goal_constraints"] = {"room_hint": None, "requires_visual_verification": True}
    if ep["task_type"] == "EQA":
        out["question"], out["answer_type"] = ep["question"], ep["answer_type"]
    if ep["task_type"] == "N5":
        out["generalization_split"] = "held_out"
    return out


def private_row(ep: dict[str, Any], ans: dict[str, Any]) -> dict[str, Any]:
    """The native evaluator row of an episode (never written next to the public rows)."""
    schedule = json.loads(ans["n4_schedule"]) if ans.get("n4_schedule") else []
    return {"id": ep["episode_id"], "scene": ep["scene_id"], "target_object": ep["object_id"],
            "current_state": ans["current_state"], "mobility_regime": ans["mobility"],
            "world": ans["world_variant"], "history_world": ans["world_variant"],
            "evolution_during_execution": ep["task_type"] == "N4",
            "dynamic_denominator_member": bool(ans.get("dynamic_member")),
            "hidden_future_events": [{"timestamp": ep["query_time"] + r["time_s"], "next_state": r["to_state"]}
                                     for r in schedule],
            "private_answer": ans.get("eqa_answer")}


def export_reference(scene_out: Path, out: Path, *, root_seed: int, private_out: Path | None = None
                     ) -> dict[str, int]:
    """Write ``scene_out`` (a ``build/<scene>`` folder) in the reference layout; returns row counts."""
    scene_out, out = Path(scene_out), Path(out)
    index_dir = scene_out / "stages" / "scene_index" / "index"
    if not index_dir.is_dir():
        msg = describe("not a build folder", file=scene_out, expected="build/<scene> with stages/scene_index",
                       fix="run evoworld build-scene first and pass its build/<scene> folder")
        raise UsageError(msg)
    if private_out is not None and Path(private_out).resolve().is_relative_to(out.resolve()):
        msg = describe("the private export must not live inside the public one", file=private_out,
                       fix="pass a --private-out folder outside --out")
        raise UsageError(msg)
    index = SceneIndex.load(index_dir)
    max_steps = int(params.value("evaluation/evaluation", "max_steps"))
    counts: dict[str, int] = {}
    scene_ids: set[str] = set()
    for split in SPLITS:
        pub = _read_tree(scene_out, "public", split)
        if pub is None:
            continue
        hist_path = scene_out / "public" / split / HISTORY / "part-00000.parquet"
        history = {r["evidence_id"]: r for r in pq.read_table(hist_path).to_pylist()}
        rows = sorted(pub.to_pylist(), key=lambda r: r["episode_id"])
        scene_ids.update(r["scene_id"] for r in rows)
        states = _state_table(index, root_seed, rows[0]["scene_id"])
        text = "".join(json.dumps(public_row(r, history, states, max_steps), sort_keys=True) + "\n" for r in rows)
        parquet_io.atomic_write_text(out / "episodes" / f"{split}.jsonl", text)
        counts[split] = len(rows)
        if private_out is not None:
            priv = {r["episode_id"]: r for r in _read_tree(scene_out, "private", split).to_pylist()}
            ptext = "".join(json.dumps(private_row(r, priv[r["episode_id"]]), sort_keys=True) + "\n" for r in rows)
            parquet_io.atomic_write_text(Path(private_out) / "private" / f"{split}.jsonl", ptext)
    _write_objects(scene_out, out, scene_ids)
    parquet_io.atomic_write_json(out / "manifest.json", {
        "name": "evoworld-bench (reference layout export)", "format": "native_jsonl",
        "schema_version": "1.0.0", "scenes": sorted(scene_ids), "episodes": counts,
        "observation_backend": "evoworld_build ray-cast observation model",
        "release_status": "export", "privacy": "public rows only; evaluator rows are exported separately"})
    return counts


def _write_objects(scene_out: Path, out: Path, scene_ids: set[str]) -> None:
    cands: dict[str, dict[str, Any]] = {}
    for split in SPLITS:
        pub = _read_tree(scene_out, "public", split)
        for r in [] if pub is None else pub.select(["object_id", "target_category", "candidate_states"]).to_pylist():
            cands[r["object_id"]] = {"object_id": r["object_id"], "category": r["target_category"],
                                     "candidate_states": r["candidate_states"]}
    for sid in scene_ids:
        parquet_io.atomic_write_json(out / "scenes" / sid / "objects.json",
                                     [cands[k] for k in sorted(cands)])
