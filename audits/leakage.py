"""Leakage audits: can anything public tell an agent the answer or the hidden regime?

- ``future_timestamps``: a history row referenced by an episode lies after its query time.
- ``private_columns``: a public file holds a column that is not a public column of its schema.
- ``analysis_labels_train_only``: a training label (an ``analysis`` column) holds a value in
  a val or test file.
- ``private_values``: a private value (the episode's ``current_state`` outside
  ``candidate_states``, a world id, a slot id) occurs in public data.
- ``answer_correlation``: an adversary fits simple predictors on public structure (row index
  mod m, row position, id hex prefixes, file name, file size) for the hidden labels (world
  variant, mobility, transition class, the answer's position among the candidates); each
  must stay at chance (held-out gain vs a label-permutation null).
- ``ids_not_public_derivable``: no episode, query or pair-group id can be recomputed from
  public inputs under a public seed (ours or the reference code's).
- ``cross_split_duplicates``: a pair group, query or near-duplicate group in two splits.
- ``transition_groups_within_split`` (non-blocking): queries about the same hidden
  transition (the target's last event before the query) all in one split.
- ``cross_episode_futures`` (non-blocking): another episode of the split, joined to this
  one through shared history evidence ids, holds a sighting of its target after its query
  time (what an offline P-track predictor can read; agents in the loop cannot).
- ``paired_variants_consistent``: every pair group is the three worlds with identical public
  fields other than ``episode_id`` and ``history_evidence_ids``.
- ``physics_valid``, ``goals_reachable``: the answer is a physically valid placement with a
  reachable goal (reported separately from validity as the paper lists them under leakage).
- ``patrol_independent_of_hidden_state``: the patrol's views re-derived from public inputs
  only (:func:`evoworld_build.patrol.rederive_routes`) are exactly the views in the log.
- ``seed_in_public_files``: the root seed or its id secret in any public file.
- ``canary_in_every_file``: the release canary in every release file (releases only).
- ``public_file_schema``: every public Parquet file is stamped with its schema and version.
"""

from __future__ import annotations

import hashlib
import math
import re
from collections import defaultdict
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from evoworld_build import params as manifest_params
from evoworld_build import schemas, seeding

from . import seed_leak
from .inputs import VARIANTS, AuditInputs
from .results import Check, broadcast, episode_rows, row
from .validity import _needs_private, _world_groups, geodesic_table, true_slots

FAMILY = "leakage"
PAIR_FIELDS_EXEMPT = ("episode_id", "history_evidence_ids")
WORLD_ID = re.compile(r"\bw_[0-9a-f]{16}\b|\bstatic:hh_[0-9a-f]{16}\b")
HEX_ID = re.compile(r"^[a-z]+_([0-9a-f]+)$")
#: Hex characters of an opaque id (seeding.opaque_id's default length, which tasks.py uses).
ID_HEX = 16


def _p(key: str) -> Any:
    return manifest_params.value("release/release", key)


def _episodes_in_file(inp: AuditInputs) -> dict[str, list[str]]:
    cache = inp.__dict__.get("_episodes_in_file")
    if cache is None:
        cache = defaultdict(list)
        for f, e in zip(inp.public["_file"].to_pylist(), inp.public["episode_id"].to_pylist(), strict=True):
            cache[f].append(e)
        inp.__dict__["_episodes_in_file"] = cache
    return cache


# ---------------------------------------------------------------------------------------


def future_timestamps(inp: AuditInputs) -> list[dict[str, Any]]:
    j = inp.joined
    eh = inp.episode_history
    t = inp.history["t"].to_numpy(zero_copy_only=False)
    files = inp.history["_file"].to_pylist()
    qt = j.query_time.to_numpy()
    found = eh.rows >= 0
    late = found & (np.where(found, t[np.maximum(eh.rows, 0)] if len(t) else np.nan, np.nan) > qt[eh.episode])
    values = np.bincount(eh.episode[late], minlength=len(j)).astype(np.int64).tolist()
    first = dict(zip(*np.unique(eh.episode[np.flatnonzero(late)], return_index=True), strict=True))
    late_at = np.flatnonzero(late)
    details: list[str | None] = [None] * len(j)
    for i, k in first.items():
        m = late_at[k]
        e, h = eh.ids[m], eh.rows[m]
        details[i] = (f"{values[i]} history rows after the query time {qt[i]:.1f}: evidence {e} "
                      f"at t={t[h]:.1f} in {files[h]}")
    return episode_rows(FAMILY, "future_timestamps", inp.column("episode_id"), [v == 0 for v in values],
                        details=details, values=values, threshold=0)


def private_columns(inp: AuditInputs) -> list[dict[str, Any]]:
    summary, bad_files = [], {}
    for f in inp.files:
        if f.kind == "other" or f.path.suffix != ".parquet":
            continue
        schema = "observation" if f.kind == "history" else "episode_public"
        vis = schemas.visibility(schema)
        names = pq.read_schema(f.path).names
        # Analysis columns (training labels) may sit in public files; analysis_labels_train_only
        # checks that they hold values in the train split only.
        bad = [c for c in names if vis.get(c) not in ("public", "analysis")]
        if bad:
            why = ", ".join(f"{c} ({vis.get(c, 'not in schema ' + schema)})" for c in bad)
            bad_files[f.rel] = f"{f.rel} holds non-public columns: {why}"
        summary.append(row(FAMILY, "private_columns", not bad, value=len(bad), threshold=0,
                           detail=bad_files.get(f.rel) or f"{f.rel}: only public columns"))
    failures = {e: why for rel, why in bad_files.items() for e in _episodes_in_file(inp).get(rel, [])}
    if any(f.endswith(".parquet") and "history" in f for f in bad_files):
        # A leaking history file leaks into every episode that references it.
        hist_files = {rel for rel in bad_files if "history" in rel}
        eh = inp.episode_history
        hf = np.asarray(inp.history["_file"].to_pylist(), dtype=object)
        ref_file = np.where(eh.rows >= 0, hf[np.maximum(eh.rows, 0)] if len(hf) else None, None)
        hit = [m for m, f in enumerate(ref_file.tolist()) if f in hist_files]
        by_episode: dict[int, set[str]] = defaultdict(set)
        for m in hit:
            by_episode[int(eh.episode[m])].add(ref_file[m])
        eids = inp.column("episode_id")
        for i in sorted(by_episode):
            failures.setdefault(eids[i], bad_files[sorted(by_episode[i])[0]])
    return broadcast(FAMILY, "private_columns", inp.episode_ids, failures, summary)


def analysis_labels_train_only(inp: AuditInputs) -> list[dict[str, Any]]:
    """Training labels (``analysis`` columns of episode files) hold values in train files only:
    a val or test label is a true state the agent's robot never observed (a test label is the
    answer itself)."""
    vis = schemas.visibility("episode_public")
    summary, failures = [], {}
    for f in inp.files:
        if f.kind != "episodes" or f.path.suffix != ".parquet":
            continue
        t = inp.raw_table(f)
        cols = [c for c in t.column_names if vis.get(c) == "analysis"]
        filled = {c: t.num_rows - t.column(c).null_count for c in cols}
        bad = {c: n for c, n in filled.items() if n and f.split != "train"}
        detail = (f"{f.rel} ({f.split}): labels in {', '.join(f'{c} ({n} rows)' for c, n in sorted(bad.items()))}"
                  if bad else f"{f.rel} ({f.split}): " + ("labels allowed (train)" if f.split == "train"
                                                          else "no labels"))
        summary.append(row(FAMILY, "analysis_labels_train_only", not bad, value=sum(bad.values()), threshold=0,
                           detail=detail))
        if bad:
            ids = t.column("episode_id").to_pylist()
            mask = np.zeros(t.num_rows, dtype=bool)
            for c in bad:
                mask |= t.column(c).is_valid().to_numpy(zero_copy_only=False)
            for i in np.flatnonzero(mask):
                failures[ids[i]] = f"{f.rel}: a {f.split} episode carries a training label"
    return broadcast(FAMILY, "analysis_labels_train_only", inp.episode_ids, failures, summary)


def _private_tokens(inp: AuditInputs) -> set[str]:
    """World ids, slot ids and resident ids: values no public file may hold.

    Residents appear in public activity rows only under their public tokens (``rs_...``); the
    private resident id (``res_...``, the world events' actor) would link them to the truth.
    """
    tokens = set()
    for sd in inp.scenes.values():
        tokens.update(sd.world_ids.values())
        tokens.update(sd.index.slots.slot_id.tolist())
        tokens.update(str(r["resident_id"]) for r in sd.profile.get("residents", ()))
    if inp.private.num_rows:
        tokens.update(inp.private["world_id"].to_pylist())
    return {t for t in tokens if t}


def _strings(value: Any) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, list | tuple | np.ndarray):
        return [s for v in value for s in _strings(v)]
    return []


def _flat_strings(col: pa.ChunkedArray) -> pa.Array | None:
    """Every string a column holds (list columns flattened, nulls dropped), or None when
    its values are not plain strings and the generic Python scan must read it."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    while pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        arr = arr.flatten()
    if pa.types.is_string(arr.type) or pa.types.is_large_string(arr.type):
        return arr.drop_null()
    if pa.types.is_floating(arr.type) or pa.types.is_integer(arr.type) or pa.types.is_boolean(arr.type):
        return pa.array([], pa.string())
    return None


def _private_hits(name: str, col: pa.ChunkedArray, tokens: set[str], token_array: pa.Array) -> set[tuple[str, str]]:
    """(column, value) of every string in ``col`` that is a private token or holds a world id.

    Vectorised: exact tokens with ``is_in``; world ids with an RE2 prefilter (its ASCII
    ``\\b`` matches wherever Python's Unicode ``\\b`` does, and more) confirmed by WORLD_ID.
    """
    flat = _flat_strings(col)
    if flat is None:
        return {(name, s) for v in col.to_pylist() for s in _strings(v) if s in tokens or WORLD_ID.search(s)}
    if len(flat) == 0:
        return set()
    hits = set()
    exact = pc.is_in(flat, value_set=token_array) if len(token_array) else None
    if exact is not None and pc.any(exact).as_py():
        hits.update((name, s) for s in pc.filter(flat, exact).to_pylist())
    # Every WORLD_ID match holds one of these literals: a literal scan first, the regex on the rest.
    lit = pc.or_(pc.match_substring(flat, "w_"), pc.match_substring(flat, "static:hh_"))
    if not pc.any(lit).as_py():
        return hits
    flat = pc.filter(flat, lit)
    maybe = pc.match_substring_regex(flat, WORLD_ID.pattern)
    if pc.any(maybe).as_py():
        hits.update((name, s) for s in pc.filter(flat, maybe).to_pylist() if WORLD_ID.search(s))
    return hits


def _answer_in_public(j, eh, pub_cols: list[str]) -> dict[int, list[str]]:
    """Row -> public columns whose value holds the row's own answer (``current_state``):
    as one of its strings, or inside a text value. Vectorised per column."""
    cur = j["current_state"].tolist()
    is_str = np.array([isinstance(c, str) for c in cur], dtype=bool)
    cur_arr = np.asarray(cur, dtype=object)
    n = len(cur)
    exact: dict[str, np.ndarray] = {}
    inside: dict[str, np.ndarray] = {}
    for c in pub_cols:
        if c not in j.columns:
            continue
        values = j[c].tolist()
        if c == "history_evidence_ids":
            # The flattened references are this column (the public table's, row for row).
            ids = eh.ids
            if len(ids):
                m = np.array([isinstance(x, str) for x in ids.tolist()], dtype=bool) & (ids == cur_arr[eh.episode])
                exact[c] = np.bincount(eh.episode[m], minlength=n) > 0
            else:
                exact[c] = np.zeros(n, dtype=bool)
        elif all(v is None or isinstance(v, str | float | int) for v in values):
            if not any(isinstance(v, str) for v in values):  # numbers: hold no strings
                exact[c] = inside[c] = np.zeros(n, dtype=bool)
                continue
            exact[c] = (np.asarray(values, dtype=object) == cur_arr) & is_str
        else:
            exact[c] = np.array([isinstance(s, str) and s in _strings(v) for v, s in zip(values, cur, strict=True)],
                                dtype=bool)
        inside[c] = np.array([isinstance(v, str) and isinstance(s, str) and s in v
                              for v, s in zip(values, cur, strict=True)], dtype=bool)
    out: dict[int, list[str]] = {}
    any_hit = np.zeros(n, dtype=bool)
    for c in exact:
        any_hit |= exact[c] | (inside[c] & (c != "current_state"))
    for i in np.flatnonzero(any_hit & is_str):
        where = [c for c in exact if exact[c][i]]
        where += [c for c in exact if inside[c][i] and c != "current_state" and c not in where]
        if where:
            out[int(i)] = where
    return out


def private_values(inp: AuditInputs) -> list[dict[str, Any]]:
    j = inp.joined
    tokens = _private_tokens(inp)
    token_array = pa.array(sorted(tokens), pa.string())
    summary, failures = [], {}
    # 1) Private ids anywhere in public data (exact values, and world ids inside any text).
    for f in inp.files:
        if f.path.suffix == ".parquet":
            t = inp.raw_table(f) if f.kind != "other" else pq.read_table(f.path)
            hits = set()
            for name in t.column_names:
                col = t.column(name)
                if pa.types.is_string(col.type) or pa.types.is_list(col.type):
                    hits |= _private_hits(name, col, tokens, token_array)
        else:
            text = f.path.read_bytes().decode("utf-8", "replace")
            hits = {("text", m) for m in WORLD_ID.findall(text)} | {("text", s) for s in tokens if s in text}
        summary.append(row(FAMILY, "private_values", not hits, value=len(hits), threshold=0,
                           detail=(f"{f.rel}: private ids in public data, e.g. {sorted(hits)[:2]}" if hits
                                   else f"{f.rel}: no private ids")))
        if hits:
            for e in _episodes_in_file(inp).get(f.rel, []):
                failures.setdefault(e, f"{f.rel} holds private ids, e.g. {sorted(hits)[0]}")
    # 2) The episode's own answer outside candidate_states.
    if "current_state" in j.columns:
        pub_cols = [c for c in schemas.columns_with("episode_public", "public") if c != "candidate_states"]
        eids, files = inp.column("episode_id"), inp.column("_file")
        for i, where in _answer_in_public(j, inp.episode_history, pub_cols).items():
            failures.setdefault(eids[i], f"the answer {j.current_state.iat[i]} appears in public column(s) "
                                         f"{where} of {files[i]}")
    return broadcast(FAMILY, "private_values", inp.column("episode_id"), failures, summary)


def _codes(v: np.ndarray) -> tuple[np.ndarray, int]:
    """Codes of ``v``'s values as strings, in sorted string order, and how many there are."""
    # A hash factorisation, then its uniques sorted: np.unique's codes, about twice as fast
    # on a release's 10^6 rows.
    codes, uniques = pd.factorize(np.asarray(v).astype(str).reshape(-1), sort=True)
    return codes.astype(np.int64), len(uniques)


def _gain_from_codes(xi: np.ndarray, nx: int, yi: np.ndarray, ny: int, fold: np.ndarray | list) -> float:
    """:func:`_heldout_gain` on precomputed codes (labels ``yi`` in sorted label order).

    ``fold`` is the 0/1 fold array or its :func:`_fold_split` (index arrays computed once).
    """
    gains = []
    for tr, te in (_fold_split(fold) if isinstance(fold, np.ndarray) else fold):
        counts = np.bincount(xi[tr] * ny + yi[tr], minlength=nx * ny).reshape(nx, ny)
        major = int(np.bincount(yi[tr], minlength=ny).argmax())
        best = np.where(counts.sum(axis=1) > 0, counts.argmax(axis=1), major)
        gains.append(float(np.mean(best[xi[te]] == yi[te]) - np.mean(yi[te] == major)))
    return float(np.mean(gains)) if gains else 0.0


def _permutation_folds(ys: np.ndarray, ny: int, split: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple]:
    """Per fold of ``split``: what :func:`_gains_of_permutations` reuses for every feature of
    one label (train and test labels of each of the P permutations ``ys``, their majority
    label)."""
    n_p = len(ys)
    off = np.arange(n_p, dtype=np.int64)[:, None]
    out = []
    for tr, te in split:
        ytr, yte = ys[:, tr], ys[:, te]
        major = np.bincount((off * ny + ytr).ravel(), minlength=n_p * ny).reshape(n_p, ny).argmax(axis=1)
        base = np.count_nonzero(yte == major[:, None], axis=1)
        out.append((tr, te, ytr, yte, major, base))
    return out


def _gains_of_permutations(xi: np.ndarray, nx: int, n_p: int, ny: int, folds: list[tuple]) -> list[float]:
    """``[_gain_from_codes(xi, nx, y, ny, split) for y in ys]`` for the P permuted label codes
    ``ys`` of the chance null (``folds = _permutation_folds(ys, ny, split)``), with one count
    table for all P.

    Each step is the one :func:`_gain_from_codes` takes, per permutation (first maxima, the
    same means), so the gains are the same floats.
    """
    off = np.arange(n_p, dtype=np.int64)[:, None]
    per_fold = []
    for tr, te, ytr, yte, major, base in folds:
        counts = np.bincount(((off * nx + xi[tr][None, :]) * ny + ytr).ravel(),
                             minlength=n_p * nx * ny).reshape(n_p, nx, ny)
        best = np.where(counts.sum(axis=2) > 0, counts.argmax(axis=2), major[:, None])
        hit = np.count_nonzero(best[:, xi[te]] == yte, axis=1)
        # np.mean of a bool array is its exact count over its length, in float64.
        n_te = np.float64(len(te))
        per_fold.append([float(np.float64(h) / n_te - np.float64(b) / n_te) for h, b in zip(hit, base, strict=True)])
    if not per_fold:
        return [0.0] * n_p
    return [float(np.mean([g[p] for g in per_fold])) for p in range(n_p)]


def _fold_split(fold: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train rows, test rows) of each fold 0, 1 that has both."""
    out = []
    for f in (0, 1):
        tr, te = np.flatnonzero(fold != f), np.flatnonzero(fold == f)
        if len(tr) and len(te):
            out.append((tr, te))
    return out


def _heldout_gain(x: np.ndarray, y: np.ndarray, fold: np.ndarray) -> float:
    """Held-out accuracy of 'majority label per feature value' minus the majority-class rate.

    Two folds (``fold`` is 0/1); each fold is predicted from the other, gains averaged.
    Vectorised with a (feature value x label) count table, so a release-size audit stays
    linear in the number of episodes. Ties go to the first label in sorted order.
    """
    xi, nx = _codes(x)
    yi, ny = _codes(y)
    return _gain_from_codes(xi, nx, yi, ny, fold)


def _hex_parts(values: list) -> tuple[list[str], list[str], list[str]]:
    hexes = []
    for v in values:
        m = HEX_ID.match(v) if isinstance(v, str) else None
        hexes.append(m.group(1) if m else "")
    return [h[:1] for h in hexes], [h[:2] for h in hexes], [h[-1:] for h in hexes]


def _features(inp: AuditInputs, j) -> dict[str, np.ndarray]:
    rows = j["_row"].to_numpy()
    sizes = {f.rel: f.path.stat().st_size for f in inp.files}
    n_in = j.groupby("_file")["_row"].transform("count").to_numpy()
    feats = {f"row_mod_{m}": rows % m for m in _p("row_moduli")}
    feats["row_position_decile"] = np.floor(10 * rows / np.maximum(n_in, 1)).astype(int)
    for col in ("episode_id", "query_id", "pair_group_id"):
        h1, h2, last = _hex_parts(j[col].tolist())
        feats[f"{col}_hex1"] = np.array(h1, dtype=object)
        feats[f"{col}_hex2"] = np.array(h2, dtype=object)
        feats[f"{col}_last_hex"] = np.array(last, dtype=object)
    feats["file_name"] = j["_file"].to_numpy(dtype=object)
    feats["file_size"] = np.array([sizes.get(f, -1) for f in j["_file"]], dtype=object)
    return feats


def _targets(j) -> dict[str, np.ndarray]:
    out = {}
    for c in ("world_variant", "mobility", "transition_class"):
        if c in j.columns and j[c].notna().any():
            out[c] = j[c].fillna("none").to_numpy(dtype=object)
    if "current_state" in j.columns:
        pos = []
        for c, s in zip(j.candidate_states.tolist(), j.current_state.tolist(), strict=True):
            cands = list(c) if c is not None else None
            pos.append(cands.index(s) if cands is not None and s in cands else -1)
        out["answer_position"] = np.array(pos, dtype=object)
    return out


def _null_permutations(y: np.ndarray, query: np.ndarray, n_queries: int, n_perm: int,
                       g: np.random.Generator) -> list[np.ndarray]:
    """Row permutations that give the chance distribution of a held-out gain.

    A label the members of a query share (mobility: the target's regime) is permuted query
    by query, so the null keeps its clustering: row-level permutations would break it and
    understate the fold noise a small build shows (a clean one-query-per-day build reached
    a gain of 0.10 by chance). Other labels are permuted row by row.
    """
    first = np.full(n_queries, -1, dtype=np.int64)
    first[query[::-1]] = np.arange(len(y))[::-1]  # first row of each query
    shared = bool(np.all(y == y[first[query]]))
    if not shared:
        return [g.permutation(len(y)) for _ in range(n_perm)]
    # Row r takes the label of the first row of the query its query is mapped to.
    return [first[g.permutation(n_queries)][query] for _ in range(n_perm)]


def _null_sample(q_index: np.ndarray, n_queries: int, max_queries: int,
                 g: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """Rows of at most ``max_queries`` whole queries (all rows when there are no more), their
    query codes renumbered 0..k-1, and k. Drawn from ``g`` only when a subsample is needed,
    so a build below the cap draws exactly what it drew before."""
    if n_queries <= max_queries:
        return np.arange(len(q_index)), q_index, n_queries
    keep = np.zeros(n_queries, dtype=bool)
    keep[g.choice(n_queries, max_queries, replace=False)] = True
    rows = np.flatnonzero(keep[q_index])
    renum = np.cumsum(keep) - 1
    return rows, renum[q_index[rows]], max_queries


def answer_correlation(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "answer_correlation")) is not None:
        return r
    j = inp.joined
    feats, targets = _features(inp, j), _targets(j)
    g = seeding.rng(0, "audit", "adversarial-folds")  # public stream: folds need no secret
    # Folds by query: the members of a query (variants, protocols) share ids and answers,
    # so a fold split inside a query would let a predictor memorise, not generalise.
    queries = np.unique(j.query_id.to_numpy(dtype=object))
    q_fold = dict(zip(queries, g.integers(0, 2, len(queries)), strict=True))
    fold = np.array([q_fold[q] for q in j.query_id], dtype=np.int64)
    n_perm, min_gain, margin = int(_p("adversarial_permutations")), float(_p("adversarial_min_gain")), float(
        _p("adversarial_margin"))
    feat_codes = {name: _codes(x) for name, x in feats.items()}
    # Held-out accuracy of query-level features moves by ~1/sqrt(queries) by chance, and
    # dozens of (feature, label) pairs are tried: a small build needs a wider bound.
    small_sample = float(_p("adversarial_gain_z")) / np.sqrt(max(len(queries), 1))
    split = _fold_split(fold)
    summary, leaks = [], []
    q_codes, q_index = np.unique(j.query_id.to_numpy(dtype=object), return_inverse=True)
    # The chance null is estimated on at most ``adversarial_null_max_queries`` queries: a
    # chance gain shrinks with the sample, so a subsample's null bounds the whole release's
    # from above (a conservative threshold), and a paper-size release's audit does not run
    # its permutations over every one of a million rows.
    sub, sub_q, n_sub_q = _null_sample(q_index, len(q_codes), int(_p("adversarial_null_max_queries")), g)
    sub_split = _fold_split(fold[sub])
    for tname, y in sorted(targets.items()):
        perms = _null_permutations(y[sub], sub_q, n_sub_q, n_perm, g)
        # y[p] has y's label set, so its codes are yi[p]: code the labels once.
        yi, ny = _codes(y)
        yi_sub = yi[sub]
        ys = np.stack([yi_sub[p] for p in perms]) if perms else np.zeros((0, len(yi_sub)), dtype=np.int64)
        null_folds = _permutation_folds(ys, ny, sub_split)
        for fname in sorted(feats):
            if fname in ("file_name", "file_size") and tname != "world_variant":
                # One file per (split, protocol): a file's answers may legitimately differ in
                # distribution (days, protocols); the hidden regime must not.
                continue
            xi, nx = feat_codes[fname]
            gain = _gain_from_codes(xi, nx, yi, ny, split)
            null = max(_gains_of_permutations(xi[sub], nx, len(ys), ny, null_folds))
            thr = max(min_gain, null + margin, small_sample)
            ok = gain <= thr
            summary.append(row(FAMILY, "answer_correlation", ok, value=gain, threshold=thr,
                               detail=f"predict {tname} from {fname}: held-out gain {gain:.3f} "
                                      f"(chance up to {null:.3f})"))
            if not ok:
                leaks.append(f"{fname} predicts {tname} (held-out gain {gain:.2f} > {thr:.2f})")
    failures = {e: "; ".join(leaks[:3]) for e in j.episode_id} if leaks else {}
    return broadcast(FAMILY, "answer_correlation", inp.column("episode_id"), failures, summary)


def _payload(*parts: Any) -> bytes:
    """The message :func:`seeding.opaque_id` hashes for ``parts`` (checked against it below)."""
    return "\x1f".join(f"{type(p).__name__}:{p}" for p in parts).encode()


def _keyed_hex(secret: bytes) -> Any:
    """``payload -> HMAC-SHA256(secret, payload).hexdigest()``, with the key pads hashed once
    (RFC 2104), for the ~10^6 ids the derivability search recomputes."""
    key = hashlib.sha256(secret).digest() if len(secret) > 64 else secret
    key = key.ljust(64, b"\0")
    inner = hashlib.sha256(bytes(b ^ 0x36 for b in key))
    outer = hashlib.sha256(bytes(b ^ 0x5C for b in key))

    def hexdigest(payload: bytes) -> str:
        i = inner.copy()
        i.update(payload)
        o = outer.copy()
        o.update(i.digest())
        return o.hexdigest()

    hexdigest.inner, hexdigest.outer = inner, outer  # the pads, for the inlined loop
    return hexdigest


class _GroupIds:
    """The ids tasks.py would give query ``i`` of one (scene, household) under one secret,
    built as :func:`seeding.opaque_id` builds them (checked against it by :meth:`verified`)."""

    def __init__(self, keyed: Any, secret: bytes, scene: str, hh: str, fams: list[str]) -> None:
        self.keyed, self.secret, self.scene, self.hh, self.fams = keyed, secret, scene, hh, fams
        self.pre = {kind: _payload(scene, hh, kind) + b"\x1f" for kind in ("query", "group", "episode")}
        self.suf_g = [b"\x1f" + _payload(fam) for fam in fams]
        self.suf_e = [[b"\x1f" + _payload(fam, v) for v in VARIANTS] for fam in fams]

    def query(self, i: int) -> str:
        return "q_" + self.keyed(self.pre["query"] + _payload(i))[:ID_HEX]

    def group(self, i: int, f: int) -> str:
        return "pg_" + self.keyed(self.pre["group"] + _payload(i) + self.suf_g[f])[:ID_HEX]

    def episode(self, i: int, f: int, v: int) -> str:
        return "ep_" + self.keyed(self.pre["episode"] + _payload(i) + self.suf_e[f][v])[:ID_HEX]

    def verified(self, indices: tuple[int, ...]) -> bool:
        """The fast ids equal seeding.opaque_id's at these query indices (else use that)."""
        s, sc, hh = self.secret, self.scene, self.hh
        return all(
            self.query(i) == seeding.opaque_id(s, sc, hh, "query", i, prefix="q_")
            and all(self.group(i, f) == seeding.opaque_id(s, sc, hh, "group", i, fam, prefix="pg_")
                    and all(self.episode(i, f, k) == seeding.opaque_id(s, sc, hh, "episode", i, fam, v, prefix="ep_")
                            for k, v in enumerate(VARIANTS))
                    for f, fam in enumerate(self.fams))
            for i in indices)


class _SlowGroupIds(_GroupIds):
    """The same ids straight from :func:`seeding.opaque_id` (if the fast path ever disagrees)."""

    def query(self, i: int) -> str:
        return seeding.opaque_id(self.secret, self.scene, self.hh, "query", i, prefix="q_")

    def group(self, i: int, f: int) -> str:
        return seeding.opaque_id(self.secret, self.scene, self.hh, "group", i, self.fams[f], prefix="pg_")

    def episode(self, i: int, f: int, v: int) -> str:
        return seeding.opaque_id(self.secret, self.scene, self.hh, "episode", i, self.fams[f], VARIANTS[v],
                                 prefix="ep_")


def _digest_keys(ids: set[str], prefix: str) -> dict[bytes, str]:
    """First ID_HEX / 2 digest bytes -> id, for the ids that have the form an opaque id with
    ``prefix`` has (no other id can equal a recomputed one)."""
    pat = re.compile(rf"^{re.escape(prefix)}([0-9a-f]{{{ID_HEX}}})$")
    out = {}
    for x in ids:
        m = pat.match(x) if isinstance(x, str) else None
        if m:
            out[bytes.fromhex(m.group(1))] = x
    return out


def _derivable_hits(ids: _GroupIds, n_idx: int, q: set[str], pg: set[str], ep: set[str]) -> Any:
    """Yield ``(i, kind, family index, variant index, id)`` for every recomputed id (query
    indices 0..n_idx-1; per index the query id, then per family the pair group id and its
    three episode ids, the order the check tests them) that is in the public id sets.

    The fast path inlines the HMAC and compares raw digest prefixes with the ids' (about
    10^6 ids per full-size scene); _SlowGroupIds recomputes each id with seeding.opaque_id.
    """
    n_f, n_v = len(ids.fams), len(VARIANTS)
    if type(ids) is not _GroupIds:
        for i in range(n_idx):
            if (x := ids.query(i)) in q:
                yield i, "query", -1, -1, x
            for f in range(n_f):
                if (x := ids.group(i, f)) in pg:
                    yield i, "group", f, -1, x
                for k in range(n_v):
                    if (x := ids.episode(i, f, k)) in ep:
                        yield i, "episode", f, k, x
        return
    n_b = ID_HEX // 2
    kq, kg, ke = _digest_keys(q, "q_"), _digest_keys(pg, "pg_"), _digest_keys(ep, "ep_")
    icopy, ocopy = ids.keyed.inner.copy, ids.keyed.outer.copy
    # Per query index, the ids in the order the check tests them: (what, family, variant,
    # message prefix, message suffix, the public digests of that kind).
    tails = [("query", -1, -1, ids.pre["query"], b"", kq)]
    for f in range(n_f):
        tails.append(("group", f, -1, ids.pre["group"], ids.suf_g[f], kg))
        tails.extend(("episode", f, k, ids.pre["episode"], se, ke) for k, se in enumerate(ids.suf_e[f]))
    for i in range(n_idx):
        ib = _payload(i)
        for kind, f, k, pre, suf, keys in tails:
            h = icopy()
            h.update(pre + ib + suf)
            o = ocopy()
            o.update(h.digest())
            if (d := o.digest()[:n_b]) in keys:
                yield i, kind, f, k, keys[d]


def ids_not_public_derivable(inp: AuditInputs) -> list[dict[str, Any]]:
    """Recompute ids as tasks.py builds them, under every public seed; none may match."""
    j = inp.joined
    ep, q, pg = set(j.episode_id), set(j.query_id), set(j.pair_group_id)
    fams = sorted(set(j.task_type))
    n_idx = max(int(_p("id_index_search")), int(_p("id_index_factor")) * len(q))
    summary, failures = [], {}
    groups = []
    for key, grp in j.groupby(["scene_id", "household_id"]):
        by_q, by_g = defaultdict(list), defaultdict(list)
        for e, qq, gg in zip(grp.episode_id.tolist(), grp.query_id.tolist(), grp.pair_group_id.tolist(), strict=True):
            by_q[qq].append(e)
            by_g[gg].append(e)
        groups.append((key, by_q, by_g))
    for seed in _p("public_seeds"):
        secret = seeding.id_secret(int(seed))
        keyed = _keyed_hex(secret)
        hits = 0
        for (scene, hh), by_q, by_g in groups:
            ids = _GroupIds(keyed, secret, scene, hh, fams)
            if not ids.verified((0, n_idx - 1)):
                ids = _SlowGroupIds(keyed, secret, scene, hh, fams)
            for i, kind, f, k, x in _derivable_hits(ids, n_idx, q, pg, ep):
                hits += 1
                if kind == "query":
                    failures.update({e: f"query_id {x} is recomputable from the public seed {seed}"
                                     for e in by_q.get(x, [])})
                elif kind == "group":
                    failures.update({e: f"pair_group_id {x} is recomputable from the public seed {seed}"
                                     for e in by_g.get(x, [])})
                else:
                    failures[x] = (f"episode_id is recomputable from the public seed {seed} "
                                   f"(query {i}, {fams[f]}, {VARIANTS[k]} world)")
        summary.append(row(FAMILY, "ids_not_public_derivable", hits == 0, value=hits, threshold=0,
                           detail=f"public seed {seed}: {hits} ids recomputed from public inputs "
                                  f"(query indices 0..{n_idx - 1})"))
    return broadcast(FAMILY, "ids_not_public_derivable", inp.column("episode_id"), failures, summary)


def cross_split_duplicates(inp: AuditInputs) -> list[dict[str, Any]]:
    j = inp.joined
    near = (j.scene_id + "|" + j.object_id + "|" + (j.query_time // 3600).astype(int).astype(str))
    keys = {"pair_group_id": j.pair_group_id, "query_id": j.query_id, "near_duplicate(object, hour)": near}
    summary, failures = [], {}
    eids = inp.column("episode_id")
    for name, col in keys.items():
        splits = j.groupby(col)["split"].nunique()
        multi = splits[splits > 1].index
        summary.append(row(FAMILY, "cross_split_duplicates", len(multi) == 0, value=len(multi), threshold=0,
                           detail=f"{len(multi)} {name} groups in more than one split"
                                  + (f", e.g. {multi[0]}" if len(multi) else "")))
        rows = np.flatnonzero(col.isin(multi).to_numpy())
        if not len(rows):
            continue
        sub = j.iloc[rows]
        split_sets = {k: sorted(set(g)) for k, g in sub.groupby(col.iloc[rows].to_numpy(), sort=False)["split"]}
        values = col.iloc[rows].tolist()
        for i, v in zip(rows, values, strict=True):
            failures.setdefault(eids[i], f"{name} {v} appears in splits {split_sets[v]}")
    return broadcast(FAMILY, "cross_split_duplicates", inp.column("episode_id"), failures, summary)


def _last_event_rows(obj: np.ndarray, t: np.ndarray, q_obj: list, q_t: np.ndarray) -> np.ndarray:
    """(m,) largest event row (file order) of object ``q_obj[k]`` with ``t <= q_t[k]``; -1 if none.

    Equal to ``np.flatnonzero((obj == q_obj[k]) & (t <= q_t[k]))[-1]``, for all k at once: per
    object, events sorted by time with a running maximum of their row.
    """
    out = np.full(len(q_obj), -1, dtype=np.int64)
    q_obj = np.asarray(q_obj, dtype=object)
    by_obj: dict[Any, list[int]] = defaultdict(list)
    for k, o in enumerate(obj.tolist()):
        by_obj[o].append(k)
    for o, ev_rows in by_obj.items():
        q = np.flatnonzero(q_obj == o)
        if not len(q):
            continue
        ev_rows = np.asarray(ev_rows, dtype=np.int64)
        order = np.argsort(t[ev_rows], kind="stable")
        ts, running = t[ev_rows][order], np.maximum.accumulate(ev_rows[order])
        k = np.searchsorted(ts, q_t[q], side="right")  # events with t <= the query time
        has = (k > 0) & ~np.isnan(q_t[q])  # a NaN time precedes no event (t <= NaN is false)
        out[q[has]] = running[k[has] - 1]
    return out


def transition_groups_within_split(inp: AuditInputs) -> list[dict[str, Any]]:
    """Queries about the same hidden transition (target's last event before the query)."""
    if (r := _needs_private(inp, "transition_groups_within_split")) is not None:
        return r
    j = inp.joined
    keys = np.full(len(j), "", dtype=object)
    qt = j.query_time.to_numpy(dtype=np.float64)
    objs = inp.column("object_id")
    for scene, variant, rows in _world_groups(inp):
        sd = inp.scenes.get(scene)
        if sd is None:
            continue
        ev = sd.events[variant]
        if ev.num_rows == 0:
            continue
        obj = np.asarray(ev["object_id"].to_pylist(), dtype=object)
        t = ev["t"].to_numpy(zero_copy_only=False)
        idx = ev["event_index"].to_numpy(zero_copy_only=False)
        last = _last_event_rows(obj, t, [objs[i] for i in rows], qt[rows])
        for i, m in zip(rows, last, strict=True):
            if m >= 0:
                keys[i] = f"{scene}|{variant}|{int(idx[m])}"
    ser = j.assign(_tk=keys)
    ser = ser[ser._tk != ""]
    n_split = ser.groupby("_tk")["split"].nunique()
    multi = set(n_split[n_split > 1].index)
    bad = ser[ser._tk.isin(multi)]
    split_sets = {k: sorted(set(g)) for k, g in bad.groupby("_tk", sort=False)["split"]}
    failures = {e: f"transition {k} is asked about in splits {split_sets[k]}"
                for e, k in zip(bad.episode_id.tolist(), bad._tk.tolist(), strict=True)}
    summary = [row(FAMILY, "transition_groups_within_split", not multi, value=len(multi), threshold=0,
                   detail=f"{len(multi)} hidden transitions queried from more than one split")]
    return broadcast(FAMILY, "transition_groups_within_split", inp.column("episode_id"), failures, summary)


def _linked_components(eh: Any, n_episodes: int) -> np.ndarray:
    """(n_episodes,) component of each episode: episodes whose histories share an evidence id,
    directly or through others (the pieces of one world's patrol log an adversary can join)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    ok = eh.rows >= 0
    n_rows = int(eh.rows.max()) + 1 if ok.any() else 0
    ep, hr = eh.episode[ok], eh.rows[ok] + n_episodes  # one node per episode, then per history row
    size = n_episodes + n_rows
    graph = coo_matrix((np.ones(len(ep), dtype=np.int8), (ep, hr)), shape=(size, size))
    return connected_components(graph, directed=False)[1][:n_episodes]


def cross_episode_futures(inp: AuditInputs) -> list[dict[str, Any]]:
    """Offline files: another episode of the split, linked to this one through shared history
    evidence, holds a positive sighting of this episode's target after its query time.

    Each episode's own history is past-only (``future_timestamps``), but a later episode of
    the same world and target carries the sightings in between; its evidence ids overlap this
    episode's, so the two can be joined from public files alone. An agent in the loop sees
    one episode at a time and is not affected; a P-track predictor reading the whole split
    is. Non-blocking: offline files of many queries per world always carry this (the remedy
    is scoring predictions through a one-episode-at-a-time protocol). With private answers
    the summary gives what the join buys: Top-1 of "the next linked sighting, else the last
    own sighting" against Last Seen.
    """
    j = inp.joined
    n = len(j)
    eh = inp.episode_history
    hist = inp.history
    h_t = hist["t"].to_numpy(zero_copy_only=False).astype(np.float64)
    h_obj = np.asarray(hist["object_id"].to_pylist(), dtype=object)
    h_state = np.asarray(hist["state_id"].to_pylist(), dtype=object)
    h_seen = np.asarray([o == "seen" for o in hist["outcome"].to_pylist()], dtype=bool)
    comp = _linked_components(eh, n)
    qt = j.query_time.to_numpy(dtype=np.float64)
    obj = np.asarray(inp.column("object_id"), dtype=object)
    split = np.asarray(inp.column("split"), dtype=object)
    ok = eh.rows >= 0
    ref_ep, ref_row = eh.episode[ok], eh.rows[ok]
    keep = h_seen[ref_row] & (h_obj[ref_row] == obj[ref_ep])  # positive sightings of the target
    pool: dict[tuple, set[int]] = defaultdict(set)  # (component, split, object) -> history rows
    for e, r in zip(ref_ep[keep].tolist(), ref_row[keep].tolist(), strict=True):
        pool[(int(comp[e]), split[e], obj[e])].add(r)
    sorted_pool = {k: np.array(sorted(v, key=lambda r: (h_t[r], r)), dtype=np.int64) for k, v in pool.items()}
    own_last: dict[int, int] = {}
    for e, r in zip(ref_ep[keep].tolist(), ref_row[keep].tolist(), strict=True):
        if h_t[r] <= qt[e] and (e not in own_last or h_t[r] >= h_t[own_last[e]]):
            own_last[e] = r
    failures: dict[str, str] = {}
    hint: dict[int, int] = {}
    eids = inp.column("episode_id")
    for i in range(n):
        rows = sorted_pool.get((int(comp[i]), split[i], obj[i]))
        if rows is None:
            continue
        k = int(np.searchsorted(h_t[rows], qt[i], side="right"))
        if k < len(rows):
            r = int(rows[k])
            hint[i] = r
            failures[eids[i]] = (f"a linked episode's history sees the target at {h_state[r]} at t={h_t[r]:.1f}, "
                                 f"{h_t[r] - qt[i]:.0f} s after this query")
    detail = f"{len(failures)} of {n} episodes have a linked later sighting of their target"
    if "current_state" in j and "world_variant" in j:
        last_seen = {i: h_state[r] for i, r in own_last.items()}
        joined = {**last_seen, **{i: h_state[r] for i, r in hint.items()}}
        detail += "; Top-1 of the join vs Last Seen: " + _top1_by_world(j, joined, last_seen)
    summary = [row(FAMILY, "cross_episode_futures", not failures, value=len(failures), threshold=0, detail=detail)]
    return broadcast(FAMILY, "cross_episode_futures", eids, failures, summary)


def _top1_by_world(j: Any, guess: Mapping[int, str], base: Mapping[int, str]) -> str:
    """'static a vs b, ...': Top-1 of two guesses (episode row -> state) against the private answers."""
    truth, world = j["current_state"].tolist(), j["world_variant"].tolist()
    parts = []
    for v in VARIANTS:
        rows = [i for i in range(len(j)) if world[i] == v and isinstance(truth[i], str)]
        if rows:
            a = np.mean([guess.get(i) == truth[i] for i in rows])
            b = np.mean([base.get(i) == truth[i] for i in rows])
            parts.append(f"{v} {a:.3f} vs {b:.3f}")
    return ", ".join(parts) or "no answers"


def _canon(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [_canon(x) for x in v.tolist()]
    if isinstance(v, list | tuple):
        return [_canon(x) for x in v]
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def _array_keys(values: list) -> list | None:
    """Keys equal exactly where ``repr(_canon(v))`` is equal, for a column whose values are all
    None or all None / 1-D float arrays or all None / 1-D arrays of strings (what pandas gives
    for an Arrow list column); None for any other column.

    Float arrays key by their float64 bits with every NaN made one NaN (``repr`` tells every
    float apart, -0.0 from 0.0 included, and NaN canonicalises to None); string arrays by the
    tuple of their strings.
    """
    kind = None
    for v in values:
        if v is None:
            continue
        if type(v) is not np.ndarray or v.ndim != 1:
            return None
        k = "f" if v.dtype.kind == "f" else "t" if v.dtype == object else None
        if k is None or kind not in (None, k):
            return None
        kind = k
    keys: list = []
    for v in values:
        if v is None:
            keys.append(("s", None))
        elif kind == "f":
            x = v.astype(np.float64)
            keys.append(("a", np.where(np.isnan(x), np.nan, x).tobytes()))
        else:
            t = tuple(v.tolist())
            if not all(type(x) is str for x in t):
                return None
            keys.append(("a", t))
    return keys


def _canon_codes(values: list) -> np.ndarray:
    """(n,) int codes with equal codes exactly where ``repr(_canon(v))`` is equal.

    Strings and None code by value; floats by their bits (``repr`` tells every float apart,
    -0.0 from 0.0 included; NaN canonicalises to None); list columns by :func:`_array_keys`;
    anything else by its canonical repr.
    """
    keys = _array_keys(values)
    if keys is None:
        keys = []
        for v in values:
            if v is None or type(v) is str:
                keys.append(("s", v))
            elif type(v) is float:
                keys.append(("s", None) if math.isnan(v) else ("f", v, math.copysign(1.0, v)))
            else:
                keys.append(("r", repr(_canon(v))))
    codes: dict[Any, int] = {}
    out = np.empty(len(keys), dtype=np.int64)
    for k, key in enumerate(keys):
        out[k] = codes.setdefault(key, len(codes))
    return out


def paired_variants_consistent(inp: AuditInputs) -> list[dict[str, Any]]:
    j = inp.joined
    fields = [c for c in schemas.columns_with("episode_public", "public")
              if c in j.columns and c not in PAIR_FIELDS_EXEMPT]
    failures, n_bad = {}, 0
    has_private = "world_variant" in j.columns and j.world_variant.notna().any()
    groups = j.groupby("pair_group_id", sort=True).indices  # null group ids form no group
    gids = sorted(groups)
    if not gids:
        return broadcast(FAMILY, "paired_variants_consistent", inp.column("episode_id"), failures,
                         [row(FAMILY, "paired_variants_consistent", True, value=0, threshold=0,
                              detail=f"0 inconsistent pair groups of {j.pair_group_id.nunique()}")])
    members = [np.asarray(groups[g], dtype=np.int64) for g in gids]
    order = np.concatenate(members)
    starts = np.cumsum([0] + [len(m) for m in members[:-1]])
    sizes = np.array([len(m) for m in members])
    # A field differs within a group where its canonical codes are not all equal.
    differs = {}
    for c in fields:
        codes = _canon_codes(j[c].tolist())[order]
        differs[c] = np.minimum.reduceat(codes, starts) != np.maximum.reduceat(codes, starts)
    variant_ok = np.ones(len(gids), dtype=bool)
    if has_private:
        var = j.world_variant.fillna("?").tolist()
        for g, m in enumerate(members):
            variant_ok[g] = sorted(var[i] for i in m) == sorted(VARIANTS)
    eids = inp.column("episode_id")
    for g, gid in enumerate(gids):
        size_bad = sizes[g] != len(VARIANTS)
        diff = [c for c in fields if differs[c][g]]
        if not (size_bad or not variant_ok[g] or diff):
            continue
        problems = []
        if size_bad:
            problems.append(f"{sizes[g]} members, expected {len(VARIANTS)}")
        if not variant_ok[g]:
            problems.append(f"variants {sorted(var[i] for i in members[g])}")
        if diff:
            problems.append(f"public fields differ between variants: {diff}")
        n_bad += 1
        for i in members[g]:
            failures[eids[i]] = f"pair group {gid}: " + "; ".join(problems)
    summary = [row(FAMILY, "paired_variants_consistent", n_bad == 0, value=n_bad, threshold=0,
                   detail=f"{n_bad} inconsistent pair groups of {j.pair_group_id.nunique()}")]
    return broadcast(FAMILY, "paired_variants_consistent", inp.column("episode_id"), failures, summary)


def physics_valid(inp: AuditInputs) -> list[dict[str, Any]]:
    """The answer's placement is a kept, settled slot and the target pose is a valid rigid pose."""
    if (r := _needs_private(inp, "physics_valid")) is not None:
        return r
    slots = true_slots(inp)
    yaw_of = {sid: sd.index.slots.yaw.to_numpy(dtype=np.float64) for sid, sd in inp.scenes.items()}
    slot_id_of = {sid: sd.index.slots.slot_id.tolist() for sid, sd in inp.scenes.items()}
    excluded_of = {sid: set(sd.index.slot_exclusions.get("slot_id", [])) for sid, sd in inp.scenes.items()}
    details = []
    for i, (scene, target) in enumerate(zip(inp.column("scene_id"), inp.column("target_pose"), strict=True)):
        sd = inp.scenes.get(scene)
        s = int(slots[i])
        if sd is None or s < 0:
            details.append("target not placed on any slot at the query time")
            continue
        pose = np.asarray(target if target is not None else [np.nan] * 7, float)
        problems = []
        if not np.all(np.isfinite(pose)) or abs(np.linalg.norm(pose[3:]) - 1.0) > 1e-6:
            problems.append("target rotation is not a unit quaternion")
        elif abs(math.remainder(2 * math.atan2(pose[6], pose[3]) - float(yaw_of[scene][s]), 2 * math.pi)) > 1e-6:
            problems.append("target rotation differs from the slot's settled yaw")
        if slot_id_of[scene][s] in excluded_of[scene]:
            problems.append(f"slot {slot_id_of[scene][s]} was excluded by the physical replay")
        details.append("; ".join(problems) or None)
    return episode_rows(FAMILY, "physics_valid", inp.column("episode_id"), [d is None for d in details],
                        details=details)


def goals_reachable(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "goals_reachable")) is not None:
        return r
    geo = geodesic_table(inp)
    # A reachable valid viewpoint is one with a finite geodesic: the nearest one is finite.
    ok = np.isfinite(geo.nearest_goal).tolist()
    details = [None if g else "no valid goal viewpoint is reachable from the start" for g in ok]
    return episode_rows(FAMILY, "goals_reachable", inp.column("episode_id"), ok, details=details)


def _pose_matrix(col: pa.ChunkedArray) -> np.ndarray:
    """(n, 5) ``np.asarray(col.to_pylist(), float).reshape(-1, 5)``, flattened by Arrow when every
    pose is a non-null list of 5 numbers (else the list path, which raises as it would)."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if (pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type) or pa.types.is_fixed_size_list(arr.type)) \
            and arr.null_count == 0 and (
            pa.types.is_floating(arr.type.value_type) or pa.types.is_integer(arr.type.value_type)):
        lengths = pc.list_value_length(arr).to_numpy(zero_copy_only=False)
        values = pc.list_flatten(arr)
        if values.null_count == 0 and bool(np.all(lengths == 5)):
            return values.to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, 5)
    return np.asarray(col.to_pylist(), float).reshape(-1, 5)


def patrol_independent_of_hidden_state(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "patrol_independent_of_hidden_state")) is not None:
        return r
    from evoworld_build import patrol
    from evoworld_build.observation import ObservationModel

    days = int(manifest_params.value("build/default", "days"))
    pp = patrol.PatrolParams.from_manifest()
    summary, bad = [], {}
    for scene, sd in sorted(inp.scenes.items()):
        model = ObservationModel(sd.index)
        pmap = patrol.PatrolMap.build(sd.index, model, pp, model.state_ids(inp.root_seed))
        schedule = patrol.patrol_schedule(pp, inp.root_seed, sd.profile["household_id"], days)
        pose_of = {pmap.viewpoint_ids[s]: np.round(pmap.poses[s], 6) for s in range(len(pmap.viewpoint_ids))}
        for v in VARIANTS:
            log = sd.public_log(v)
            routes = patrol.rederive_routes(pmap, log, schedule, days=days, params=pp)
            views = {(t, pmap.viewpoint_ids[s]) for r_ in routes for s, t in zip(r_.stops, r_.t_view, strict=True)}
            view_at: dict[float, str] = {t: vp for t, vp in views}
            lt = log["t"].to_numpy(zero_copy_only=False)
            lp = _pose_matrix(log["camera_pose"])
            times, first_row = np.unique(lt, return_index=True)
            # Each logged view (distinct time) must be a re-derived view with the same pose:
            # np.allclose(route pose, logged pose, atol=1e-5) for all views at once.
            vps = [view_at.get(float(t)) for t in times]
            on_route = np.array([vp is not None for vp in vps], dtype=bool)
            want = np.array([pose_of[vp] if vp is not None else np.zeros(5) for vp in vps]).reshape(-1, 5)
            close = np.isclose(want, np.round(lp[first_row], 6), atol=1e-5).all(axis=1) if len(times) else on_route
            wrong = np.flatnonzero(~(on_route & close))
            n_bad = len(wrong)
            first = f"t={times[wrong[0]]:.1f}: logged view not on the re-derived route" if n_bad else ""
            summary.append(row(FAMILY, "patrol_independent_of_hidden_state", n_bad == 0, value=n_bad, threshold=0,
                               detail=f"{scene} {v} world: {len(times)} logged views, {n_bad} not "
                                      f"re-derivable from public inputs {first}"))
            if n_bad:
                bad[(scene, v)] = first
    failures = {e: f"patrol of its world depends on hidden state: {bad[(s, v)]}" for e, s, v in
                zip(inp.column("episode_id"), inp.column("scene_id"), inp.column("world_variant"), strict=True)
                if (s, v) in bad}
    return broadcast(FAMILY, "patrol_independent_of_hidden_state", inp.column("episode_id"), failures, summary)


def seed_in_public_files(inp: AuditInputs) -> list[dict[str, Any]]:
    hits = seed_leak.find_seed_anywhere([f.path for f in inp.files], inp.root_seed)
    rel = {str(f.path): f.rel for f in inp.files}
    by_file = defaultdict(list)
    for path, how in hits:
        by_file[rel.get(path, path)].append(how)
    summary = [row(FAMILY, "seed_in_public_files", not hits, value=len(hits), threshold=0,
                   detail=("root seed found: " + "; ".join(f"{f} ({', '.join(h)})" for f, h in sorted(by_file.items()))
                           if hits else f"root seed absent from {len(inp.files)} public files"))]
    failures = {e: f"{f} reveals the root seed" for f, _ in by_file.items() for e in _episodes_in_file(inp).get(f, [])}
    if hits and not failures:  # the seed anywhere public gives away every episode
        failures = {e: "the root seed is readable from a public file" for e in inp.episode_ids}
    return broadcast(FAMILY, "seed_in_public_files", inp.episode_ids, failures, summary)


def canary_in_every_file(inp: AuditInputs) -> list[dict[str, Any]]:
    canary = (inp.release_manifest or {}).get("canary") or _p("canary")
    missing = [f.rel for f in inp.files if canary.encode() not in f.path.read_bytes()]
    summary = [row(FAMILY, "canary_in_every_file", not missing, value=len(missing), threshold=0,
                   detail=(f"{len(missing)} files lack the canary: {missing[:5]}" if missing
                           else f"canary in all {len(inp.files)} release files"))]
    failures = {e: f"{f} lacks the canary" for f in missing for e in _episodes_in_file(inp).get(f, [])}
    return broadcast(FAMILY, "canary_in_every_file", inp.episode_ids, failures, summary)


def public_file_schema(inp: AuditInputs) -> list[dict[str, Any]]:
    summary, failures = [], {}
    for f in inp.files:
        if f.path.suffix != ".parquet":
            continue
        want = "observation" if f.kind == "history" else "episode_public"
        try:
            stamp = schemas.read_stamp(pq.read_schema(f.path), where=f.rel)
            ok = stamp.get("schema") == want and stamp.get("schema_version") == schemas.schema_version(want)
            detail = f"{f.rel}: {stamp.get('schema')} v{stamp.get('schema_version')} (expected {want} " \
                     f"v{schemas.schema_version(want)})"
        except Exception as exc:  # noqa: BLE001 - any unreadable stamp is a failure to report
            ok, detail = False, f"{f.rel}: no readable evoworld stamp ({exc})"
        summary.append(row(FAMILY, "public_file_schema", ok, detail=detail))
        if not ok:
            failures.update({e: detail for e in _episodes_in_file(inp).get(f.rel, [])})
    return broadcast(FAMILY, "public_file_schema", inp.episode_ids, failures, summary)


CHECKS = (
    Check("future_timestamps", FAMILY, True, future_timestamps),
    Check("private_columns", FAMILY, True, private_columns),
    Check("private_values", FAMILY, True, private_values),
    Check("analysis_labels_train_only", FAMILY, True, analysis_labels_train_only),
    Check("answer_correlation", FAMILY, True, answer_correlation, True),
    Check("ids_not_public_derivable", FAMILY, True, ids_not_public_derivable),
    Check("cross_split_duplicates", FAMILY, True, cross_split_duplicates),
    Check("transition_groups_within_split", FAMILY, False, transition_groups_within_split, True,
          "non-blocking: splits.py links near-duplicates only (see report)"),
    Check("cross_episode_futures", FAMILY, False, cross_episode_futures, False,
          "non-blocking: offline files of many queries per world link later sightings (see report)"),
    Check("paired_variants_consistent", FAMILY, True, paired_variants_consistent),
    Check("physics_valid", FAMILY, True, physics_valid, True),
    Check("goals_reachable", FAMILY, True, goals_reachable, True),
    Check("patrol_independent_of_hidden_state", FAMILY, True, patrol_independent_of_hidden_state, True),
    Check("seed_in_public_files", FAMILY, True, seed_in_public_files),
    Check("public_file_schema", FAMILY, True, public_file_schema),
)
RELEASE_ONLY = (Check("canary_in_every_file", FAMILY, True, canary_in_every_file),)
