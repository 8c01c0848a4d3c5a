"""What the audits read: public shards (with file and row provenance), private shards and,
per scene, the private build products (scene index, household, worlds, patrol logs).

Two layouts are read:

- a build folder ``<out>/<scene>/`` (``public/<split>/<family>/part-*.parquet``,
  ``private/...``, ``stages/{scene_index,worlds,patrol}``), see ``BUILD-STATUS``;
- a release folder (``data/<config>/<split>-NNNNN-of-NNNNN.parquet``) plus its private
  evaluator bundle (the same ``data/`` layout for ``episode_private`` rows and
  ``scenes/<scene>/{index,worlds,patrol}``), written by :mod:`evoworld_build.release`.

Everything is loaded once; checks are pure functions of an :class:`AuditInputs`.
"""

from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from evoworld_build import parquet_io, schemas
from evoworld_build.errors import AuditError, describe

VARIANTS = ("static", "routine", "random")
HISTORY = "history"
#: Release shard names: ``<split>-00000-of-00001.parquet``.
RELEASE_SHARD = re.compile(r"^(?P<split>[a-z]+)-(?P<i>\d{5})-of-(?P<n>\d{5})\.parquet$")


@dataclass(frozen=True)
class PublicFile:
    """One public file: where it is, what it holds."""

    path: Path
    rel: str  # path relative to the audited root (what a user sees)
    kind: str  # "episodes", "history" or "other"
    split: str | None
    config: str | None


@dataclass
class SceneData:
    """Private build products of one scene (loaded lazily by the checks that need them)."""

    scene_id: str
    index_dir: Path
    worlds_dir: Path
    patrol_dir: Path

    @functools.cached_property
    def index(self):
        from evoworld_build.replay import SceneIndex

        return SceneIndex.load(self.index_dir)

    @functools.cached_property
    def profile(self) -> dict[str, Any]:
        return parquet_io.read_json(self.worlds_dir / "household_profile.json")

    @functools.cached_property
    def world_ids(self) -> dict[str, str]:
        return parquet_io.read_json(self.worlds_dir / "world_ids.json")

    @functools.cached_property
    def events(self) -> dict[str, pa.Table]:
        return {v: parquet_io.read_table(self.worlds_dir / "worlds" / f"{v}.parquet", schema="world_event")
                for v in VARIANTS}

    def private_log(self, variant: str) -> pa.Table:
        return _cached_log(self.patrol_dir / "private" / f"{variant}.parquet")

    def public_log(self, variant: str) -> pa.Table:
        return _cached_log(self.patrol_dir / "public" / f"{variant}.parquet")

    @functools.cached_property
    def timelines(self) -> dict[str, Any]:
        from evoworld_build.observation import WorldTimeline

        return {v: WorldTimeline.from_profile(self.index, self.profile, self.events[v], where=f"world {v}")
                for v in VARIANTS}

    @functools.cached_property
    def slot_row(self) -> dict[str, int]:
        return {s: i for i, s in enumerate(self.index.slots.slot_id.tolist())}


@functools.lru_cache(maxsize=8)
def _cached_log(path: Path) -> pa.Table:
    return parquet_io.read_table(path, schema="observation")


@dataclass(frozen=True)
class EpisodeHistory:
    """Every episode's ``history_evidence_ids`` flattened, for vectorised checks.

    Entry ``m`` is the ``m``-th referenced evidence id overall; the ids of episode ``i`` are
    entries ``offsets[i]:offsets[i + 1]`` in list order (a null list is empty).
    """

    offsets: np.ndarray  # (n_episodes + 1,) int64
    ids: np.ndarray  # (m,) object: evidence ids
    episode: np.ndarray  # (m,) int64: row of the episode in ``AuditInputs.public``
    rows: np.ndarray  # (m,) int64: row in ``AuditInputs.history`` (-1: not in the public history)

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)


def lookup(keys: Any, values: Any) -> np.ndarray:
    """(len(values),) int64 position of each value among ``keys`` (-1 when absent).

    The same as ``{k: i for i, k in enumerate(keys)}.get(v, -1)`` (the last of duplicate keys
    wins), vectorised: an Arrow hash lookup over the reversed keys for strings (the first
    match there is the last one here), a pandas index otherwise.
    """
    keys = np.asarray(keys, dtype=object)
    values = np.asarray(values, dtype=object)
    try:
        k = pa.array(keys[::-1], type=pa.string())
        v = pa.array(values, type=pa.string())
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return _lookup_pandas(keys, values)
    idx = pc.index_in(v, value_set=k).fill_null(-1).to_numpy(zero_copy_only=False).astype(np.int64)
    return np.where(idx >= 0, len(keys) - 1 - idx, -1).astype(np.int64)


def _lookup_pandas(keys: np.ndarray, values: np.ndarray) -> np.ndarray:
    index = pd.Index(keys)
    if not index.is_unique:
        keep = ~index.duplicated(keep="last")
        pos = np.flatnonzero(keep)
        found = index[keep].get_indexer(values)
        return np.where(found >= 0, pos[np.maximum(found, 0)], -1).astype(np.int64)
    return index.get_indexer(values).astype(np.int64)


@dataclass
class AuditInputs:
    """Everything one audit run reads.

    ``public`` holds every public episode row (all splits, families, scenes) plus two
    provenance columns ``_file`` (relative path) and ``_row`` (row number in that file);
    ``private`` the matching ``episode_private`` rows; ``history`` every public
    observation row with ``_file``/``_row``; ``files`` every public file.
    """

    root: Path
    layout: str  # "build" or "release"
    root_seed: int
    public: pa.Table
    private: pa.Table
    history: pa.Table
    files: list[PublicFile]
    scenes: dict[str, SceneData]
    release_manifest: dict[str, Any] | None = None
    private_root: Path | None = None
    notes: list[str] = field(default_factory=list)
    #: Public Parquet files as read (no provenance columns), by ``PublicFile.rel``: checks that
    #: scan whole files reuse these instead of reading them again.
    raw: dict[str, pa.Table] = field(default_factory=dict)

    def raw_table(self, f: PublicFile) -> pa.Table:
        """The public Parquet file ``f`` as written (read once at load)."""
        t = self.raw.get(f.rel)
        return t if t is not None else _read_raw(f.path)

    @functools.cached_property
    def joined(self) -> Any:
        """Public rows joined to their private row (pandas), one row per public episode."""
        pub = self.public.to_pandas()
        priv = self.private.to_pandas().drop_duplicates("episode_id")
        return pub.merge(priv, on="episode_id", how="left", suffixes=("", "_priv"), indicator=True)

    @property
    def episode_ids(self) -> list[str]:
        return self.public["episode_id"].to_pylist()

    @functools.cached_property
    def history_by_id(self) -> dict[str, int]:
        return {e: i for i, e in enumerate(self.history["evidence_id"].to_pylist())}

    @functools.cached_property
    def episode_history(self) -> EpisodeHistory:
        """The public episodes' history references, flattened and resolved to history rows."""
        col = self.public["history_evidence_ids"].combine_chunks() if self.public.num_rows else pa.array(
            [], pa.list_(pa.string()))
        lengths = pc.fill_null(pc.list_value_length(col), 0).to_numpy(zero_copy_only=False).astype(np.int64)
        offsets = np.zeros(len(lengths) + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        ids = np.asarray(pc.list_flatten(col).to_pylist(), dtype=object)
        episode = np.repeat(np.arange(len(lengths), dtype=np.int64), lengths)
        rows = lookup(self.history["evidence_id"].to_pylist(), ids)
        return EpisodeHistory(offsets, ids, episode, rows)

    def column(self, name: str) -> list[Any]:
        """``joined[name]`` as a list (cached): what the per-episode loops iterate over."""
        cache = self.__dict__.setdefault("_columns", {})
        if name not in cache:
            cache[name] = self.joined[name].tolist()
        return cache[name]


# ---------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------


def _with_provenance(table: pa.Table, rel: str) -> pa.Table:
    n = table.num_rows
    return table.append_column("_file", pa.array([rel] * n, pa.string())).append_column(
        "_row", pa.array(np.arange(n), pa.int64()))


def _concat(tables: list[pa.Table], schema: str, provenance: bool) -> pa.Table:
    if not tables:
        t = schemas.empty_table(schema)
        if schema == "observation":
            t = t.select(schemas.columns_with("observation", "public"))
        return _with_provenance(t, "") if provenance else t
    return pa.concat_tables(tables, promote_options="permissive")


def _read_raw(path: Path) -> pa.Table:
    """A public file as written (no schema coercion: a planted extra column must stay visible)."""
    return pq.read_table(path)


def load_build(scene_dir: Path, root_seed: int) -> AuditInputs:
    """Audit inputs of one built scene folder ``<out>/<scene>``."""
    scene_dir = Path(scene_dir)
    if not (scene_dir / "public").is_dir() or not (scene_dir / "private").is_dir():
        msg = describe("not a build folder", file=scene_dir,
                       expected="public/ and private/ shard trees (evoworld build-scene --out ...)",
                       found=sorted(p.name for p in scene_dir.iterdir()) if scene_dir.is_dir() else "missing")
        raise AuditError(msg)
    files, pubs, hist, privs = [], [], [], []
    raw: dict[str, pa.Table] = {}
    for path in sorted((scene_dir / "public").rglob("*.parquet")):
        rel = path.relative_to(scene_dir).as_posix()
        split, family = path.parent.parent.name, path.parent.name
        kind = "history" if family == HISTORY else "episodes"
        files.append(PublicFile(path, rel, kind, split, family))
        raw[rel] = _read_raw(path)
        (hist if kind == "history" else pubs).append(_with_provenance(raw[rel], rel))
    for path in sorted(p for p in (scene_dir / "public").rglob("*") if p.is_file() and p.suffix != ".parquet"):
        files.append(PublicFile(path, path.relative_to(scene_dir).as_posix(), "other", None, None))
    for path in sorted((scene_dir / "private").rglob("*.parquet")):
        privs.append(parquet_io.read_table(path, schema="episode_private"))
    stages = scene_dir / "stages"
    scene = SceneData(scene_dir.name, stages / "scene_index" / "index", stages / "worlds", stages / "patrol")
    return AuditInputs(scene_dir, "build", root_seed, _concat(pubs, "episode_public", True),
                       _concat(privs, "episode_private", False), _concat(hist, "observation", True), files,
                       {scene_dir.name: scene}, raw=raw)


def load_release(release_dir: Path, private_dir: Path | None, root_seed: int) -> AuditInputs:
    """Audit inputs of a release folder and (optionally) its private evaluator bundle."""
    release_dir = Path(release_dir)
    if not (release_dir / "data").is_dir():
        msg = describe("not a release folder", file=release_dir, expected="a data/<config>/ tree",
                       fix="pass a folder written by `evoworld release`")
        raise AuditError(msg)
    files, pubs, hist = [], [], []
    raw: dict[str, pa.Table] = {}
    for path in sorted(p for p in release_dir.rglob("*") if p.is_file()):
        rel = path.relative_to(release_dir).as_posix()
        m = RELEASE_SHARD.match(path.name) if rel.startswith("data/") else None
        if m is None:
            files.append(PublicFile(path, rel, "other", None, None))
            continue
        config = path.parent.name
        kind = "history" if config == HISTORY else "episodes"
        files.append(PublicFile(path, rel, kind, m["split"], config))
        raw[rel] = _read_raw(path)
        (hist if kind == "history" else pubs).append(_with_provenance(raw[rel], rel))
    manifest_path = release_dir / "release_manifest.json"
    manifest = parquet_io.read_json(manifest_path) if manifest_path.is_file() else None
    privs, scenes, notes = [], {}, []
    if private_dir is not None and Path(private_dir).is_dir():
        private_dir = Path(private_dir)
        for path in sorted((private_dir / "data").rglob("*.parquet")):
            privs.append(parquet_io.read_table(path, schema="episode_private"))
        for sdir in sorted(p for p in (private_dir / "scenes").glob("*") if p.is_dir()):
            scenes[sdir.name] = SceneData(sdir.name, sdir / "index", sdir / "worlds", sdir / "patrol")
    else:
        notes.append("no private evaluator bundle given: validity checks that need answers are skipped")
        private_dir = None
    return AuditInputs(release_dir, "release", root_seed, _concat(pubs, "episode_public", True),
                       _concat(privs, "episode_private", False), _concat(hist, "observation", True), files,
                       scenes, manifest, private_dir, notes, raw)


def default_private_dir(release_dir: Path) -> Path:
    """Where :mod:`evoworld_build.release` writes the private bundle of a release folder."""
    release_dir = Path(release_dir)
    return release_dir.with_name(release_dir.name + "-private")


def load(path: Path, root_seed: int, private_dir: Path | None = None) -> AuditInputs:
    """A build folder or a release folder, whichever ``path`` is."""
    path = Path(path)
    if (path / "data").is_dir():
        return load_release(path, private_dir or default_private_dir(path), root_seed)
    return load_build(path, root_seed)


def canonical_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)
