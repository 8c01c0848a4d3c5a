"""The private evaluator: P-track prediction files and N1-N5 agents in the loop.

Entry points
------------
- :func:`evaluate_predictions` (P track): a Parquet or JSONL file of ``submission_prediction``
  rows (``episode_id``, ``state_id``, ``probability``), validated against
  ``schemas/submission_prediction.schema.json`` and the split's episodes before anything is
  scored. Every problem names the row (0-based; JSONL also gives the 1-based line) and the
  field, with expected and found values and how many rows share it.
- :func:`evaluate_agent` (N1-N5): runs an agent program (:mod:`evoworld_build.agent_protocol`)
  episode by episode in the high-level environment (:mod:`evoworld_build.env`). Each finished
  episode is appended to ``episodes.jsonl`` and ``progress.json`` is rewritten, so a stopped
  run still reports what it completed and how many remain (:func:`summarize_run`). A
  crashing, hanging or garbage-printing agent fails that episode (reason logged) and the
  run goes on; failed episodes stay in every denominator.
- :func:`evaluate` the EvalAI-style entry point.

A build folder is ``OUT/<scene>/`` (or ``OUT`` holding several): ``public/<split>/<family>``,
``private/<split>/<family>``, ``public/<split>/history`` and ``stages/``. The evaluator reads
the private tree; agents get public fields only. Metrics: :mod:`evoworld_build.metrics`.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from . import config, metrics, parquet_io, schemas
from . import params as manifest_params
from .agent_protocol import AgentFailure, AgentProcess, agent_argv
from .env import HighLevelEnv, SceneWorld
from .errors import EvaluationError, UsageError, describe
from .metrics import MetricParams, NavOutcome
from .queries import TaskParams

NAV_FAMILIES = ("N1", "N2", "N3", "N4", "N5")
SPLITS = ("train", "val", "test")
SUBMISSION_SCHEMA = "submission_prediction"
P_STRATA = ("world_variant", "staleness", "transition_class", "mobility", "split")
NAV_STRATA = ("protocol", *P_STRATA)


# ---------------------------------------------------------------------------------------
# Build folders and episodes
# ---------------------------------------------------------------------------------------


def scene_dirs(build_dir: str | Path) -> list[Path]:
    """Scene folders of a build: the folder itself, or its children, that hold ``private/``."""
    return config.scene_build_dirs(build_dir, "private", fix="point --build at a build-scene output "
                                                             "(the evaluator needs the private tree)")


def _read_parts(folder: Path, schema: str) -> pa.Table | None:
    parts = sorted(folder.glob("part-*.parquet"))
    if not parts:
        return None
    return pa.concat_tables([parquet_io.read_table(p, schema=schema) for p in parts])


@dataclass
class SplitEpisodes:
    """Public and private rows of one split's families, joined by episode id (sorted)."""

    public: list[dict[str, Any]]
    private: dict[str, dict[str, Any]]
    scene_of: dict[str, Path]
    history: dict[str, dict[str, Any]]  # evidence id -> public observation row


def load_episodes(build_dir: str | Path, split: str, families: Sequence[str], *,
                  with_history: bool = True) -> SplitEpisodes:
    """All episodes of ``families`` in ``split`` over the build's scenes."""
    if split not in SPLITS:
        msg = describe("unknown split", field="--split", expected=list(SPLITS), found=split)
        raise UsageError(msg)
    pub_rows: list[dict[str, Any]] = []
    priv: dict[str, dict[str, Any]] = {}
    scene_of: dict[str, Path] = {}
    history: dict[str, dict[str, Any]] = {}
    for sd in scene_dirs(build_dir):
        for fam in families:
            pub = _read_parts(sd / "public" / split / fam, "episode_public")
            pri = _read_parts(sd / "private" / split / fam, "episode_private")
            if pub is None and pri is None:
                continue
            if pub is None or pri is None:
                msg = describe("public and private shards do not pair up", file=sd / "private" / split / fam,
                               expected="both trees for every family", found="one of them missing")
                raise EvaluationError(msg)
            pri_rows = {r["episode_id"]: r for r in pri.to_pylist()}
            for r in pub.to_pylist():
                if r["episode_id"] not in pri_rows:
                    msg = describe("public episode has no private row", file=sd / "private" / split / fam,
                                   record=r["episode_id"], expected="one private row per episode", found="none")
                    raise EvaluationError(msg)
                pub_rows.append(r)
                priv[r["episode_id"]] = pri_rows[r["episode_id"]]
                scene_of[r["episode_id"]] = sd
        if with_history:
            h = _read_parts(sd / "public" / split / "history", "observation")
            if h is not None:
                cols = [c for c in schemas.columns_with("observation", "public") if c in h.column_names]
                for r in h.select(cols).to_pylist():
                    history[r["evidence_id"]] = r
    pub_rows.sort(key=lambda r: r["episode_id"])
    return SplitEpisodes(pub_rows, priv, scene_of, history)


def staleness_hours(row: Mapping[str, Any], history: Mapping[str, Mapping[str, Any]]) -> float | None:
    """Hours from the target's last positive public observation to the query time."""
    last = None
    for e in row.get("history_evidence_ids") or []:
        h = history.get(e)
        if h is not None and h["outcome"] == "seen" and h["t"] <= row["query_time"]:
            last = h["t"] if last is None else max(last, h["t"])
    return None if last is None else (float(row["query_time"]) - float(last)) / 3600.0


def strata_labels(episodes: SplitEpisodes, p: MetricParams, *, protocol: bool) -> dict[str, list[str]]:
    """family -> per-episode labels, in ``episodes.public`` order."""
    out: dict[str, list[str]] = {k: [] for k in (NAV_STRATA if protocol else P_STRATA)}
    for r in episodes.public:
        pr = episodes.private[r["episode_id"]]
        if protocol:
            out["protocol"].append(r["task_type"])
        out["world_variant"].append(pr.get("world_variant"))
        out["staleness"].append(metrics.staleness_label(staleness_hours(r, episodes.history), p.staleness_edges_h))
        out["transition_class"].append(pr.get("transition_class"))
        out["mobility"].append(pr.get("mobility"))
        out["split"].append(r["split"])
    return out


# ---------------------------------------------------------------------------------------
# P track: reading and validating a submission
# ---------------------------------------------------------------------------------------


class SubmissionProblems:
    """Collects validation problems (each names row, field, expected, found, count)."""

    def __init__(self, where: str, line_offset: int | None) -> None:
        self.where = where
        self.line_offset = line_offset
        self.items: list[str] = []

    def add(self, problem: str, rows: np.ndarray, field: str, expected: str, found: Callable[[int], Any]) -> None:
        rows = np.flatnonzero(rows) if rows.dtype == bool else np.asarray(rows)
        if len(rows) == 0:
            return
        r = int(rows[0])
        rec = f"row {r}" + (f" (line {r + self.line_offset})" if self.line_offset is not None else "")
        more = f" ({len(rows)} rows like this)" if len(rows) > 1 else ""
        self.items.append(describe(problem + more, file=self.where, record=rec, field=field,
                                   expected=expected, found=found(r)))

    def raise_if_any(self) -> None:
        if self.items:
            head = f"submission rejected ({len(self.items)} problem{'s' if len(self.items) > 1 else ''}):"
            raise EvaluationError(head + "\n  - " + "\n  - ".join(self.items[:20]))


def read_submission(path: str | Path, p: MetricParams) -> tuple[pa.Table, int | None]:
    """Read a Parquet or JSONL submission; returns the table and the JSONL line offset."""
    path = Path(path)
    if not path.is_file():
        msg = describe("prediction file not found", file=path, fix="pass --predictions FILE")
        raise UsageError(msg)
    size = path.stat().st_size
    if size > p.max_submission_bytes:
        msg = describe("prediction file is too large", file=path,
                       expected=f"at most {p.max_submission_bytes} bytes (manifests/evaluation max_submission_bytes)",
                       found=f"{size} bytes", fix="submit Parquet, one row per (episode, candidate)")
        raise EvaluationError(msg)
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        try:
            return pq.read_table(path), None
        except (pa.ArrowInvalid, OSError) as exc:
            msg = describe("not a readable Parquet file", file=path, expected="Parquet", found=str(exc)[:200])
            raise EvaluationError(msg) from exc
    if suffix in (".jsonl", ".ndjson", ".json"):
        return _read_jsonl(path), 1
    msg = describe("unknown prediction file type", file=path, expected=".parquet or .jsonl", found=suffix or "none")
    raise EvaluationError(msg)


def _read_jsonl(path: Path) -> pa.Table:
    """JSONL via pyarrow (fast); on any parse problem, a line-by-line pass names the line."""
    import pyarrow.json as pj

    try:
        return pj.read_json(path, read_options=pj.ReadOptions(block_size=1 << 24))
    except (pa.ArrowInvalid, pa.ArrowTypeError, pa.ArrowNotImplementedError) as exc:
        first = str(exc).splitlines()[0][:200]
    _locate_jsonl_problem(path, first)
    msg = describe("prediction file is not valid JSONL", file=path, expected="one JSON object per line",
                   found=first)
    raise EvaluationError(msg)


def _locate_jsonl_problem(path: Path, arrow_message: str) -> None:
    """Find the first bad line and raise an error naming it (line, field, expected, found)."""
    fields = schemas.properties(SUBMISSION_SCHEMA)
    with path.open("rb") as fh:
        for n, raw in enumerate(fh, start=1):
            if not raw.strip():
                continue
            try:
                obj = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                msg = describe("line is not JSON", file=path, line=n, expected="a JSON object", found=str(exc))
                raise EvaluationError(msg) from None
            if not isinstance(obj, dict):
                msg = describe("line is not a JSON object", file=path, line=n, expected="an object",
                               found=type(obj).__name__)
                raise EvaluationError(msg)
            for name, spec in fields.items():
                want = spec.get("x-arrow-type", "")
                v = obj.get(name)
                if v is None:
                    continue
                if want == "string" and not isinstance(v, str):
                    msg = describe("field has the wrong type", file=path, line=n, field=name, expected="a string",
                                   found=v)
                    raise EvaluationError(msg)
                if want.startswith("float") and (isinstance(v, bool) or not isinstance(v, int | float)):
                    msg = describe("field has the wrong type", file=path, line=n, field=name, expected="a number",
                                   found=v)
                    raise EvaluationError(msg)
                if want.startswith("float") and not math.isfinite(float(v)):
                    msg = describe("probability is not finite", file=path, line=n, field=name,
                                   expected="a finite number in [0, 1]", found=v)
                    raise EvaluationError(msg)


def _as_string(table: pa.Table, name: str, probs: SubmissionProblems) -> pa.ChunkedArray | None:
    col = table[name]
    if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
        return col
    if pa.types.is_dictionary(col.type) and pa.types.is_string(col.type.value_type):
        return col.cast(pa.string())
    probs.add("column has the wrong type", np.array([0]), name, "string (schema submission_prediction)",
              lambda r: str(col.type))
    return None


def _as_float(table: pa.Table, name: str, probs: SubmissionProblems) -> np.ndarray | None:
    col = table[name]
    if pa.types.is_floating(col.type) or pa.types.is_integer(col.type):
        return pc.cast(col, pa.float64()).to_numpy(zero_copy_only=False)
    probs.add("column has the wrong type", np.array([0]), name, "float64 (schema submission_prediction)",
              lambda r: str(col.type))
    return None


@dataclass
class PEpisodes:
    """The split's P episodes as arrays (episode order: sorted ids)."""

    ids: list[str]
    n_candidates: np.ndarray
    vocab: list[str]
    cand_keys: np.ndarray  # sorted ep * V + state code of every candidate
    true_key: np.ndarray  # (E,) ep * V + true state code (-1 when the truth is not a candidate)
    episodes: SplitEpisodes


def p_episodes(build_dir: str | Path, split: str) -> PEpisodes:
    """The split's P episodes of a build, indexed for vectorised validation and scoring."""
    eps = load_episodes(build_dir, split, ("P",))
    if not eps.public:
        msg = describe("split has no P episodes", file=build_dir, record=split, expected="P episodes",
                       found="none")
        raise EvaluationError(msg)
    return p_index(eps)


def p_index(eps: SplitEpisodes) -> PEpisodes:
    """Candidate keys (episode * V + state code) and true keys of P episodes."""
    vocab = sorted({s for r in eps.public for s in r["candidate_states"]})
    code = {s: i for i, s in enumerate(vocab)}
    v = len(vocab)
    keys, truth, n_cand = [], [], []
    for e, r in enumerate(eps.public):
        cs = r["candidate_states"]
        n_cand.append(len(cs))
        keys.extend(e * v + code[s] for s in cs)
        true = eps.private[r["episode_id"]]["current_state"]
        # A target on a hidden state outside the candidates maps to 'unknown' (the
        # reference code scored the raw state and floored NLL instead).
        label = true if true in cs else "unknown"
        truth.append(e * v + code[label] if label in cs else -1)
    return PEpisodes([r["episode_id"] for r in eps.public], np.asarray(n_cand, dtype=np.int64), vocab,
                     np.sort(np.asarray(keys, dtype=np.int64)), np.asarray(truth, dtype=np.int64), eps)


def _codes(values: pa.ChunkedArray, vocab: list[str]) -> np.ndarray:
    """Index of each value in ``vocab`` (-1 when absent), computed on the dictionary only."""
    enc = pc.dictionary_encode(values).combine_chunks()
    found = pc.index_in(enc.dictionary, value_set=pa.array(vocab, pa.string()))
    dict_codes = pc.fill_null(found, -1).to_numpy(zero_copy_only=False).astype(np.int64)
    idx = enc.indices.to_numpy(zero_copy_only=False).astype(np.int64)
    return dict_codes[idx]


def validate_submission(table: pa.Table, pe: PEpisodes, p: MetricParams, *, where: str,
                        line_offset: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check a submission against its schema and the split; returns (ep, prob, is_true) rows."""
    probs = SubmissionProblems(where, line_offset)
    spec = schemas.load_schema(SUBMISSION_SCHEMA)
    required = list(spec.get("required", []))
    allowed = set(spec["properties"])
    missing = [c for c in required if c not in table.column_names]
    if missing:
        msg = describe("submission lacks required columns", file=where, field=", ".join(missing),
                       expected=f"columns {required} (schema {SUBMISSION_SCHEMA})", found=table.column_names)
        raise EvaluationError(msg)
    extra = [c for c in table.column_names if c not in allowed]
    if extra:
        probs.add("unexpected column", np.array([0]), extra[0], f"only {sorted(allowed)}", lambda r: extra)
    eid = _as_string(table, "episode_id", probs)
    sid = _as_string(table, "state_id", probs)
    prob = _as_float(table, "probability", probs)
    probs.raise_if_any()
    assert eid is not None and sid is not None and prob is not None
    n = table.num_rows
    if n == 0:
        msg = describe("submission has no rows", file=where, expected="one row per (episode, candidate)", found=0)
        raise EvaluationError(msg)
    for name, col in (("episode_id", eid), ("state_id", sid)):
        nulls = pc.is_null(col).to_numpy(zero_copy_only=False)
        probs.add("missing value", nulls, name, "a string", lambda r: None)
    pnull = pc.is_null(table["probability"]).to_numpy(zero_copy_only=False)
    probs.add("missing value", pnull, "probability", "a number", lambda r: None)
    bad = ~np.isfinite(prob) & ~pnull
    probs.add("probability is not finite", bad, "probability", "a finite number in [0, 1]", lambda r: float(prob[r]))
    probs.add("probability is negative", np.isfinite(prob) & (prob < 0), "probability", "a number in [0, 1]",
              lambda r: float(prob[r]))
    probs.add("probability is above 1", np.isfinite(prob) & (prob > 1 + p.sum_tolerance), "probability",
              "a number in [0, 1]", lambda r: float(prob[r]))
    probs.raise_if_any()
    ep = _codes(eid, pe.ids)

    def value_of(col: pa.ChunkedArray) -> Callable[[int], Any]:
        return lambda r: col[r].as_py()

    probs.add("unknown episode id (not a P episode of this split)", ep < 0, "episode_id",
              "an episode_id of the split's P episodes", value_of(eid))
    probs.raise_if_any()
    v = len(pe.vocab)
    st = _codes(sid, pe.vocab)
    key = ep * v + np.where(st >= 0, st, 0)
    pos = np.searchsorted(pe.cand_keys, key)
    known = (st >= 0) & (pos < len(pe.cand_keys)) & (pe.cand_keys[np.minimum(pos, len(pe.cand_keys) - 1)] == key)
    probs.add("state is not a candidate of the episode", ~known, "state_id",
              "one of the episode's candidate_states (or 'unknown')", value_of(sid))
    probs.raise_if_any()
    order = np.argsort(key, kind="stable")
    ks = key[order]
    dup = np.flatnonzero(ks[1:] == ks[:-1])
    if len(dup):
        rows = np.sort(order[dup + 1])
        probs.add("duplicate (episode_id, state_id) row", rows, "state_id", "one row per candidate", value_of(sid))
    per_ep = np.bincount(ep, minlength=len(pe.ids))
    absent = np.flatnonzero(per_ep == 0)
    if len(absent):
        probs.items.append(describe(f"episodes without predictions ({len(absent)} of {len(pe.ids)})", file=where,
                                    field="episode_id", expected="rows for every P episode of the split",
                                    found=pe.ids[int(absent[0])]))
    too_many = np.flatnonzero(per_ep > p.max_rows_per_episode)
    if len(too_many):
        probs.add("too many rows for one episode", np.isin(ep, too_many), "episode_id",
                  f"at most {p.max_rows_per_episode}", value_of(eid))
    sums = np.bincount(ep, weights=np.nan_to_num(prob), minlength=len(pe.ids))
    off = np.flatnonzero((per_ep > 0) & (np.abs(sums - 1.0) > p.sum_tolerance))
    if len(off):
        first_row = np.isin(ep, off)
        probs.add(f"probabilities of an episode do not sum to 1 ({len(off)} episodes)", first_row, "probability",
                  f"a sum of 1 +/- {p.sum_tolerance} per episode",
                  lambda r: f"episode {pe.ids[int(ep[r])]} sums to {sums[int(ep[r])]:.6g}")
    probs.raise_if_any()
    is_true = key == pe.true_key[ep]
    return ep, prob, is_true


def evaluate_predictions(build_dir: str | Path, split: str, predictions_file: str | Path, *,
                         out_dir: str | Path | None = None, params: MetricParams | None = None) -> dict[str, Any]:
    """Score a P-track submission (see the module docstring); writes JSON + a table to ``out_dir``."""
    p = params or MetricParams.from_manifest()
    pe = p_episodes(build_dir, split)
    table, offset = read_submission(predictions_file, p)
    ep, prob, is_true = validate_submission(table, pe, p, where=str(predictions_file), line_offset=offset)
    return score_predictions(pe, ep, prob, is_true, p, split=split, out_dir=out_dir)


def score_predictions(pe: PEpisodes, ep: np.ndarray, prob: np.ndarray, is_true: np.ndarray, p: MetricParams, *,
                      split: str, out_dir: str | Path | None) -> dict[str, Any]:
    cols = metrics.belief_columns(ep, prob, is_true, pe.n_candidates, p)
    cols["one"] = np.ones(len(pe.ids))
    cols.update(metrics.ece_columns(cols, p))
    table = metrics.belief_metric_table(cols, p)
    clusters = [r["query_id"] for r in pe.episodes.public]
    strata = strata_labels(pe.episodes, p, protocol=False)
    summ = metrics.summarize(cols, table, clusters, strata, p, seed_key=f"P|{split}", with_ece=True)
    result = {"track": "P", "split": split, "episodes": len(pe.ids), "rows": int(len(prob)),
              **summ.to_dict(), "definitions": "README: Evaluation metrics"}
    if out_dir is not None:
        out = Path(out_dir)
        per_ep = [{"episode_id": e, **{k: float(cols[k][i]) for k in ("top1", "mrr", "nll", "brier", "rank",
                                                                       "confidence")}}
                  for i, e in enumerate(pe.ids)]
        parquet_io.atomic_write_text(out / "episodes.jsonl", "".join(json.dumps(r) + "\n" for r in per_ep))
        parquet_io.atomic_write_json(out / "summary.json", _jsonable(result))
        parquet_io.atomic_write_text(out / "summary.md", metrics.format_table(result, f"P track, {split}"))
    return result


# ---------------------------------------------------------------------------------------
# N1-N5: agents in the loop
# ---------------------------------------------------------------------------------------


def dev_root_seed() -> int:
    return int(manifest_params.value("build/default", "dev_root_seed"))


def reference_path(pub: Mapping[str, Any], priv: Mapping[str, Any]) -> float:
    """L_ref for SPL: the build's private oracle path (fixed, or for N4 the time-feasible
    dynamic oracle, computed at build time with :func:`metrics.dynamic_oracle_path`)."""
    del pub
    v = priv.get("oracle_path_m")
    return math.inf if v is None else float(v)


def _slot_of_state_at_query(world: SceneWorld, pub: Mapping[str, Any], priv: Mapping[str, Any]) -> str:
    tl = world.timelines[priv["world_variant"]]
    slot = int(tl.state_at(float(pub["query_time"]))[world.object_index(pub["object_id"])])
    return str(world.index.slots.slot_id.iloc[slot])


def window_schedule(pub: Mapping[str, Any], priv: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The N4 schedule inside the episode's evaluation window [t_q, t_q + budget_time_s]."""
    if pub["task_type"] != "N4":
        return []
    return [r for r in metrics.parse_schedule(priv.get("n4_schedule"))
            if float(r["time_s"]) <= float(pub["budget_time_s"])]


def outcome_of(env: HighLevelEnv, ref: float, pub: Mapping[str, Any], priv: Mapping[str, Any],
               failure: str = "") -> NavOutcome:
    sched = window_schedule(pub, priv)
    first_inv = metrics.first_invalidating(sched, priv["current_state"])
    tr = env.trace
    return NavOutcome(success=bool(tr.success) and not failure, path_m=env.distance, elapsed_s=env.elapsed,
                      inspections=env.inspections, ref_path_m=ref, first_inspection=tr.first_inspection,
                      found=tr.found, success_time_s=tr.success_time_s, dynamic_member=first_inv is not None,
                      first_invalidating_s=first_inv, revisits=tr.revisits, revisit_successes=tr.revisit_successes,
                      failure=failure)


def run_episode(env: HighLevelEnv, agent: AgentProcess, history: list[dict[str, Any]], time_limit_s: float) -> str:
    """Drive one episode; returns '' or the agent failure reason (the env is ended either way)."""
    deadline = time.monotonic() + time_limit_s
    try:
        if not agent.alive:
            agent.start()
        msg = env.reset()
        msg["history"] = history
        agent.send(msg)
        while not env.done:
            action = agent.receive(deadline)
            obs = env.step(action)
            if obs["done"]:
                break
            agent.send(obs)
        reason = env.trace.end_reason
        agent.send({"type": "end", "episode_id": env.episode_id, "reason": reason})
        # An action the environment could not parse is a protocol failure of the agent.
        return reason if reason.startswith("invalid_action") else ""
    except AgentFailure as exc:
        env.fail(exc.reason)
        agent.kill()  # restarted for the next episode
        return exc.reason


def evaluate_agent(build_dir: str | Path, split: str, agent_command: str | Sequence[str], *,
                   out_dir: str | Path, root_seed: int | None = None, families: Sequence[str] = NAV_FAMILIES,
                   limit: int | None = None, params: MetricParams | None = None,
                   time_limit_s: float | None = None, agent_workdir: str | Path | None = None) -> dict[str, Any]:
    """Run an agent on every N1-N5 episode of ``split``; results per episode as they finish.

    Already completed episodes in ``out_dir/episodes.jsonl`` are kept and skipped (a
    stopped run resumes). ``out_dir`` is private (it logs true states); the agent works in
    ``agent_workdir``, by default a fresh temporary folder outside it, so it cannot read
    earlier answers. Returns the summary (also ``summary.json`` / ``summary.md``), which is
    also written, with the remaining count, when the run is interrupted.
    """
    p = params or MetricParams.from_manifest()
    task = TaskParams.from_manifest()
    seed = dev_root_seed() if root_seed is None else int(root_seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    argv = agent_argv(agent_command)
    eps = load_episodes(build_dir, split, families)
    todo = eps.public[:limit] if limit is not None else eps.public
    done_ids = _completed(out / "episodes.jsonl")
    worlds: dict[Path, SceneWorld] = {}
    owned = agent_workdir is None  # our temporary folder: removed at the end, its stderr kept
    work = Path(tempfile.mkdtemp(prefix="evoworld-agent-")) if owned else Path(agent_workdir)
    agent = AgentProcess(argv, work, max_line_bytes=p.max_line_bytes)
    limit_s = p.agent_time_limit_s if time_limit_s is None else float(time_limit_s)
    _write_progress(out, len(todo), done_ids, split, status="running")
    try:
        with open(out / "episodes.jsonl", "a", encoding="utf-8") as log, \
                open(out / "steps.jsonl", "a", encoding="utf-8") as steps:
            for pub in todo:
                eid = pub["episode_id"]
                if eid in done_ids:
                    continue
                priv = eps.private[eid]
                sd = eps.scene_of[eid]
                if sd not in worlds:
                    worlds[sd] = SceneWorld.load(sd, seed)
                world = worlds[sd]
                _check_success_rule(pub, p)
                env = HighLevelEnv(world, pub, priv, p, task)
                hist = [eps.history[e] for e in pub.get("history_evidence_ids") or [] if e in eps.history]
                failure = run_episode(env, agent, hist, limit_s)
                ref = reference_path(pub, priv)
                o = outcome_of(env, ref, pub, priv, failure)
                rec = {"episode_id": eid, "task_type": pub["task_type"], "query_id": pub["query_id"],
                       "split": pub["split"], "end_reason": env.trace.end_reason, "failure": failure,
                       "stop_checks": env.trace.stop_checks, "beliefs": env.trace.beliefs,
                       "belief_problems": env.trace.belief_problems, **_outcome_dict(o)}
                log.write(json.dumps(_jsonable(rec)) + "\n")
                log.flush()
                os.fsync(log.fileno())
                for s in env.trace.steps:
                    steps.write(json.dumps(_jsonable(s)) + "\n")
                steps.flush()
                done_ids.add(eid)
                _write_progress(out, len(todo), done_ids, split, status="running")
    except BaseException:
        # Stopped (Ctrl-C, SIGTERM via KeyboardInterrupt, an evaluator error): still report
        # what was completed and how many remain, then re-raise.
        _finish_agent(agent, out, owned)
        _write_progress(out, len(todo), done_ids, split, status="partial")
        summarize_run(build_dir, split, out, families=families, limit=limit, params=p)
        raise
    _finish_agent(agent, out, owned)
    status = "complete" if all(r["episode_id"] in done_ids for r in todo) else "partial"
    _write_progress(out, len(todo), done_ids, split, status=status)
    return summarize_run(build_dir, split, out, families=families, limit=limit, params=p)


def _finish_agent(agent: AgentProcess, out: Path, owned: bool) -> None:
    """Stop the agent; when its folder is our temporary one, append its stderr to the run's
    ``agent_stderr.log`` and remove the folder (runs must not pile up folders in /tmp)."""
    agent.stop()
    if not owned:
        return
    err = agent.workdir / "stderr.log"
    if err.is_file() and err.stat().st_size:
        with open(out / "agent_stderr.log", "ab") as dst, open(err, "rb") as src:
            shutil.copyfileobj(src, dst)
    shutil.rmtree(agent.workdir, ignore_errors=True)


def _check_success_rule(pub: Mapping[str, Any], p: MetricParams) -> None:
    r = pub.get("success_radius_m")
    if r is None or abs(float(r) - p.success_radius_m) > 1e-9:
        msg = describe("episode's success radius differs from the evaluator's rule", record=pub["episode_id"],
                       field="success_radius_m", expected=p.success_radius_m, found=r,
                       fix="rebuild the episodes or correct manifests/evaluation/evaluation.json")
        raise EvaluationError(msg)


def _outcome_dict(o: NavOutcome) -> dict[str, Any]:
    return {k: getattr(o, k) for k in NavOutcome.__dataclass_fields__}


def _completed(path: Path) -> set[str]:
    """Episode ids already logged (a truncated last line from a killed run is ignored)."""
    if not path.is_file():
        return set()
    ids = set()
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    good = []
    for line in lines:
        try:
            ids.add(json.loads(line)["episode_id"])
            good.append(line)
        except (json.JSONDecodeError, KeyError):
            continue
    if len(good) != len(lines):
        parquet_io.atomic_write_text(path, "".join(g if g.endswith("\n") else g + "\n" for g in good))
    return ids


def _write_progress(out: Path, total: int, done: set[str], split: str, *, status: str) -> None:
    parquet_io.atomic_write_json(out / "progress.json", {"split": split, "total": total, "completed": len(done),
                                                         "remaining": total - len(done), "status": status})


def summarize_run(build_dir: str | Path, split: str, out_dir: str | Path, *, families: Sequence[str] = NAV_FAMILIES,
                  limit: int | None = None, params: MetricParams | None = None) -> dict[str, Any]:
    """Metrics over the episodes a (possibly stopped) run completed, with how many remain."""
    p = params or MetricParams.from_manifest()
    out = Path(out_dir)
    eps = load_episodes(build_dir, split, families)
    todo = eps.public[:limit] if limit is not None else eps.public
    logged = {}
    path = out / "episodes.jsonl"
    if path.is_file():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            logged[r["episode_id"]] = r
    rows = [r for r in todo if r["episode_id"] in logged]
    sub = SplitEpisodes(rows, eps.private, eps.scene_of, eps.history)
    outcomes = [NavOutcome(**{k: _float_or(logged[r["episode_id"]][k]) for k in NavOutcome.__dataclass_fields__})
                for r in rows]
    cols = metrics.navigation_columns(outcomes)
    summ = metrics.summarize(cols, metrics.NAV_METRICS, [r["query_id"] for r in rows],
                             strata_labels(sub, p, protocol=True), p, seed_key=f"NAV|{split}")
    failures: dict[str, int] = {}
    for r in rows:
        f = logged[r["episode_id"]]["failure"]
        if f:
            kind = f.split(":", 1)[0]
            failures[kind] = failures.get(kind, 0) + 1
    result = {"track": "N1-N5", "split": split, "total": len(todo), "completed": len(rows),
              "remaining": len(todo) - len(rows), "status": "complete" if len(rows) == len(todo) else "partial",
              "agent_failures": failures, "oracle_infeasible": int(cols["oracle_infeasible"].sum()),
              **summ.to_dict(), "beliefs": belief_update_summary(rows, logged, p, split)}
    parquet_io.atomic_write_json(out / "summary.json", _jsonable(result))
    title = f"N1-N5, {split} ({len(rows)} of {len(todo)} episodes completed)"
    text = metrics.format_table(result, title)
    if result["beliefs"].get("overall"):
        b = result["beliefs"]
        text += "\n" + metrics.format_table(b, f"Reported beliefs, {split} ({b['updates']} beliefs, "
                                                f"{b['invalid']} malformed and not scored)")
    parquet_io.atomic_write_text(out / "summary.md", text)
    return result


def belief_update_summary(rows: Sequence[Mapping[str, Any]], logged: Mapping[str, Mapping[str, Any]],
                          p: MetricParams, split: str) -> dict[str, Any]:
    """Calibration of the beliefs agents reported with their actions (paper B.5: on the full
    candidate belief before navigation and after each update), scored like the P track
    against the true state at the moment of each belief. Strata: ``update`` (``initial`` =
    the first action's belief, ``after_update``) and protocol."""
    ep, prob, true, n_cand, clusters, stage, proto = [], [], [], [], [], [], []
    invalid = 0
    for r in rows:
        rec = logged[r["episode_id"]]
        invalid += len(rec.get("belief_problems") or [])
        for b in rec.get("beliefs") or []:
            u = len(n_cand)
            for s, v in b["probs"].items():
                ep.append(u)
                prob.append(v)
                true.append(s == b["true_state"])
            n_cand.append(len(r["candidate_states"]))
            clusters.append(r["query_id"])
            stage.append("initial" if b["step"] == 0 else "after_update")
            proto.append(r["task_type"])
    out: dict[str, Any] = {"updates": len(n_cand), "invalid": invalid}
    if not n_cand:
        return out
    cols = metrics.belief_columns(np.asarray(ep), np.asarray(prob), np.asarray(true, dtype=bool),
                                  np.asarray(n_cand), p)
    cols["one"] = np.ones(len(n_cand))
    cols.update(metrics.ece_columns(cols, p))
    summ = metrics.summarize(cols, metrics.belief_metric_table(cols, p), clusters,
                             {"update": stage, "protocol": proto}, p, seed_key=f"BELIEF|{split}", with_ece=True)
    return {**out, **summ.to_dict()}


def _float_or(v: Any) -> Any:
    if isinstance(v, str) and v in ("inf", "Infinity"):
        return math.inf
    return v


def _jsonable(obj: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, non-finite floats to strings ('inf')."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return "inf" if obj > 0 else ("-inf" if obj < 0 else None)
    return obj


# ---------------------------------------------------------------------------------------
# EvalAI-style entry point
# ---------------------------------------------------------------------------------------


def evaluate(test_annotation_file: str, user_submission_file: str, phase_codename: str,
             **kwargs: Any) -> dict[str, Any]:
    """EvalAI's ``evaluate(test_annotation_file, user_submission_file, phase_codename)``.

    ``test_annotation_file`` is the private build folder; ``phase_codename`` is
    ``prediction-<split>`` (``user_submission_file``: a prediction file) or
    ``navigation-<split>`` (``user_submission_file``: an agent program, run as
    ``python FILE`` for ``.py`` files, else executed directly). Returns
    ``{"result": [{split: {metric: value}}], "submission_result": ...}`` with the
    per-stratum detail under ``submission_result``.
    """
    track, _, split = phase_codename.partition("-")
    if track not in ("prediction", "navigation") or split not in SPLITS:
        msg = describe("unknown phase codename", field="phase_codename",
                       expected="prediction-<split> or navigation-<split>", found=phase_codename)
        raise UsageError(msg)
    if track == "prediction":
        res = evaluate_predictions(test_annotation_file, split, user_submission_file,
                                   out_dir=kwargs.get("out_dir"))
    else:
        prog = str(Path(user_submission_file).resolve())
        cmd = [sys.executable, prog] if prog.endswith(".py") else [prog]
        out_dir = kwargs.get("out_dir") or tempfile.mkdtemp(prefix="evoworld-evalai-")
        res = evaluate_agent(test_annotation_file, split, cmd, out_dir=out_dir, root_seed=kwargs.get("root_seed"))
    flat = {k: v["value"] for k, v in res["overall"].items() if not k.startswith("_")}
    return {"result": [{split: flat}], "submission_result": _jsonable(res)}
