"""Where release units run: a local process pool (the default) or Ray.

A unit is one scene with its three worlds (:func:`evoworld_build.scale.run_scene_job`).
Both executors take the same jobs and hand back the same small summaries; nothing about
a unit's output depends on where or in which order it ran, and the release merges scenes
in sorted id order, so local and Ray builds of one manifest are byte-identical.

- :class:`LocalExecutor`: ``workers`` processes (``spawn``; each dies with its parent,
  so a killed build leaves no orphan writing into the staging folder).
- :class:`RayExecutor`: Ray tasks on an existing cluster (``address``, e.g. ``auto`` or
  ``head:6379``) or on a local Ray started for the run and shut down after it. On a
  cluster, every node needs evoworld-build installed and the cache and staging folders
  on a shared filesystem at the same paths.

Progress: each unit reports every finished stage (and its audit) through a queue; the
parent drains it into ``on_progress(scene_id, step)``.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from .errors import MissingDependencyError, UsageError, describe
from .scale import SceneJob, SceneOutcome, run_scene_job

OnProgress = Callable[[str, str], None]
OnDone = Callable[[SceneOutcome], None]
EXECUTORS = ("local", "ray")
#: How often (s) the parent looks for progress messages while units run.
POLL_S = 0.5


def _outcome(job: SceneJob, summary: dict[str, Any]) -> SceneOutcome:
    return SceneOutcome(job.scene_id, str(summary.get("status", "failed")), summary)


def _crashed(job: SceneJob, exc: BaseException) -> SceneOutcome:
    """A unit whose worker died (killed, out of memory): recorded like any failure."""
    reason = f"worker died: {type(exc).__name__}: {exc}"
    return SceneOutcome(job.scene_id, "failed", {"scene_id": job.scene_id, "status": "failed", "reason": reason})


def _drain(q: Any, on_progress: OnProgress | None) -> None:
    while True:
        try:
            sid, step = q.get_nowait()
        except (queue_mod.Empty, EOFError, OSError):
            return
        except Exception:  # noqa: BLE001 - ray.util.queue.Empty is not queue.Empty
            return
        if on_progress is not None:
            on_progress(sid, step)


# ---------------------------------------------------------------------------------------
# Local process pool
# ---------------------------------------------------------------------------------------

_PROGRESS: Any = None


def _die_with_parent() -> None:
    """Linux: the kernel SIGKILLs this worker when the process that started it dies."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(Exception):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)


def _init_worker(progress: Any) -> None:
    global _PROGRESS
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _PROGRESS = progress


def _pool_job(job: SceneJob) -> dict[str, Any]:
    return run_scene_job(job, _PROGRESS)


class LocalExecutor:
    """Units in ``workers`` local processes (one unit per process at a time)."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, int(workers or os.cpu_count() or 1))

    def run(self, jobs: Sequence[SceneJob], *, on_progress: OnProgress | None = None,
            on_done: OnDone | None = None) -> list[SceneOutcome]:
        if not jobs:
            return []
        ctx = mp.get_context("spawn")
        progress = ctx.Queue()
        outcomes: list[SceneOutcome] = []
        with ProcessPoolExecutor(max_workers=min(self.workers, len(jobs)), mp_context=ctx,
                                 initializer=_init_worker, initargs=(progress,)) as pool:
            futures = {pool.submit(_pool_job, job): job for job in jobs}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
                _drain(progress, on_progress)
                for fut in sorted(done, key=lambda f: futures[f].scene_id):
                    job = futures[fut]
                    try:
                        out = _outcome(job, fut.result())
                    except Exception as exc:  # noqa: BLE001 - BrokenProcessPool and the like
                        out = _crashed(job, exc)
                    outcomes.append(out)
                    if on_done is not None:
                        on_done(out)
            _drain(progress, on_progress)
        return sorted(outcomes, key=lambda o: o.scene_id)


# ---------------------------------------------------------------------------------------
# Ray
# ---------------------------------------------------------------------------------------


def import_ray() -> Any:
    """``ray``, or a MissingDependencyError saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        msg = ("the Ray executor needs Ray: pip install 'evoworld-build[ray]' (or pip install ray), "
               "or use --executor local")
        raise MissingDependencyError(msg) from exc
    return ray


class RayExecutor:
    """Units as Ray tasks (``num_cpus=1`` each) on ``address`` or on a local Ray.

    ``workers`` caps the units in flight (default: all, the cluster schedules them); for a
    local Ray it is also the number of CPUs the local cluster gets.
    """

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None,
                 object_store_bytes: int = 100 * 2**20) -> None:
        self.workers = int(workers) if workers else None
        self.address = address
        self.object_store_bytes = object_store_bytes  # units return small dicts only

    def _init(self, ray: Any) -> bool:
        """Connect or start; True when this executor started (and must stop) Ray."""
        if ray.is_initialized():
            return False
        if self.address:
            try:
                ray.init(address=self.address, log_to_driver=False, configure_logging=False)
            except Exception as exc:  # noqa: BLE001 - Ray raises ConnectionError, RuntimeError, ...
                msg = describe("cannot connect to the Ray cluster", field="--address", found=self.address,
                               expected="the address of a running Ray head (ray start --head; e.g. auto or host:6379)",
                               fix=f"{type(exc).__name__}: {str(exc)[:300]}")
                raise UsageError(msg) from exc
            return True
        ray.init(num_cpus=self.workers or os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                 configure_logging=False, object_store_memory=self.object_store_bytes)
        return True

    def run(self, jobs: Sequence[SceneJob], *, on_progress: OnProgress | None = None,
            on_done: OnDone | None = None) -> list[SceneOutcome]:
        if not jobs:
            return []
        ray = import_ray()
        started = self._init(ray)
        try:
            from ray.util.queue import Queue

            progress = Queue()
            remote = ray.remote(num_cpus=1, max_retries=0)(run_scene_job)
            todo = sorted(jobs, key=lambda j: j.scene_id)
            cap = self.workers or len(todo)
            in_flight: dict[Any, SceneJob] = {}
            outcomes: list[SceneOutcome] = []
            while todo or in_flight:
                while todo and len(in_flight) < cap:
                    job = todo.pop(0)
                    in_flight[remote.remote(job, progress)] = job
                done, _ = ray.wait(list(in_flight), num_returns=1, timeout=POLL_S)
                _drain(progress, on_progress)
                for ref in done:
                    job = in_flight.pop(ref)
                    try:
                        out = _outcome(job, ray.get(ref))
                    except Exception as exc:  # noqa: BLE001 - a dead worker is a failed unit
                        out = _crashed(job, exc)
                    outcomes.append(out)
                    if on_done is not None:
                        on_done(out)
            time.sleep(0.1)
            _drain(progress, on_progress)
            return sorted(outcomes, key=lambda o: o.scene_id)
        finally:
            if started:
                ray.shutdown()


def make_executor(kind: str, *, workers: int | None = None, address: str | None = None) -> Any:
    """``local`` or ``ray`` (``address`` only for ray)."""
    if kind == "local":
        if address:
            msg = describe("--address is for the Ray executor", field="--address", found=address,
                           fix="add --executor ray, or drop --address")
            raise UsageError(msg)
        return LocalExecutor(workers)
    if kind == "ray":
        import_ray()
        return RayExecutor(workers, address)
    raise UsageError(describe("unknown executor", field="--executor", expected=list(EXECUTORS), found=kind))


# ---------------------------------------------------------------------------------------
# Building a release's scenes
# ---------------------------------------------------------------------------------------


def scene_build(outcome: SceneOutcome) -> Any:
    """The :class:`evoworld_build.release.SceneBuild` of a finished unit (its audit included)."""
    import json
    from pathlib import Path

    from . import release
    from .scale import AUDIT_DIR, EXCLUSIONS

    s = outcome.summary
    folder = Path(s["folder"])
    excluded = json.loads((folder / EXCLUSIONS).read_text(encoding="utf-8"))
    audit = release.SceneAudit(excluded, s["audit"], int(s["episodes"]), folder / AUDIT_DIR)
    return release.SceneBuild(outcome.scene_id, folder, s["config_hash"], audit)


def build_scenes(scene_ids: Sequence[str], *, root_seed: int, cache: Any, staging: Any,
                 queries_per_day: int | None = None, executor: Any = None,
                 on_progress: OnProgress | None = None,
                 on_done: OnDone | None = None) -> tuple[list[Any], dict[str, str], list[SceneOutcome]]:
    """Build, publish and audit every scene (resuming finished ones) with ``executor``.

    Returns (SceneBuilds of the scenes that succeeded, sorted by id; failed scene -> reason;
    every outcome). Scenes run in any order; nothing returned depends on it.
    """
    from pathlib import Path

    from . import catalog

    for sid in scene_ids:
        catalog.entry(sid)  # unknown ids fail before anything starts
    if len(set(scene_ids)) != len(scene_ids):
        dup = sorted({s for s in scene_ids if list(scene_ids).count(s) > 1})
        raise UsageError(describe("scene listed twice", field="--scene", found=dup))
    staging, cache = Path(staging).resolve(), Path(cache).resolve()
    staging.mkdir(parents=True, exist_ok=True)
    jobs = [SceneJob(sid, int(root_seed), str(cache), str(staging), queries_per_day) for sid in sorted(scene_ids)]
    outcomes = (executor or LocalExecutor()).run(jobs, on_progress=on_progress, on_done=on_done)
    builds = [scene_build(o) for o in outcomes if o.ok]
    failed = {o.scene_id: str(o.reason) for o in outcomes if not o.ok}
    return builds, failed, outcomes
