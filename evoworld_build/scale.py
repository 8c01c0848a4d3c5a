"""Many-scene releases: the scenes manifest and the unit of work (one scene, three worlds).

A release build is a set of independent units, one per scene: run the scene's stages
(:func:`evoworld_build.pipeline.build_scene_stages`, cached by content hash), publish its
shards into ``<staging>/<scene>/`` and audit them once (every check that reads one scene).
:func:`run_scene_job` does one unit; :mod:`evoworld_build.executors` runs units in a
process pool or on Ray. A unit returns a small summary (paths and counts, never tables),
and records its completion in ``<staging>/<scene>/_scene_done.json`` (written last,
atomically), so a build killed at any point (SIGKILL included) resumes at the first scene
without a valid marker. A unit that raises records ``_scene_failed.json`` with the reason
and the build goes on; a later run retries it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from .errors import ConfigError, describe
from .parquet_io import atomic_write_json, canonical_json

DONE_MARKER = "_scene_done.json"
FAILED_MARKER = "_scene_failed.json"
EXCLUSIONS = "exclusions.json"
AUDIT_DIR = "audit"
#: Progress steps of one unit besides its pipeline stages.
AUDIT_STEP = "audit"

Progress = Callable[[str, str], None]


# ---------------------------------------------------------------------------------------
# Scenes manifest
# ---------------------------------------------------------------------------------------


def load_scene_manifest(path: Path) -> list[str]:
    """Scene ids of a scenes manifest (``{"scenes": {"value": [...], "provenance": ...}}``).

    A plain ``{"scenes": [...]}`` is accepted too. Every id must be a catalog house, once.
    Errors name the file, the entry and what was expected.
    """
    from . import catalog

    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ConfigError(describe("scenes manifest not found", file=path)) from exc
    except json.JSONDecodeError as exc:
        raise ConfigError(describe("scenes manifest is not valid JSON", file=path, line=exc.lineno,
                                   expected="JSON", found=exc.msg)) from exc
    scenes = doc.get("scenes") if isinstance(doc, dict) else None
    if isinstance(scenes, dict):
        scenes = scenes.get("value")
    if not isinstance(scenes, list) or not scenes or not all(isinstance(s, str) for s in scenes):
        msg = describe("scenes manifest lacks a list of scene ids", file=path, field="scenes",
                       expected='{"scenes": {"value": ["evo-house-000", ...], "provenance": "authored"}}',
                       found=type(scenes).__name__ if not isinstance(scenes, list) else scenes[:3])
        raise ConfigError(msg)
    known = {e.scene_id for e in catalog.load_catalog()}
    seen: set[str] = set()
    for i, sid in enumerate(scenes):
        if sid not in known:
            msg = describe("unknown scene id in scenes manifest", file=path, record=i, field="scenes",
                           expected="a scene of manifests/scenes/catalog.tsv (`evoworld scene list`)", found=sid)
            raise ConfigError(msg)
        if sid in seen:
            msg = describe("scene listed twice in scenes manifest", file=path, record=i, field="scenes", found=sid)
            raise ConfigError(msg)
        seen.add(sid)
    return list(scenes)


# ---------------------------------------------------------------------------------------
# The unit of work
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneJob:
    """What a worker needs to build one scene (picklable; paths are absolute strings)."""

    scene_id: str
    root_seed: int
    cache: str
    staging: str
    queries_per_day: int | None = None

    @property
    def folder(self) -> Path:
        return Path(self.staging) / self.scene_id


def scene_config(job: SceneJob) -> dict[str, Any]:
    from . import pipeline

    overrides = {"queries_per_scene_day": job.queries_per_day} if job.queries_per_day else None
    return pipeline.build_config(job.scene_id, external=False, task_overrides=overrides)


def job_key(job: SceneJob, cfg: dict[str, Any]) -> str:
    """What a completion marker must match: code, config and (one-way) seed."""
    from . import seeding
    from .stages import code_fingerprint, config_hash

    # The unit's audit is part of it, but audits/ is outside the stage cache's code folders
    # (an audit change must not rebuild the stages), so it is hashed here.
    payload = {"code": code_fingerprint(), "audits": code_fingerprint(("audits",)), "config": config_hash(cfg),
               "seed": seeding.derive_int(job.root_seed, "scene-job"), "scene": job.scene_id}
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()[:32]


def completed(job: SceneJob, key: str) -> dict[str, Any] | None:
    """The unit's summary when a valid completion marker is there (else None)."""
    marker = job.folder / DONE_MARKER
    if not marker.is_file():
        return None
    try:
        doc = json.loads(marker.read_text(encoding="utf-8"))
    except json.JSONDecodeError:
        return None
    return doc if doc.get("job_key") == key else None


def run_scene_job(job: SceneJob, progress: Any = None) -> dict[str, Any]:
    """Build, publish and audit one scene; returns its summary (small: paths and counts).

    ``progress`` is anything with ``put((scene_id, step))`` (a multiprocessing or Ray
    queue) or a callable ``(scene_id, step)``; it hears of every finished stage.
    Never raises for a failure of the scene itself: the summary says ``status: failed``
    with the reason, and ``_scene_failed.json`` records it.
    """
    emit = _emitter(progress, job.scene_id)
    start = time.perf_counter()
    try:
        cfg = scene_config(job)
        key = job_key(job, cfg)
        done = completed(job, key)
        if done is not None:
            emit("cached")
            return {**done, "status": "cached"}
        (job.folder / FAILED_MARKER).unlink(missing_ok=True)
        with one_cpu():
            summary = _build_and_audit(job, cfg, key, emit)
        summary["seconds"] = round(time.perf_counter() - start, 3)
        atomic_write_json(job.folder / DONE_MARKER, summary)
        return {**summary, "status": "built"}
    except Exception as exc:  # noqa: BLE001 - a failed scene is recorded and the build goes on
        reason = f"{type(exc).__name__}: {exc}"
        doc = {"scene_id": job.scene_id, "status": "failed", "reason": reason[:4000],
               "traceback": traceback.format_exc()[-4000:], "seconds": round(time.perf_counter() - start, 3)}
        try:
            atomic_write_json(job.folder / FAILED_MARKER, doc)
        except OSError:
            pass  # the summary still carries the reason
        return doc


#: Thread-count variables of the native math libraries (read when a library loads).
NATIVE_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_native_threads() -> Any:
    """OpenBLAS/OpenMP on one thread in this process: those already loaded (threadpoolctl;
    the returned limiter restores them) and those loaded later (the environment variables
    they read when they load; scipy brings its own OpenBLAS on first use)."""
    from threadpoolctl import threadpool_limits

    os.environ.update(dict.fromkeys(NATIVE_THREAD_VARS, "1"))
    return threadpool_limits(limits=1)


@contextlib.contextmanager
def one_cpu() -> Iterator[None]:
    """One unit, one CPU: the executor runs units side by side, one per core, so within a unit
    the patrol does not fork and the native math libraries run one thread. Their default (a
    thread per core in every unit) oversubscribes the cores, and OpenBLAS threads spin while
    they wait: two units on 2 cores took twice as long each (speed-up 1.0x from 1 to 2
    workers on 4 scenes; 2.0x with one thread per unit)."""
    from . import patrol

    env = {k: os.environ.get(k) for k in NATIVE_THREAD_VARS}
    limiter = limit_native_threads()
    try:
        with patrol.single_process():
            yield
    finally:
        limiter.restore_original_limits()
        for k, v in env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _emitter(progress: Any, scene_id: str) -> Callable[[str], None]:
    def emit(step: str) -> None:
        if progress is None:
            return
        try:
            if hasattr(progress, "put"):
                progress.put((scene_id, step))
            else:
                progress(scene_id, step)
        except Exception:  # noqa: BLE001 - progress is best effort, never fails a build
            pass

    return emit


def _build_and_audit(job: SceneJob, cfg: dict[str, Any], key: str, emit: Callable[[str], None]) -> dict[str, Any]:
    from . import catalog, pipeline, release
    from .cli_build import _publish_outputs
    from .parquet_io import read_json
    from .stages import config_hash, run_pipeline

    catalog.entry(job.scene_id)  # unknown ids fail here, with the catalog named
    result = run_pipeline(pipeline.build_scene_stages(external=False), config=cfg, root_seed=job.root_seed,
                          cache=Path(job.cache), external=pipeline.external_inputs(None),
                          on_stage=lambda r: emit(r.stage))
    _publish_outputs(result.outputs, job.folder)
    sb = release.SceneBuild(job.scene_id, job.folder, config_hash(cfg))
    audit = release.audit_scene(sb, job.root_seed, out_dir=job.folder / AUDIT_DIR)
    atomic_write_json(job.folder / EXCLUSIONS, dict(sorted(audit.excluded.items())))
    emit(AUDIT_STEP)
    episodes = read_json(result.outputs["episodes"] / "episodes_report.json")
    worlds = {r.stage: r.counts for r in result.records}.get("worlds", {})
    return {"scene_id": job.scene_id, "job_key": key, "config_hash": config_hash(cfg),
            "folder": str(job.folder), "days": int(cfg["benchmark"]["days"]),
            "state_changes": {k.removeprefix("events_"): int(v) for k, v in worlds.items()
                              if k.startswith("events_")},
            "episodes": int(sum(episodes["episodes"].values())),
            "episodes_by_family_split": episodes["episodes"],
            "excluded": len(audit.excluded), "audit": audit.summary,
            "stages": {r.stage: {"cache": r.cache, "seconds": r.seconds} for r in result.records}}


@dataclass
class SceneOutcome:
    """What the parent keeps of a finished unit."""

    scene_id: str
    status: str  # "built" | "cached" | "failed"
    summary: dict[str, Any]

    @property
    def ok(self) -> bool:
        return self.status in ("built", "cached")

    @property
    def reason(self) -> str | None:
        return self.summary.get("reason")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
