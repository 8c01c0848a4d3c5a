"""Versioned dataset releases: a public folder in the Hugging Face layout and a separate
private evaluator bundle.

Public folder ``<out>/<name>-<version>/``::

    data/<config>/<split>-NNNNN-of-NNNNN.parquet   config = protocol (P, N1..N5, VLN, EQA) or history
    README.md                 dataset card, YAML front matter (configs, splits, sizes, licence, citations)
    croissant.json            Croissant 1.0 JSON-LD, sha256 per file, RAI fields (validated by mlcroissant)
    sources/<source>.json     source accounting of the build (N_raw, N_std, N_used, N_ref ...)
    assumptions.json          every authored parameter (manifests/**/*.json) with its provenance
    audit/audit_summary.json  outcome of every audit check; excluded episodes counted by reason
    figures/change_density.png  relocations per hour of day, routine vs random worlds
    release_manifest.json     version, seed commitment, config hash, canary, every file + sha256
    SHA256SUMS                checksum manifest (``sha256sum -c`` format)

Private bundle ``<out>/<name>-<version>-private/`` (never inside the public folder):
``data/<config>/<split>-...parquet`` (``episode_private`` rows), ``scenes/<scene>/{index,
worlds,patrol}`` (what the validity audits and the evaluator replay), ``audit/`` (the full
per-episode audit manifest).

Every release file carries the canary string (Parquet: file metadata; text: a line or key;
PNG: a text chunk). Public rows are in a permutation keyed by the root seed. Training labels
(``analysis`` columns) keep their values in the train split only (:func:`null_analysis_labels`).
Episodes failing a blocking per-episode audit are excluded with their whole pair group before
writing; the exclusion is recorded in the audit manifest (``action``) and counted in the summary.

Semantic versions: patch = the same records (documentation, metadata); minor = new fields
or configs, existing records unchanged; major = records or split membership changed.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from . import __version__, config, parquet_io, schemas, seeding
from . import params as manifest_params
from .errors import AuditError, ConfigError, LeakageError, SchemaError, UsageError, describe

SEMVER = re.compile(r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)$")
HISTORY = "history"
SPLITS = ("train", "val", "test")
SCENE_PRODUCTS = {"index": ("scene_index", "index"), "worlds": ("worlds", None), "patrol": ("patrol", None)}


def release_params() -> dict[str, Any]:
    return manifest_params.values("release/release")


def canary() -> str:
    return str(manifest_params.value("release/release", "canary"))


@contextlib.contextmanager
def release_lock(out: Path, public_dir: Path) -> Iterator[Path]:
    """Hold ``<out>/.<release name>.lock`` for one run: a second run of the same release into
    the same folder stops at once instead of writing the same staging and partial folders.
    The lock is the operating system's (``flock``), so a killed run leaves none behind."""
    with _flock(Path(out) / f".{public_dir.name}.lock", "another run is writing this release",
                "wait for that run to finish (its staging folder resumes if it is stopped)") as path:
        yield path


@contextlib.contextmanager
def staging_lock(staging: Path) -> Iterator[Path]:
    """Hold ``<parent>/.<staging name>.lock``: two releases (other versions or folders) given
    the same ``--staging`` would build into and delete each other's scenes."""
    with _flock(Path(staging).parent / f".{Path(staging).name}.lock", "another run is using this staging folder",
                "wait for that run, or give this one its own --staging") as path:
        yield path


@contextlib.contextmanager
def _flock(path: Path, what: str, fix: str) -> Iterator[Path]:
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fh = open(path, "a", encoding="utf-8")  # noqa: SIM115 (closed below on every path)
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            raise UsageError(describe(what, file=path, expected="no other run", found="the lock is held",
                                      fix=fix)) from None
        # The holder before us unlinks the file as it ends: if we opened it just before that,
        # our lock is on a removed file while a third run locks a new one at the same path.
        if _names_same_file(path, fh.fileno()):
            break
        fh.close()
    try:
        yield path
    finally:
        path.unlink(missing_ok=True)
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


def _names_same_file(path: Path, fd: int) -> bool:
    try:
        on_disk = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(fd)
    return (on_disk.st_dev, on_disk.st_ino) == (held.st_dev, held.st_ino)


def folder_names(out: Path, version: str) -> tuple[Path, Path]:
    """(public folder, private bundle) of a release."""
    name = f"{release_params()['dataset_name']}-{version}"
    return Path(out) / name, Path(out) / f"{name}-private"


def check_version(version: str) -> None:
    if not SEMVER.match(version):
        msg = describe("release version is not semantic", field="--version", expected="MAJOR.MINOR.PATCH, e.g. 1.0.0",
                       found=version)
        raise UsageError(msg)


def shard_name(split: str, i: int, n: int) -> str:
    return f"{split}-{i:05d}-of-{n:05d}.parquet"


# ---------------------------------------------------------------------------------------
# Inputs: built scene folders
# ---------------------------------------------------------------------------------------


@dataclass
class SceneBuild:
    """One built scene: its published folder (``<staging>/<scene>``, build layout).

    ``audit`` is the scene's audit when it was already run (by the worker that built it,
    :func:`evoworld_build.scale.run_scene_job`); :func:`make_release` audits it otherwise.
    """

    scene_id: str
    folder: Path
    config_hash: str
    audit: SceneAudit | None = None


#: Audit checks that depend on how the release lays rows into files (row positions, file
#: names and sizes, splits, exclusions, the merged and filtered history) or on the written
#: files themselves. They run on the written release. Every other check reads one scene's
#: products and its episode rows and ids, which the merge copies unchanged, so it runs
#: once, per scene, before the merge (:func:`audit_scene`): each episode's physical
#: validity, id derivability and patrol independence are audited once, not twice.
RELEASE_ROW_CHECKS = ("query_time_cutoff", "history_is_last_k", "positive_observation", "candidates_well_formed",
                      "future_timestamps", "private_values", "cross_split_duplicates",
                      "transition_groups_within_split", "cross_episode_futures", "paired_variants_consistent")
#: Checks run once over every episode of the release, on the few columns they read (a
#: statistical test: one scene's slice would be a small sample tested many times over).
RELEASE_WIDE_CHECKS = {"answer_correlation": (("episode_id", "query_id", "pair_group_id", "candidate_states"),
                                              ("episode_id", "world_variant", "mobility", "transition_class",
                                               "current_state"))}
RELEASE_FILE_CHECKS = ("private_columns", "analysis_labels_train_only", "seed_in_public_files", "public_file_schema")


@dataclass
class SceneAudit:
    """One scene's audit before the merge: excluded episodes (id -> first failed blocking
    check, whole pair groups) and the per-check summary (``CheckSummary.to_dict()`` rows)."""

    excluded: dict[str, str]
    summary: list[dict[str, Any]]
    episodes: int
    manifest_dir: Path | None = None


def audit_scene(sb: SceneBuild, root_seed: int, *, out_dir: Path | None = None) -> SceneAudit:
    """Run every check over one built scene; episodes failing a blocking per-episode check
    are excluded with their pair group. A blocking release-level failure raises
    LeakageError (nothing of that scene may be released). ``out_dir`` gets the manifest."""
    from audits import inputs as audit_inputs
    from audits import runner

    inp = audit_inputs.load_build(sb.folder, root_seed)
    rep = runner.run(inp)
    release_level = [s for s in rep.blocking_failures if s.release_rows_failed]
    if release_level:
        names = ", ".join(f"{s.check} ({s.first_failure})" for s in release_level[:3])
        msg = f"scene {sb.scene_id}: blocking release-level audit failures, nothing released: {names}"
        raise LeakageError(msg)
    pub = inp.public
    group_of = dict(zip(pub["episode_id"].to_pylist(), pub["pair_group_id"].to_pylist(), strict=True))
    bad_groups: dict[str, str] = {}
    for e, checks in sorted(rep.failed_episodes().items()):
        bad_groups.setdefault(group_of[e], checks[0])
    excluded = {e: bad_groups[g] for e, g in sorted(group_of.items()) if g in bad_groups}
    runner.record_exclusions(rep, excluded)
    if out_dir is not None:
        runner.write_manifest(rep, out_dir)
    return SceneAudit(excluded, [s.to_dict() for s in rep.summary], pub.num_rows, out_dir)


def check_release_seed(root_seed: int) -> None:
    """Refuse a public seed for a release (before anything is built with it)."""
    if int(root_seed) in {int(s) for s in release_params()["public_seeds"]}:
        msg = describe("refusing to release with a public seed", field="--seed-file",
                       expected="a secret root seed", found="a seed listed in manifests/release/release.json",
                       fix="pass --seed-file with your secret seed (or set EVOWORLD_SEED_FILE)")
        raise UsageError(msg)


def read_scene_tables(sb: SceneBuild) -> dict[str, dict[tuple[str, str], pa.Table]]:
    """``{"public"|"private": {(config, split): table}}`` of a built scene (history included)."""
    out: dict[str, dict[tuple[str, str], pa.Table]] = {"public": {}, "private": {}}
    for tree in ("public", "private"):
        for path in sorted((sb.folder / tree).rglob("*.parquet")):
            fam, split = path.parent.name, path.parent.parent.name
            schema = "observation" if fam == HISTORY else ("episode_public" if tree == "public" else "episode_private")
            t = parquet_io.read_table(path, schema=schema)
            key = (fam, split)
            out[tree][key] = pa.concat_tables([out[tree][key], t]) if key in out[tree] else t
    return out


def null_analysis_labels(table: pa.Table, schema: str, split: str) -> pa.Table:
    """Only the train split carries analysis labels (training labels): elsewhere null every
    ``analysis`` column (builds write none there; this holds for any input)."""
    if split == parquet_io.LABELLED_SPLIT:
        return table
    vis = schemas.visibility(schema)
    for i, name in enumerate(table.column_names):
        if vis.get(name) == "analysis":
            table = table.set_column(i, name, pa.nulls(table.num_rows, table.schema.field(name).type))
    return table


# ---------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------


def _meta(version: str) -> dict[str, str]:
    return {"canary": canary(), "release_version": version}


def _permuted(table: pa.Table, key: str, root_seed: int, *keys: str) -> pa.Table:
    table = table.sort_by([(key, "ascending")])
    order = seeding.secret_permutation(root_seed, table.num_rows, "release", *keys)
    return table.take(pa.array(order, pa.int64()))


@dataclass(frozen=True)
class Chunk:
    """Where one scene's rows of one (config, split) went: a row group of a written shard."""

    tree: str  # "public" | "private"
    config: str
    split: str
    rel: str  # shard path relative to its tree's root folder
    row_group: int
    first_row: int  # row number of the chunk's first row in the shard
    rows: int


class ShardStream:
    """Writes one (config, split) as ``<split>-NNNNN-of-NNNNN.parquet`` shards, streaming.

    ``total`` rows are announced up front (they fix the shard count in the names); tables
    are appended one scene at a time and cut at ``max_shard_rows``, each piece becoming one
    row group. Metadata and settings are those of :func:`parquet_io.write_table`; every
    shard is written to a temp file and renamed when complete.
    """

    def __init__(self, root: Path, config_name: str, split: str, total: int, *, schema: str, tree: str,
                 config_hash: str, version: str) -> None:
        self.root, self.config_name, self.split, self.schema, self.tree = Path(root), config_name, split, schema, tree
        self.rows = int(release_params()["max_shard_rows"])
        self.n = max(1, -(-int(total) // self.rows))
        self.total = int(total)
        meta = {"tree": tree, "config_hash": config_hash, "code_version": __version__, **_meta(version)}
        self._meta = meta
        self._arrow: pa.Schema | None = None
        self._i, self._in_shard, self._groups, self._written = 0, 0, 0, 0
        self._writer: Any = None
        self._ctx: Any = None
        self.chunks: list[Chunk] = []
        self.paths: list[Path] = []

    def _rel(self, i: int) -> str:
        return f"data/{self.config_name}/{shard_name(self.split, i, self.n)}"

    def _open(self) -> None:
        import pyarrow.parquet as pq

        path = self.root / self._rel(self._i)
        self._ctx = parquet_io.atomic_path(path)
        tmp = self._ctx.__enter__()
        self._writer = pq.ParquetWriter(tmp, self._arrow, **parquet_io._PARQUET_OPTS)
        self.paths.append(path)
        self._in_shard, self._groups = 0, 0

    def _close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._ctx.__exit__(None, None, None)
            self._writer, self._ctx = None, None
            self._i += 1

    def write(self, table: pa.Table) -> None:
        """Append ``table`` (conformed to the schema, visibility checked for the tree)."""
        if table.num_rows == 0:
            return
        where = str(self.root / self._rel(self._i))
        parquet_io.check_visibility(table, self.schema, self.tree, where=where, split=self.split)
        full = schemas.arrow_schema(self.schema)
        expected = pa.schema([full.field(c) for c in full.names if c in table.column_names])
        try:
            table = table.select(expected.names).cast(expected, safe=True)
        except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
            raise SchemaError(f"{where}: table does not fit schema '{self.schema}': {exc}") from exc
        if self._arrow is None:
            self._arrow = expected.with_metadata(schemas.stamp(self.schema, self._meta))
        elif expected.names != self._arrow.names:
            raise SchemaError(f"{where}: columns {expected.names} differ from the shard's {self._arrow.names}")
        table = table.replace_schema_metadata(self._arrow.metadata)
        if self._written + table.num_rows > self.total:
            raise SchemaError(f"{where}: more rows than the {self.total} announced for {self.config_name}/{self.split}")
        offset = 0
        while offset < table.num_rows:
            if self._writer is None:
                self._open()
            take = min(self.rows - self._in_shard, table.num_rows - offset)
            self._writer.write_table(table.slice(offset, take), row_group_size=take)
            self.chunks.append(Chunk(self.tree, self.config_name, self.split, self._rel(self._i), self._groups,
                                     self._in_shard, take))
            self._groups += 1
            self._in_shard += take
            self._written += take
            offset += take
            if self._in_shard == self.rows:
                self._close()

    def close(self) -> list[Path]:
        if self._written != self.total:
            raise SchemaError(f"{self.config_name}/{self.split}: {self._written} rows written, {self.total} announced")
        self._close()
        return self.paths

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._ctx.__exit__(SchemaError, SchemaError("aborted"), None)  # removes the temp file
            self._writer, self._ctx = None, None


def _scene_files(sb: SceneBuild, tree: str) -> dict[tuple[str, str], list[Path]]:
    """``{(family, split): [part files]}`` of a built scene's tree (history included)."""
    out: dict[tuple[str, str], list[Path]] = {}
    for path in sorted((sb.folder / tree).rglob("*.parquet")):
        out.setdefault((path.parent.name, path.parent.parent.name), []).append(path)
    return out


def _read_parts(paths: Sequence[Path], schema: str, columns: Sequence[str] | None = None) -> pa.Table:
    import pyarrow.parquet as pq

    if columns is not None:
        for p in paths:
            parquet_io.file_stamp(p)  # schema stamp checked without reading the data
        return pa.concat_tables([pq.read_table(p, columns=list(columns)) for p in paths])
    return pa.concat_tables([parquet_io.read_table(p, schema=schema) for p in paths])


def _kept(table: pa.Table, excluded: pa.Array) -> pa.Table:
    return table.filter(pc.invert(pc.is_in(table["episode_id"], value_set=excluded)))


def _scene_plan(sb: SceneBuild, ex: pa.Array, evidence: dict[str, pa.Array]) -> dict[tuple[str, str], int]:
    """Rows one scene contributes per (config, split) after exclusions ``ex`` (excluded
    episode ids; history included); ``evidence`` is the scene's :func:`_scene_evidence`."""
    counts: dict[tuple[str, str], int] = {}
    for (fam, split), paths in sorted(_scene_files(sb, "public").items()):
        if fam == HISTORY:
            continue
        n = _kept(_read_parts(paths, "episode_public", ["episode_id"]), ex).num_rows
        if n:
            counts[(fam, split)] = n
    for split, keep in evidence.items():
        paths = _scene_files(sb, "public").get((HISTORY, split), [])
        if paths:
            ids = _read_parts(paths, "observation", ["evidence_id"])["evidence_id"]
            n = int(pc.sum(pc.is_in(ids, value_set=keep)).as_py() or 0)
            if n:
                counts[(HISTORY, split)] = n
    return counts


def _scene_evidence(sb: SceneBuild, ex: pa.Array) -> dict[str, pa.Array]:
    """Evidence ids referenced by the scene's kept episodes, per split."""
    by_split: dict[str, list[pa.Array]] = {}
    for (fam, split), paths in sorted(_scene_files(sb, "public").items()):
        if fam == HISTORY:
            continue
        t = _kept(_read_parts(paths, "episode_public", ["episode_id", "history_evidence_ids"]), ex)
        by_split.setdefault(split, []).append(pc.list_flatten(t["history_evidence_ids"]))
    return {s: pc.unique(pa.concat_arrays([a.combine_chunks() if isinstance(a, pa.ChunkedArray) else a
                                            for a in arrs])) for s, arrs in by_split.items()}


@dataclass
class ShardLayout:
    """What :func:`write_shards` wrote: rows per config and split, and where each scene's
    rows are (``chunks[scene_id]``), so a scene's slice of the release can be read back."""

    sizes: dict[str, dict[str, int]]
    chunks: dict[str, list[Chunk]]


def write_shards(public_dir: Path, private_dir: Path, builds: Sequence[SceneBuild], excluded: set[str], *,
                 root_seed: int, config_hash: str, version: str, workers: int | None = 1) -> ShardLayout:
    """Merge the scenes' shards per (config, split), drop excluded episodes, write both trees.

    Streaming: one (config, split) per task, one scene at a time (scenes in sorted id
    order), so memory holds one scene's rows of one config per worker, never the release.
    Tasks write disjoint files and their results are taken in (config, split) order, so the
    bytes and the layout do not depend on ``workers`` (spawned processes; 1: in process).
    Public rows of a scene are in a secret permutation keyed by (root seed, config, split,
    scene); private rows are sorted by episode id. A first pass counts each scene's kept
    rows (ids only), which fixes the shard names (``-of-NNNNN``) before anything is written.
    """
    scenes = sorted(builds, key=lambda b: b.scene_id)
    ex = pa.array(sorted(excluded), pa.string())
    # Evidence ids each scene's kept episodes reference, per split: read once, used by the
    # plan and by every history split (a few MB per scene).
    evidence, plans = {}, {}
    for sb, (ev, plan) in zip(scenes, _map_ordered(_scene_pass, [(sb, ex) for sb in scenes], workers), strict=True):
        evidence[sb.scene_id], plans[sb.scene_id] = ev, plan
    keys = sorted({k for p in plans.values() for k in p}, key=lambda k: (k[0] == HISTORY, k))
    sizes: dict[str, dict[str, int]] = {}
    chunks: dict[str, list[Chunk]] = {sb.scene_id: [] for sb in scenes}
    tasks = []
    for fam, split in keys:
        members = [sb for sb in scenes if plans[sb.scene_id].get((fam, split))]
        total = sum(plans[sb.scene_id][(fam, split)] for sb in members)
        # A history task needs the evidence of its split only; episode tasks need none.
        ev = {sb.scene_id: {split: evidence[sb.scene_id][split]} for sb in members} if fam == HISTORY else {}
        tasks.append((public_dir, private_dir, members, fam, split, total, ex, root_seed, ev, config_hash, version))
        sizes.setdefault(fam, {})[split] = total
    for by_scene in _map_ordered(_write_config_split, tasks, workers):
        for sid, cs in by_scene:
            chunks[sid].extend(cs)
    return ShardLayout(sizes, chunks)


def _scene_pass(task: tuple) -> tuple[dict[str, pa.Array], dict[tuple[str, str], int]]:
    """One scene's evidence ids and row plan (a pool task of :func:`write_shards`' first pass)."""
    sb, ex = task
    evidence = _scene_evidence(sb, ex)
    return evidence, _scene_plan(sb, ex, evidence)


def _write_config_split(task: tuple) -> list[tuple[str, list[Chunk]]]:
    """Write one (config, split) of the release: [(scene id, its chunks)] in scene order."""
    public_dir, private_dir, members, fam, split, total, ex, root_seed, evidence, config_hash, version = task
    if fam == HISTORY:
        streams = [ShardStream(public_dir, HISTORY, split, total, schema="observation", tree="public",
                               config_hash=config_hash, version=version)]
    else:
        streams = [ShardStream(public_dir, fam, split, total, schema="episode_public", tree="public",
                               config_hash=config_hash, version=version),
                   ShardStream(private_dir, fam, split, total, schema="episode_private", tree="private",
                               config_hash=config_hash, version=version)]
    out = []
    try:
        for sb in members:
            before = [len(st.chunks) for st in streams]
            rows = _scene_rows(sb, fam, split, ex, root_seed, evidence.get(sb.scene_id, {}))
            for stream, table in zip(streams, rows, strict=True):
                stream.write(table)
            out.append((sb.scene_id, [c for st, b in zip(streams, before, strict=True) for c in st.chunks[b:]]))
        for stream in streams:
            stream.close()
    except BaseException:
        for stream in streams:
            stream.abort()
        raise
    return out


def _scene_rows(sb: SceneBuild, fam: str, split: str, ex: pa.Array, root_seed: int,
                evidence: dict[str, pa.Array]) -> list[pa.Table]:
    """One scene's release rows of (config, split): [public, private] or [history]."""
    files = _scene_files(sb, "public")
    if fam == HISTORY:
        keep = evidence[split]
        hist = _read_parts(files[(HISTORY, split)], "observation")
        hist = hist.filter(pc.is_in(hist["evidence_id"], value_set=keep))
        return [_permuted(hist, "evidence_id", root_seed, HISTORY, split, sb.scene_id)]
    pub = _kept(_read_parts(files[(fam, split)], "episode_public"), ex)
    priv_paths = _scene_files(sb, "private").get((fam, split), [])
    priv = _read_parts(priv_paths, "episode_private") if priv_paths else schemas.empty_table("episode_private")
    priv = priv.filter(pc.is_in(priv["episode_id"], value_set=pub["episode_id"]))
    if priv.num_rows != pub.num_rows:
        msg = describe("public and private rows of a scene do not match", file=sb.folder, field=f"{fam}/{split}",
                       expected=f"{pub.num_rows} private rows (one per public episode)", found=priv.num_rows)
        raise SchemaError(msg)
    pub = null_analysis_labels(_permuted(pub, "episode_id", root_seed, fam, split, sb.scene_id), "episode_public",
                               split)
    return [pub, priv.sort_by([("episode_id", "ascending")])]


def copy_scene_products(private_dir: Path, sb: SceneBuild) -> None:
    """The private build products the audits and the evaluator replay, per scene."""
    for name, (stage, sub) in SCENE_PRODUCTS.items():
        src = (sb.folder / "stages" / stage).resolve()
        src = src / sub if sub else src
        dst = private_dir / "scenes" / sb.scene_id / name
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("_stage.json", "*.tmp"))


def _json_with_canary(path: Path, doc: Any) -> Path:
    if isinstance(doc, dict):
        doc = {**doc, "canary": canary()}
    else:
        doc = {"canary": canary(), "content": doc}
    return parquet_io.atomic_write_json(path, doc)


def write_sources(public_dir: Path, builds: Sequence[SceneBuild]) -> dict[str, dict[str, Any]]:
    """Source accounting manifests of the build (same for every scene: one priors stage)."""
    docs: dict[str, dict[str, Any]] = {}
    src = (builds[0].folder / "stages" / "priors").resolve() / "sources"
    for path in sorted(src.glob("*.json")):
        doc = json.loads(path.read_text(encoding="utf-8"))
        docs[path.stem] = doc
        _json_with_canary(public_dir / "sources" / path.name, doc)
    return docs


def authored_assumptions() -> dict[str, Any]:
    """Every parameter file under ``manifests/`` with values and provenance."""
    out = {}
    for path in sorted(config.MANIFESTS_DIR.rglob("*.json")):
        rel = path.relative_to(config.MANIFESTS_DIR).with_suffix("").as_posix()
        if rel.startswith("sources/"):
            continue  # source accounting is published separately, under sources/
        doc = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(doc, dict) and any(isinstance(v, dict) and "provenance" in v for v in doc.values()):
            out[rel] = doc
    return out


def change_density_figure(path: Path, builds: Sequence[SceneBuild]) -> Path:
    """Mean relocations per scene-day in each hour-of-day bin, routine vs random worlds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    days = int(manifest_params.value("build/default", "days"))
    dens = {}
    for v in ("routine", "random"):
        counts = np.zeros(24)
        for sb in builds:
            ev = parquet_io.read_table((sb.folder / "stages" / "worlds").resolve() / "worlds" / f"{v}.parquet",
                                       schema="world_event")
            t = ev["t"].to_numpy(zero_copy_only=False)
            counts += np.bincount(((t % 86400.0) // 3600.0).astype(int), minlength=24)[:24]
        dens[v] = counts / max(1, days * len(builds))
    fig, ax = plt.subplots(figsize=(8, 2.2), dpi=100)
    im = ax.imshow(np.stack([dens["routine"], dens["random"]]), aspect="auto", cmap="viridis")
    ax.set_yticks([0, 1], ["routine", "random"])
    ax.set_xticks(range(0, 24, 3))
    ax.set_xlabel("hour of day")
    fig.colorbar(im, ax=ax, label="change rate")
    ax.set_title("Temporal change density (relocations per scene-day and hour)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with parquet_io.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", metadata={"Comment": canary(), "Software": None})
    plt.close(fig)
    return path


# -- card, croissant, checksums -------------------------------------------------------------


def citations() -> dict[str, str]:
    """Licence-and-citation section of every adapter README (``adapters/<source>/README.md``)."""
    out = {}
    for readme in sorted((config.REPO_ROOT / "adapters").glob("*/README.md")):
        text = readme.read_text(encoding="utf-8")
        m = re.search(r"^## Licen[cs]e and citation\s*\n(.*?)(?=^## |\Z)", text, flags=re.S | re.M)
        if m is None:
            msg = describe("adapter README lacks a licence and citation section", file=readme,
                           expected="a '## License and citation' section", fix="add it to the README")
            raise ConfigError(msg)
        out[readme.parent.name] = " ".join(m.group(1).split())
    return out


PAPER_CITATION = ("Beyond the Remembered World: Predictive 4D Belief for Persistent Navigation in Evolving "
                  "Worlds (EvoWorld-Bench).")


def dataset_card(version: str, sizes: dict[str, dict[str, int]], sources: dict[str, dict[str, Any]],
                 audit: dict[str, Any], scenes: Sequence[str], file_bytes: dict[str, int],
                 solvability: dict[str, Any] | None = None) -> str:
    """The README.md dataset card. ``solvability``: a report of
    :func:`evoworld_build.solvability.validate` (aggregates only), adding the section
    "Solvability and baselines" (oracle gate, reference agent's share solved, paired-world
    SR, SR per protocol, prediction scores)."""
    p = release_params()
    configs = []
    for cfg in sorted(sizes):
        files = [{"split": s, "path": f"data/{cfg}/{s}-*.parquet"} for s in SPLITS if s in sizes[cfg]]
        configs.append({"config_name": cfg, "data_files": files})
    info = []
    for cfg in sorted(sizes):
        splits = [{"name": s, "num_examples": int(sizes[cfg][s]),
                   "num_bytes": int(sum(b for f, b in file_bytes.items() if f.startswith(f"data/{cfg}/{s}-")))}
                  for s in SPLITS if s in sizes[cfg]]
        info.append({"config_name": cfg, "splits": splits})
    front = {"pretty_name": p["pretty_name"], "license": p["license"], "version": version,
             "language": ["en"], "tags": ["embodied-ai", "object-search", "benchmark", "canary"],
             "configs": configs, "dataset_info": info}
    lines = ["---", _yaml(front).rstrip(), "---", "",
             f"# {p['pretty_name']} {version}", "",
             f"Canary: `{canary()}`. Keep this dataset out of web training corpora; if you find this string "
             "in a model's training data, the benchmark is contaminated.", "",
             "Object search in homes that change while the robot is away: each episode gives a target, a "
             "query time, candidate states, a start pose, budgets and the robot's causal observation history "
             "up to the query. Answers (true state, goal viewpoints, hidden regime) are kept by the private "
             "evaluator. Train episodes carry a training label, `label_state` (the candidate state holding the "
             "target at the query time, or `unknown`); it is null in val and test. Agents in the loop are never "
             "given it.", "",
             f"Scenes: {', '.join(scenes)}.", "",
             "## Configs and splits", "", "| config | " + " | ".join(SPLITS) + " |", "|---|" + "---|" * len(SPLITS)]
    for cfg in sorted(sizes):
        lines.append(f"| {cfg} | " + " | ".join(str(sizes[cfg].get(s, 0)) for s in SPLITS) + " |")
    lines += ["", "Load: `datasets.load_dataset(\"parquet\", data_dir=\"data/P\")`, or DuckDB "
              "`SELECT * FROM 'data/P/*.parquet'`. Configs `P`, `N1`..`N5`, `VLN`, `EQA` hold `episode_public` "
              "rows; `history` holds the `observation` rows the episodes reference by `history_evidence_ids`.",
              "", "## Source accounting", "",
              "| source | status | N_raw | N_std | N_used | N_ref |", "|---|---|---|---|---|---|"]
    for name, doc in sorted(sources.items()):
        if name == "accounting":
            continue
        c = doc.get("counts", doc)
        lines.append(f"| {doc.get('display_name', name)} | {doc.get('status', '')} | {c.get('n_raw', '')} | "
                     f"{c.get('n_std', '')} | {c.get('n_used', '')} | {c.get('n_ref', '')} |")
    lines += ["", "Full manifests: `sources/*.json`. Authored assumptions (every parameter with its "
              "provenance: paper, derived, authored, measured): `assumptions.json`.", "",
              "## Audit summary", "", f"Audit passed: {audit.get('passed')}. Episodes excluded before release: "
              f"{audit.get('excluded_episodes', 0)} (by check: {json.dumps(audit.get('excluded_by_check', {}), sort_keys=True)}).",
              "", "| family | check | blocking | episodes | failed |", "|---|---|---|---|---|"]
    for c in audit.get("checks", []):
        lines.append(f"| {c['family']} | {c['check']} | {c['blocking']} | {c['episodes_checked']} | "
                     f"{c['episodes_failed'] + c['release_rows_failed']} |")
    if solvability is not None:
        from .solvability import card_section

        lines += ["", *card_section(solvability)]
    lines += ["", "## Versioning", "", "Semantic versions: **patch** = the same records (documentation or "
              "metadata only); **minor** = new fields or configs, existing records unchanged; **major** = "
              "records or split membership changed.", "", "## Licence", "",
              f"{p['license']}. Derived from the sources below; respect each source's terms.", "",
              "## Citations", "", f"- EvoWorld-Bench: {PAPER_CITATION}"]
    lines += [f"- {name}: {text}" for name, text in sorted(citations().items())]
    lines += ["", "Change density of the paired worlds: `figures/change_density.png`.", ""]
    return "\n".join(lines)


def _yaml(value: Any, indent: int = 0) -> str:
    """Minimal YAML emitter for the card's front matter (dicts, lists, scalars)."""
    pad = "  " * indent
    if isinstance(value, dict):
        out = ""
        for k, v in value.items():
            if isinstance(v, dict | list) and v:
                out += f"{pad}{k}:\n{_yaml(v, indent + 1)}"
            else:
                out += f"{pad}{k}: {_scalar(v)}\n"
        return out
    if isinstance(value, list):
        out = ""
        for v in value:
            if isinstance(v, dict):
                body = _yaml(v, indent + 1).lstrip()
                out += f"{pad}- {body}"
            else:
                out += f"{pad}- {_scalar(v)}\n"
        return out
    return f"{pad}{_scalar(value)}\n"


def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return str(v)
    if isinstance(v, list) and not v:
        return "[]"
    return json.dumps(str(v))


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


_CR_TYPES = {"string": "sc:Text", "float64": "sc:Float", "int32": "sc:Integer", "int64": "sc:Integer",
             "bool": "sc:Boolean"}


def _cr_field(rs_id: str, file_id: str, name: str, arrow_type: str, description: str) -> dict[str, Any]:
    base = arrow_type
    repeated = False
    m = re.match(r"^(?:fixed_size_)?list<(\w+)(?:,\s*\d+)?>$", arrow_type)
    if m:
        base, repeated = m.group(1), True
    f = {"@type": "cr:Field", "@id": f"{rs_id}/{name}", "name": name, "description": description,
         "dataType": _CR_TYPES.get(base, "sc:Text"),
         "source": {"fileObject": {"@id": file_id}, "extract": {"column": name}}}
    if repeated:
        f["repeated"] = True
    return f


def croissant(public_dir: Path, version: str, sizes: dict[str, dict[str, int]]) -> dict[str, Any]:
    """Croissant 1.0 JSON-LD with one FileObject (sha256) per shard and RAI fields."""
    p = release_params()
    dist, record_sets = [], []
    for path in sorted((public_dir / "data").rglob("*.parquet")):
        rel = path.relative_to(public_dir).as_posix()
        cfg = path.parent.name
        dist.append({"@type": "cr:FileObject", "@id": rel, "name": rel, "contentUrl": rel,
                     "encodingFormat": "application/x-parquet", "contentSize": f"{path.stat().st_size} B",
                     "sha256": sha256_file(path)})
        schema = "observation" if cfg == HISTORY else "episode_public"
        props = schemas.properties(schema)
        cols = schemas.columns_with(schema, "public") + schemas.columns_with(schema, "analysis")
        rs_id = rel.removesuffix(".parquet").replace("/", "_")
        record_sets.append({"@type": "cr:RecordSet", "@id": rs_id, "name": rs_id,
                            "description": f"{cfg} {path.name.split('-')[0]} rows ({schema})",
                            "field": [_cr_field(rs_id, rel, c, props[c]["x-arrow-type"], props[c]["description"])
                                      for c in cols]})
    return {
        "@context": _CROISSANT_CONTEXT, "@type": "sc:Dataset", "name": p["dataset_name"],
        "description": (f"{p['pretty_name']} {version}: object search in changing homes. Canary: {canary()}"),
        "conformsTo": "http://mlcommons.org/croissant/1.0", "license": f"https://spdx.org/licenses/{p['license'].upper()}",
        "url": "https://github.com/evoworld-bench", "version": version, "citeAs": PAPER_CITATION,
        "datePublished": "2026-01-01",
        "distribution": dist, "recordSet": record_sets,
        "rai:dataCollection": ("Synthetic: household worlds generated from aggregate statistics of public human-"
                               "activity datasets (see sources/) in procedural or HSSD scenes; no source trajectory "
                               "is copied."),
        "rai:dataCollectionType": "Simulation",
        "rai:personalSensitiveInformation": "None: residents are simulated; sources contribute aggregate statistics only.",
        "rai:dataBiases": ("Scene and household layouts follow the few source homes; activity statistics come "
                           "from a handful of households, mostly in one country."),
        "rai:dataLimitations": ("Observations come from a simulated detector on box proxies; the release is not a "
                                "substitute for real-robot evaluation. A split's episodes share one patrol log "
                                "per world: a later episode's history, joined to an earlier one through shared "
                                "evidence ids, shows sightings after the earlier query (audit check "
                                "cross_episode_futures). Agents in the loop see one episode at a time; offline "
                                "P-track predictions on a whole split can use them."),
        "rai:dataUseCases": "Evaluating object-location belief and search in changing homes. Do not train on test.",
        "rai:dataSocialImpact": "Household robots that find objects; no people are observed.",
        "rai:dataReleaseMaintenancePlan": "Semantic versions; see README (patch/minor/major).",
        "rai:annotationsPerItem": "Answers generated by the simulator; held by the private evaluator.",
    }


_CROISSANT_CONTEXT = {
    "@language": "en", "@vocab": "https://schema.org/", "citeAs": "cr:citeAs", "column": "cr:column",
    "conformsTo": "dct:conformsTo", "cr": "http://mlcommons.org/croissant/", "rai": "http://mlcommons.org/croissant/RAI/",
    "data": {"@id": "cr:data", "@type": "@json"}, "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
    "dct": "http://purl.org/dc/terms/", "examples": {"@id": "cr:examples", "@type": "@json"},
    "extract": "cr:extract", "field": "cr:field", "fileProperty": "cr:fileProperty", "fileObject": "cr:fileObject",
    "fileSet": "cr:fileSet", "format": "cr:format", "includes": "cr:includes", "isLiveDataset": "cr:isLiveDataset",
    "jsonPath": "cr:jsonPath", "key": "cr:key", "md5": "cr:md5", "parentField": "cr:parentField", "path": "cr:path",
    "recordSet": "cr:recordSet", "references": "cr:references", "regex": "cr:regex", "repeated": "cr:repeated",
    "replace": "cr:replace", "sc": "https://schema.org/", "separator": "cr:separator", "source": "cr:source",
    "subField": "cr:subField", "transform": "cr:transform", "samplingRate": "cr:samplingRate",
    "equivalentProperty": "cr:equivalentProperty",
}


def validate_croissant(path: Path) -> None:
    """Validate Croissant metadata with mlcroissant (raises SchemaError listing the issues)."""
    try:
        import mlcroissant as mlc
    except ImportError as exc:
        from .errors import MissingDependencyError

        msg = "mlcroissant is needed to validate releases: pip install 'evoworld-build[release]'"
        raise MissingDependencyError(msg) from exc
    try:
        mlc.Dataset(jsonld=str(path))
    except Exception as exc:  # noqa: BLE001 - mlcroissant raises its own ValidationError types
        msg = describe("Croissant metadata does not validate", file=path, expected="valid Croissant 1.0",
                       found=str(exc)[:2000])
        raise SchemaError(msg) from exc


def write_checksums(public_dir: Path, exclude: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Every file of the release: relative path, bytes, sha256 (sorted by path)."""
    files = []
    for path in sorted(p for p in public_dir.rglob("*") if p.is_file()):
        rel = path.relative_to(public_dir).as_posix()
        if rel in exclude or path.name.endswith(".tmp"):
            continue
        files.append({"path": rel, "bytes": path.stat().st_size, "sha256": sha256_file(path)})
    return files


def sha256sums_text(files: list[dict[str, Any]]) -> str:
    return f"# {canary()}\n" + "".join(f"{f['sha256']}  {f['path']}\n" for f in files)


# ---------------------------------------------------------------------------------------
# The whole release
# ---------------------------------------------------------------------------------------


@dataclass
class ReleaseResult:
    public_dir: Path
    private_dir: Path
    sizes: dict[str, dict[str, int]]
    excluded: dict[str, str]
    audit_passed: bool
    failed_scenes: dict[str, str] = field(default_factory=dict)


def _merge_summaries(into: dict[str, dict[str, Any]], rows: Sequence[dict[str, Any]]) -> None:
    """Add per-check summaries (``CheckSummary.to_dict()``) of one part into ``into``."""
    for r in rows:
        cur = into.get(r["check"])
        if cur is None:
            into[r["check"]] = {**r}
            continue
        for k in ("episodes_checked", "episodes_failed", "release_rows_failed"):
            cur[k] += int(r[k])
        cur["seconds"] = round(cur["seconds"] + r["seconds"], 3)
        cur["first_failure"] = cur["first_failure"] or r["first_failure"]
        cur["passed"] = cur["episodes_failed"] == 0 and cur["release_rows_failed"] == 0


def _with_rows(table: pa.Table, rel: str, first_row: int) -> pa.Table:
    n = table.num_rows
    return table.append_column("_file", pa.array([rel] * n, pa.string())).append_column(
        "_row", pa.array(np.arange(first_row, first_row + n), pa.int64()))


def _scene_slice(public_dir: Path, private_dir: Path,
                 chunks: Sequence[Chunk]) -> tuple[dict[str, pa.Table | None], dict[str, pa.Table]]:
    """One scene's rows of the written release, read back by row group: the public, history
    (with ``_file``/``_row``) and private tables, and the scene's rows of each public file as
    written (by file; whole-file scans such as the private-id scan read these instead of the
    files: every row of a shard belongs to one scene, so the slices together scan each row
    once, against its own scene's private ids, and no scene reads the other scenes' rows)."""
    import pyarrow.parquet as pq

    parts: dict[str, list[pa.Table]] = {"public": [], "history": [], "private": []}
    raw: dict[str, list[pa.Table]] = {}
    for c in chunks:
        root = public_dir if c.tree == "public" else private_dir
        t = pq.ParquetFile(root / c.rel).read_row_group(c.row_group)
        if c.tree == "private":
            parts["private"].append(t)
        else:
            raw.setdefault(c.rel, []).append(t)
            parts["history" if c.config == HISTORY else "public"].append(_with_rows(t, c.rel, c.first_row))
    tables = {k: pa.concat_tables(v, promote_options="permissive") if v else None for k, v in parts.items()}
    return tables, {rel: pa.concat_tables(ts) for rel, ts in raw.items()}


def _empty_public(schema: str) -> pa.Table:
    t = schemas.empty_table(schema)
    t = t.select(schemas.columns_with(schema, "public"))
    return _with_rows(t, "", 0)


def _projected_inputs(public_dir: Path, private_dir: Path, layout: ShardLayout, root_seed: int, files: list,
                      pub_cols: Sequence[str], priv_cols: Sequence[str]) -> Any:
    """Audit inputs holding every episode of the release, but only ``pub_cols`` (plus
    ``_file``/``_row``) and ``priv_cols``: memory is a few columns per episode."""
    import pyarrow.parquet as pq

    from audits import inputs as ai

    pubs, privs = [], []
    for c in sorted({c for cs in layout.chunks.values() for c in cs}, key=lambda c: (c.tree, c.rel, c.row_group)):
        if c.config == HISTORY:
            continue
        if c.tree == "public":
            t = pq.ParquetFile(public_dir / c.rel).read_row_group(c.row_group, columns=list(pub_cols))
            pubs.append(_with_rows(t, c.rel, c.first_row))
        else:
            privs.append(pq.ParquetFile(private_dir / c.rel).read_row_group(c.row_group, columns=list(priv_cols)))
    scenes = {sid: ai.SceneData(sid, private_dir / "scenes" / sid / "index", private_dir / "scenes" / sid / "worlds",
                                private_dir / "scenes" / sid / "patrol") for sid in sorted(layout.chunks)}
    return ai.AuditInputs(root=public_dir, layout="release", root_seed=root_seed, public=pa.concat_tables(pubs),
                          private=pa.concat_tables(privs), history=_empty_public("observation"),
                          files=[f for f in files if f.kind == "episodes"], scenes=scenes, release_manifest=None,
                          private_root=private_dir)


def _run_checks(inp: Any, names: Sequence[str]) -> tuple[pa.Table | None, list[dict[str, Any]]]:
    """Run audit checks ``names``: (result rows as a table or None, summary rows)."""
    from audits import runner

    rep = runner.run(inp, list(names))
    return (rep.table() if rep.rows else None), [s.to_dict() for s in rep.summary]


def _audit_scene_slice(task: tuple) -> tuple[pa.Table | None, list[dict[str, Any]]]:
    """:data:`RELEASE_ROW_CHECKS` on one scene's rows of the written release (a process-pool task)."""
    from audits import inputs as ai

    public_dir, private_dir, sid, chunks, root_seed, files = task
    sl, raw = _scene_slice(public_dir, private_dir, chunks)
    if sl["public"] is None:
        return None, []
    rels = {c.rel for c in chunks if c.tree == "public"}
    sdir = private_dir / "scenes" / sid
    scene = ai.SceneData(sid, sdir / "index", sdir / "worlds", sdir / "patrol")
    inp = ai.AuditInputs(
        root=public_dir, layout="release", root_seed=root_seed, public=sl["public"],
        private=sl["private"] if sl["private"] is not None else schemas.empty_table("episode_private"),
        history=sl["history"] if sl["history"] is not None else _empty_public("observation"),
        files=[f for f in files if f.rel in rels], scenes={sid: scene}, release_manifest=None,
        private_root=private_dir, raw=raw)
    return _run_checks(inp, RELEASE_ROW_CHECKS)


def _map_ordered(fn: Callable[[Any], Any], tasks: Sequence[Any], workers: int | None) -> Iterable[Any]:
    """``map(fn, tasks)`` in ``workers`` spawned processes (in process when 1; all cores when
    None), results in task order."""
    workers = workers or os.cpu_count() or 1
    if workers <= 1 or len(tasks) <= 1:
        yield from map(fn, tasks)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from .scale import limit_native_threads

    # The pool already uses every core: native math libraries on one thread in each worker.
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=mp.get_context("spawn"),
                             initializer=limit_native_threads) as pool:
        yield from pool.map(fn, tasks)


def audit_release(public_dir: Path, private_dir: Path, layout: ShardLayout, root_seed: int,
                  out_dir: Path, *, workers: int | None = 1) -> tuple[bool, dict[str, dict[str, Any]]]:
    """Audit the written release: file checks once, row checks one scene slice at a time,
    :data:`RELEASE_WIDE_CHECKS` once over a few columns of every episode.

    Only these run here (the rest ran per scene before the merge). Each scene's rows are
    read back from the shards by row group, so memory holds one scene (plus, for the wide
    checks, a few columns per episode). Rows stream into ``out_dir/audit_manifest.parquet``;
    returns (passed, per-check summary).
    """
    import pyarrow.parquet as pq

    from audits import inputs as ai

    files = []
    for path in sorted(p for p in public_dir.rglob("*") if p.is_file() and not p.name.endswith(".tmp")):
        rel = path.relative_to(public_dir).as_posix()
        m = ai.RELEASE_SHARD.match(path.name) if rel.startswith("data/") else None
        if m is None:
            files.append(ai.PublicFile(path, rel, "other", None, None))
        else:
            cfg = path.parent.name
            files.append(ai.PublicFile(path, rel, "history" if cfg == HISTORY else "episodes", m["split"], cfg))
    summary: dict[str, dict[str, Any]] = {}
    out_dir.mkdir(parents=True, exist_ok=True)
    arrow = schemas.arrow_schema("audit_result")
    arrow = arrow.with_metadata(schemas.stamp("audit_result", {"tree": "analysis", "config_hash": "",
                                                               "code_version": __version__}))
    with parquet_io.atomic_path(out_dir / "audit_manifest.parquet") as tmp:
        writer = pq.ParquetWriter(tmp, arrow, **parquet_io._PARQUET_OPTS)
        try:
            def take(table: pa.Table | None, rows: list[dict[str, Any]]) -> None:
                if table is not None:
                    writer.write_table(table.select(arrow.names).cast(arrow).replace_schema_metadata(arrow.metadata))
                _merge_summaries(summary, rows)

            def part(inp: Any, names: Sequence[str]) -> None:
                take(*_run_checks(inp, names))

            empty = {"public": _empty_public("episode_public"), "history": _empty_public("observation"),
                     "private": schemas.empty_table("episode_private")}
            part(ai.AuditInputs(root=public_dir, layout="release", root_seed=root_seed, public=empty["public"],
                                private=empty["private"], history=empty["history"], files=files, scenes={},
                                release_manifest=None, private_root=private_dir), RELEASE_FILE_CHECKS)
            # Row checks, one scene slice per task: in ``workers`` processes, but the rows and
            # summaries are taken in sorted scene order, so the output does not depend on it.
            tasks = [(public_dir, private_dir, sid, layout.chunks[sid], root_seed, files) for sid in sorted(layout.chunks)]
            for table, rows in _map_ordered(_audit_scene_slice, tasks, workers):
                take(table, rows)
            for name, (pub_cols, priv_cols) in RELEASE_WIDE_CHECKS.items():
                part(_projected_inputs(public_dir, private_dir, layout, root_seed, files, pub_cols, priv_cols), [name])
        finally:
            writer.close()
    passed = all(v["passed"] or not v["blocking"] for v in summary.values())
    return passed, summary


def release_solvability(builds: Sequence[SceneBuild], work: Path, *, root_seed: int,
                        echo: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """The solvability gate and validation tables over every built scene (before the merge).

    Oracle Current State on every retained test episode of every scene and on a paired
    sample of train and val; the reference agent and the baselines on a paired sample of
    the test split, fitted on the scenes' public train shards. The scene builds are linked
    into ``work/scenes`` so that nothing else in the staging folder is read; the run logs
    (they name true states) stay in ``work``.

    Episodes the oracle cannot solve are invalid simulator episodes: they are listed in
    ``gate.unsolvable_excluded`` for :func:`make_release` to exclude with their pair groups
    (the paper excludes them). Raises :class:`AuditError` when the gate checked nothing or
    when they are more than ``oracle_unsolvable_max_share`` of the checked episodes (a build
    bug, not a few awkward placements).
    """
    from . import solvability as gate

    scenes = work / "scenes"
    scenes.mkdir(parents=True, exist_ok=True)
    for sb in sorted(builds, key=lambda b: b.scene_id):
        link = scenes / sb.scene_id
        if not link.exists():
            link.symlink_to(Path(sb.folder).resolve(), target_is_directory=True)
    sample = gate.gate_sample_default()
    rep = gate.validate(scenes, work / "report", split="test", limit=sample, root_seed=root_seed,
                        oracle_split_limits={"train": sample, "val": sample, "test": None}, echo=echo)
    bad = unsolvable_to_exclude(rep["gate"], float(release_params()["oracle_unsolvable_max_share"]))
    if bad is None:
        gate.require_gate(rep, work / "report")
    rep["gate"]["unsolvable_excluded"] = bad
    return rep


def unsolvable_to_exclude(gate: Mapping[str, Any], max_share: float) -> list[str] | None:
    """The gate's unsolved episode ids when the release may exclude them; None when the gate
    fails outright (nothing checked, or more than ``max_share`` of the checked episodes)."""
    if gate["passed"]:
        return []
    if not gate["failures"] or len(gate["failures"]) > max_share * gate["episodes"]:
        return None
    return sorted(f["episode_id"] for f in gate["failures"])


#: Exclusion reason of the episodes Oracle Current State cannot solve (and of their pair groups).
UNSOLVABLE = "solvability_oracle"


def _episode_shards(scene_dir: Path, tree: str) -> list[Path]:
    """A build's episode shards of one tree (``<tree>/<split>/<family>/*.parquet``, no history)."""
    return [p for p in sorted((Path(scene_dir) / tree).glob("*/*/*.parquet")) if p.parent.name != HISTORY]


def unsolvable_exclusions(scene_dirs: Sequence[Path], episode_ids: set[str]) -> dict[str, str]:
    """Every episode of a pair group holding one of ``episode_ids`` (in the builds
    ``scene_dirs``), with :data:`UNSOLVABLE`."""
    import pyarrow.parquet as pq

    if not episode_ids:
        return {}
    out: dict[str, str] = {}
    for scene_dir in scene_dirs:
        groups: dict[str, list[str]] = {}
        for path in _episode_shards(scene_dir, "public"):
            t = pq.read_table(path, columns=["episode_id", "pair_group_id"])
            for e, g in zip(t["episode_id"].to_pylist(), t["pair_group_id"].to_pylist(), strict=True):
                groups.setdefault(g, []).append(e)
        for members in groups.values():
            if episode_ids.intersection(members):
                out.update(dict.fromkeys(members, UNSOLVABLE))
    return dict(sorted(out.items()))


def drop_episodes(scene_dir: Path, episode_ids: set[str]) -> None:
    """Remove episodes from a build's published episode shards, public and private alike.
    History rows stay (evidence other episodes may cite)."""
    for tree in ("public", "private"):
        for path in _episode_shards(scene_dir, tree):
            parquet_io.drop_rows(path, "episode_id", episode_ids)


PARTIAL_DONE = "_release_written.json"


def _partial_dir(out: Path, public_dir: Path) -> Path:
    return Path(out) / f".{public_dir.name}.partial"


def _finish(partial: Path, public_dir: Path, private_dir: Path) -> ReleaseResult:
    """Move a completely written release into place (also after a kill between the moves)."""
    doc = json.loads((partial / PARTIAL_DONE).read_text(encoding="utf-8"))
    for d in (private_dir, public_dir):
        src = partial / d.name
        if src.exists():
            if d.exists():
                msg = describe("release folder exists", file=d, fix="choose a new version or remove the folder")
                raise UsageError(msg)
            src.rename(d)
    shutil.rmtree(partial, ignore_errors=True)
    return ReleaseResult(public_dir, private_dir, doc["sizes"], doc["excluded"], doc["audit_passed"],
                         doc["failed_scenes"])


def make_release(version: str, out: Path, builds: Sequence[SceneBuild], *, root_seed: int,
                 echo: Callable[[str], None] = lambda s: None, failed_scenes: dict[str, str] | None = None,
                 on_step: Callable[[str], None] = lambda s: None, workers: int | None = 1,
                 solvability: dict[str, Any] | None = None) -> ReleaseResult:
    """Audit the built scenes (unless their workers did), exclude failed pair groups, write
    the release into a partial folder, audit it once more at the release level, and move it
    into place. ``failed_scenes`` (scene -> reason) are scenes that could not be built:
    they are left out and listed in ``audit/audit_summary.json``.

    Resumable: the release is written under ``<out>/.<name>.partial/`` and renamed only
    when complete, so a killed run leaves no release folder; the next run rewrites the
    partial folder (same bytes) or, when it was complete, just finishes the move.
    ``workers``: processes for the release-level audit of the scene slices (same bytes for
    any number). ``solvability``: a :func:`release_solvability` report of the built scenes;
    its aggregates go into the dataset card and the report itself into the private bundle.
    """
    check_version(version)
    check_release_seed(root_seed)
    failed_scenes = dict(sorted((failed_scenes or {}).items()))
    public_dir, private_dir = folder_names(out, version)
    partial = _partial_dir(out, public_dir)
    if (partial / PARTIAL_DONE).is_file():
        return _finish(partial, public_dir, private_dir)
    for d in (public_dir, private_dir):
        if d.exists():
            msg = describe("release folder exists", file=d, fix="choose a new version or remove the folder")
            raise UsageError(msg)
    if not builds:
        msg = describe("no scene was built; nothing to release", field="scenes",
                       found=f"{len(failed_scenes)} failed: " + "; ".join(f"{k}: {v}" for k, v in failed_scenes.items())[:800])
        raise AuditError(msg)
    builds = sorted(builds, key=lambda b: b.scene_id)
    # 1) Every scene audited once (by its worker, or here); failed pair groups are excluded.
    excluded: dict[str, str] = {}
    audits: dict[str, SceneAudit] = {}
    for sb in builds:
        audits[sb.scene_id] = sb.audit if sb.audit is not None else audit_scene(sb, root_seed)
        excluded.update(audits[sb.scene_id].excluded)
        echo(f"  {sb.scene_id}: {len(audits[sb.scene_id].excluded)} episodes excluded with their pair groups")
    unsolvable = set((solvability or {}).get("gate", {}).get("unsolvable_excluded") or ())
    for e, reason in unsolvable_exclusions([b.folder for b in builds], unsolvable).items():
        excluded.setdefault(e, reason)
    if unsolvable:
        echo(f"  {len(unsolvable)} episodes the oracle cannot solve excluded with their pair groups")
    on_step("scene audits")
    n_total = sum(a.episodes for a in audits.values())
    if n_total and len(excluded) >= n_total:
        firsts = [f"{r['check']}: {r['first_failure']}" for a in audits.values() for r in a.summary
                  if r["blocking"] and not r["passed"]]
        msg = f"every one of the {n_total} episodes failed a blocking audit; nothing to release. First failures: " + \
            "; ".join(firsts)[:800]
        raise AuditError(msg)
    chash = hashlib.sha256("".join(sorted(b.config_hash for b in builds)).encode()).hexdigest()
    # 2) Write public shards and the private bundle (streaming, one scene at a time).
    shutil.rmtree(partial, ignore_errors=True)  # a killed earlier run's partial output
    wpub, wpriv = partial / public_dir.name, partial / private_dir.name
    layout = write_shards(wpub, wpriv, builds, set(excluded), root_seed=root_seed, config_hash=chash,
                          version=version, workers=workers)
    sizes = layout.sizes
    on_step("shards")
    for sb in builds:
        copy_scene_products(wpriv, sb)
        a = audits[sb.scene_id]
        dst = wpriv / "audit" / f"pre_release_{sb.scene_id}"
        if a.manifest_dir is not None and Path(a.manifest_dir).is_dir():
            shutil.copytree(a.manifest_dir, dst, dirs_exist_ok=True)
    sources = write_sources(wpub, builds)
    _json_with_canary(wpub / "assumptions.json", authored_assumptions())
    change_density_figure(wpub / "figures" / "change_density.png", builds)
    on_step("scene products")
    # 3) Audit the written release: release-level checks only (scene-level ones ran in step 1).
    passed, final = audit_release(wpub, wpriv, layout, root_seed, wpriv / "audit", workers=workers)
    # Scene-level checks are reported as run (before exclusions: their failed episodes
    # are the excluded ones); the release passes when its release-level checks pass.
    scene_level: dict[str, dict[str, Any]] = {}
    for sb in builds:
        _merge_summaries(scene_level, [r for r in audits[sb.scene_id].summary if r["check"] not in final])
    merged = {**{k: {**v, "audited": "per scene, before exclusions"} for k, v in scene_level.items()},
              **{k: {**v, "audited": "written release"} for k, v in final.items()}}
    order = {c: i for i, c in enumerate(_check_order())}
    checks = sorted(merged.values(), key=lambda c: (order.get(c["check"], len(order)), c["check"]))
    parquet_io.atomic_write_json(wpriv / "audit" / "audit_summary.json",
                                 {"layout": "release", "passed": passed, "checks": checks})
    on_step("release audit")
    by_check: dict[str, int] = {}
    for reason in excluded.values():
        by_check[reason] = by_check.get(reason, 0) + 1
    # Public summary: counts only (no timings: the release is byte-identical across runs).
    # Failure details name private values (answers, world ids) and stay in the private bundle.
    public_checks = [{k: v for k, v in c.items() if k not in ("first_failure", "seconds")} for c in checks]
    audit_doc = {"passed": passed, "layout": "release", "episodes": n_total - len(excluded),
                 "checks": public_checks, "excluded_episodes": len(excluded),
                 "excluded_by_check": dict(sorted(by_check.items())),
                 "scenes": [b.scene_id for b in builds], "failed_scenes": failed_scenes}
    _json_with_canary(wpub / "audit" / "audit_summary.json", audit_doc)
    if not passed:
        names = ", ".join(c["check"] for c in checks if c["blocking"] and not c["passed"])
        msg = f"the written release fails blocking audits ({names}); see {wpriv / 'audit'}"
        raise AuditError(msg)
    # 4) Card, Croissant, manifest, checksums (last: they describe every other file).
    file_bytes = {f["path"]: f["bytes"] for f in write_checksums(wpub)}
    parquet_io.atomic_write_text(wpub / "README.md",
                                 dataset_card(version, sizes, sources, audit_doc, [b.scene_id for b in builds],
                                              file_bytes, solvability=solvability))
    if solvability is not None:
        from .solvability import format_report

        parquet_io.atomic_write_json(wpriv / "audit" / "solvability.json", solvability)
        parquet_io.atomic_write_text(wpriv / "audit" / "solvability.md", format_report(solvability))
    cr_path = wpub / "croissant.json"
    parquet_io.atomic_write_json(cr_path, {k: v for k, v in croissant(wpub, version, sizes).items()
                                           if v is not None})
    validate_croissant(cr_path)
    write_release_manifest(wpub, version, root_seed=root_seed, config_hash=chash)
    parquet_io.atomic_write_json(partial / PARTIAL_DONE, {
        "sizes": sizes, "excluded": dict(sorted(excluded.items())), "audit_passed": passed,
        "failed_scenes": failed_scenes})
    on_step("card and checksums")
    return _finish(partial, public_dir, private_dir)


def _check_order() -> list[str]:
    from audits import runner

    return [c.name for c in runner.ALL_CHECKS]


MANIFEST = "release_manifest.json"
CHECKSUMS = "SHA256SUMS"


def write_release_manifest(public_dir: Path, version: str, *, root_seed: int, config_hash: str) -> None:
    files = write_checksums(public_dir, exclude=(MANIFEST, CHECKSUMS))
    doc = {"schema": "release_manifest", "name": release_params()["dataset_name"], "version": version,
           "code_version": __version__,
           "seed_commitment": seeding.public_seed_commitment(root_seed),
           "config_hash": config_hash, "canary": canary(), "files": files,
           "schemas": {n: schemas.schema_version(n) for n in ("episode_public", "observation", "episode_private",
                                                             "audit_result", "release_manifest")}}
    parquet_io.atomic_write_json(public_dir / MANIFEST, doc, schema="release_manifest")
    all_files = write_checksums(public_dir, exclude=(CHECKSUMS,))
    parquet_io.atomic_write_text(public_dir / CHECKSUMS, sha256sums_text(all_files))


def verify_files(public_dir: Path) -> list[str]:
    """Problems with the release's files: checksums, sizes, missing or unlisted files, schemas."""
    public_dir = Path(public_dir)
    problems = []
    manifest = parquet_io.read_json(public_dir / MANIFEST, schema="release_manifest")
    listed = {f["path"]: f for f in manifest["files"]}
    for rel, f in sorted(listed.items()):
        path = public_dir / rel
        if not path.is_file():
            problems.append(f"{rel}: listed in {MANIFEST} but missing")
            continue
        if path.stat().st_size != f["bytes"] or sha256_file(path) != f["sha256"]:
            problems.append(f"{rel}: checksum or size differs from {MANIFEST}")
    actual = {p.relative_to(public_dir).as_posix() for p in public_dir.rglob("*") if p.is_file()}
    for rel in sorted(actual - set(listed) - {MANIFEST, CHECKSUMS}):
        problems.append(f"{rel}: not listed in {MANIFEST}")
    sums = public_dir / CHECKSUMS
    if not sums.is_file():
        problems.append(f"{CHECKSUMS} missing")
    else:
        for line in sums.read_text(encoding="utf-8").splitlines():
            if not line or line.startswith("#"):
                continue
            digest, rel = line.split("  ", 1)
            if not (public_dir / rel).is_file() or sha256_file(public_dir / rel) != digest:
                problems.append(f"{rel}: {CHECKSUMS} entry does not match")
    for path in sorted((public_dir / "data").rglob("*.parquet")):
        schema = "observation" if path.parent.name == HISTORY else "episode_public"
        try:
            parquet_io.read_table(path, schema=schema)
        except Exception as exc:  # noqa: BLE001 - every unreadable shard is a reported problem
            problems.append(f"{path.relative_to(public_dir)}: {exc}")
    try:
        validate_croissant(public_dir / "croissant.json")
    except SchemaError as exc:
        problems.append(str(exc)[:500])
    return problems
