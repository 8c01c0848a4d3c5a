"""The stages of ``evoworld build-scene`` and how they connect.

Each stage function is pure in the stage-runner sense (:mod:`evoworld_build.stages`): it
reads its declared inputs, writes into ``ctx.out`` and returns row counts. The list
:func:`build_scene_stages` is the single place that says which stage feeds which.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from . import catalog, params, replay, scene_map, tolerances
from .stages import Stage, StageContext

SCENE_ROOT_INPUT = "scene_root"  # external input: a user's hssd-hab folder (optional)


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


def build_config(scene_id: str, *, external: bool) -> dict[str, Any]:
    """The run configuration: every authored parameter the stages depend on."""
    return {
        "scene_id": scene_id,
        "scene_source": "external" if external else "catalog",
        "replay": params.values(tolerances.MANIFEST),
        "benchmark": params.values("build/default"),
    }


def build_scene_stages(*, external: bool) -> list[Stage]:
    scene_inputs = ("scene", SCENE_ROOT_INPUT) if external else ("scene",)
    return [
        Stage("scene", scene_stage, config_keys=("scene_id", "scene_source"), uses_seed=False),
        Stage("scene_index", scene_index_stage, inputs=scene_inputs,
              config_keys=("scene_id", "replay"), uses_seed=False),
    ]


def external_inputs(scene_root: Path | None) -> dict[str, Path]:
    return {SCENE_ROOT_INPUT: Path(scene_root)} if scene_root is not None else {}
