"""The deterministic stage runner: declared inputs/outputs, content-addressed cache, resume.

A :class:`Stage` wraps a pure function ``func(ctx) -> counts``. It reads its declared inputs
(``ctx.inputs[name]``: folders written by upstream stages, or external files/folders) and
writes its outputs into ``ctx.out`` through :mod:`evoworld_build.parquet_io`; it returns
row counts for the run log. Its cache key hashes the stage name and version, the code
version, its config and the keys (or content hashes) of its inputs, so a change anywhere
upstream re-runs everything downstream and nothing else.

Outputs are written into a temporary folder beside the cache entry and renamed into place
only when the stage finished: an exception, Ctrl-C or SIGKILL leaves no partial entry, and
the next run resumes at the first stage without one.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__, seeding
from .config import REPO_ROOT
from .errors import StageError
from .parquet_io import UMASK, atomic_write_json, canonical_json

log = logging.getLogger(__name__)

DONE_MARKER = "_stage.json"


#: Folders whose contents define what the code does; any change there invalidates the cache.
CODE_FOLDERS = ("evoworld_build", "adapters", "schemas", "manifests")


@functools.cache
def code_fingerprint(folders: tuple[str, ...] = CODE_FOLDERS) -> str:
    """Package version plus a hash of the code and data files under ``folders`` (default:
    those that define stage behaviour).

    Hashing the files (not only the version string) means an edited stage never serves a
    stale cached output; the price is that any code change re-runs every stage once.
    """
    h = hashlib.sha256(__version__.encode())
    for folder in folders:
        for path in sorted((REPO_ROOT / folder).rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc":
                h.update(path.relative_to(REPO_ROOT).as_posix().encode() + b"\0" + path.read_bytes())
    return f"{__version__}+{h.hexdigest()[:16]}"


def config_hash(config: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of ``config`` (key order does not matter)."""
    return hashlib.sha256(canonical_json(dict(config)).encode()).hexdigest()


def hash_path(path: Path) -> str:
    """Content hash of a file, or of a folder tree (relative names + file contents)."""
    h = hashlib.sha256()
    path = Path(path)
    if path.is_file():
        files = [path]
        base = path.parent
    elif path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file())
        base = path
    else:
        msg = f"stage input {path} does not exist; expected a file or folder"
        raise StageError(msg)
    for f in files:
        h.update(f.relative_to(base).as_posix().encode() + b"\0")
        with open(f, "rb") as fh:
            while block := fh.read(1 << 20):
                h.update(block)
        h.update(b"\0")
    return h.hexdigest()


@dataclass
class StageContext:
    """What a stage function sees: its inputs, its config, its output folder and seed tree."""

    stage: str
    inputs: dict[str, Path]
    config: dict[str, Any]
    out: Path
    root_seed: int

    def rng(self, *keys: seeding.Key) -> np.random.Generator:
        """A generator keyed by this stage's name plus ``keys``."""
        return seeding.rng(self.root_seed, self.stage, *keys)


@dataclass(frozen=True)
class Stage:
    """A pipeline stage: a pure function with declared inputs, outputs and config.

    ``inputs`` name upstream stages or external inputs given to :func:`run_pipeline`;
    ``config_keys`` select the part of the run config this stage depends on (only those
    enter its cache key); bump ``version`` whenever the function's behaviour changes.
    """

    name: str
    func: Callable[[StageContext], Mapping[str, int] | None]
    inputs: tuple[str, ...] = ()
    config_keys: tuple[str, ...] = ()
    version: str = "1"
    uses_seed: bool = True


@dataclass
class StageRecord:
    stage: str
    key: str
    cache: str  # "hit" | "miss"
    seconds: float
    counts: dict[str, int] = field(default_factory=dict)
    path: str = ""


@dataclass
class RunResult:
    outputs: dict[str, Path]
    records: list[StageRecord]

    def log_dict(self) -> dict[str, Any]:
        return {"code_version": code_fingerprint(),
                "stages": [r.__dict__ for r in self.records]}


def _stage_key(stage: Stage, config: Mapping[str, Any], input_keys: Mapping[str, str],
               root_seed: int) -> str:
    missing = [k for k in stage.config_keys if k not in config]
    if missing:
        msg = f"stage '{stage.name}' needs config keys {missing}; the run config has {sorted(config)}"
        raise StageError(msg)
    payload = {
        "stage": stage.name,
        "stage_version": stage.version,
        "code_version": code_fingerprint(),
        "config": {k: config[k] for k in stage.config_keys},
        "inputs": dict(sorted(input_keys.items())),
        # The seed enters the key through a one-way derivation, never in clear.
        "seed": seeding.derive_int(root_seed, "cache-key") if stage.uses_seed else None,
    }
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()[:32]


def _check_order(stages: Iterable[Stage], external: Mapping[str, Path]) -> None:
    seen = set(external)
    for stage in stages:
        unknown = [i for i in stage.inputs if i not in seen]
        if unknown:
            msg = (f"stage '{stage.name}' reads {unknown}, which no earlier stage or external "
                   f"input provides (known: {sorted(seen)}); reorder the pipeline or add the input")
            raise StageError(msg)
        if stage.name in seen:
            msg = f"two pipeline steps are named '{stage.name}'; stage names must be unique"
            raise StageError(msg)
        seen.add(stage.name)


def run_pipeline(stages: list[Stage], *, config: Mapping[str, Any], root_seed: int,
                 cache: Path, external: Mapping[str, Path] | None = None,
                 on_stage: Callable[[StageRecord], None] | None = None) -> RunResult:
    """Run ``stages`` in order; cached stages are skipped; returns their output folders."""
    external = {k: Path(v) for k, v in (external or {}).items()}
    _check_order(stages, external)
    keys: dict[str, str] = {name: hash_path(p) for name, p in external.items()}
    outputs: dict[str, Path] = dict(external)
    records: list[StageRecord] = []
    for stage in stages:
        key = _stage_key(stage, config, {i: keys[i] for i in stage.inputs}, root_seed)
        final = Path(cache) / stage.name / key
        start = time.perf_counter()
        if (final / DONE_MARKER).is_file():
            counts = json.loads((final / DONE_MARKER).read_text())["counts"]
            record = StageRecord(stage.name, key, "hit", 0.0, counts, str(final))
        else:
            counts = _run_one(stage, key, final, outputs, config, root_seed)
            record = StageRecord(stage.name, key, "miss", round(time.perf_counter() - start, 3),
                                 counts, str(final))
        keys[stage.name] = key
        outputs[stage.name] = final
        records.append(record)
        log.info("stage %s: cache %s (%.2fs)", stage.name, record.cache, record.seconds)
        if on_stage is not None:
            on_stage(record)
    return RunResult(outputs, records)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _remove_stale(folder: Path, key: str) -> None:
    """Delete temp folders of this key left by killed runs (never those of live processes)."""
    for stale in folder.glob(f".{key}.*.tmp"):
        parts = stale.name.split(".")
        pid = int(parts[2]) if len(parts) > 3 and parts[2].isdigit() else None
        if pid is None or (pid != os.getpid() and not _pid_alive(pid)):
            shutil.rmtree(stale, ignore_errors=True)


def _run_one(stage: Stage, key: str, final: Path, outputs: Mapping[str, Path],
             config: Mapping[str, Any], root_seed: int) -> dict[str, int]:
    final.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(final.parent, key)
    tmp = Path(tempfile.mkdtemp(prefix=f".{key}.{os.getpid()}.", suffix=".tmp", dir=final.parent))
    tmp.chmod(0o777 & ~UMASK)  # mkdtemp makes 0700; cached outputs are meant to be shared
    try:
        ctx = StageContext(stage.name, {i: outputs[i] for i in stage.inputs},
                           {k: config[k] for k in stage.config_keys}, tmp, root_seed)
        counts = {k: int(v) for k, v in (stage.func(ctx) or {}).items()}
        atomic_write_json(tmp / DONE_MARKER, {"stage": stage.name, "key": key, "counts": counts})
        if final.exists() and not (final / DONE_MARKER).is_file():
            shutil.rmtree(final)  # an older incomplete entry without a marker
        try:
            tmp.rename(final)
        except OSError:
            # Another process finished the same stage first; the outputs are identical
            # (same key), so keep theirs.
            if not (final / DONE_MARKER).is_file():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return counts


def write_run_log(result: RunResult, path: Path) -> Path:
    return atomic_write_json(path, result.log_dict())
