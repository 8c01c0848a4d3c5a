"""Leakage audits: can anything public tell an agent the answer or the hidden regime?

- ``future_timestamps``: a history row referenced by an episode lies after its query time.
- ``private_columns``: a public file holds a column that is not a public column of its schema.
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

import math
import re
from collections import defaultdict
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from evoworld_build import params as manifest_params
from evoworld_build import schemas, seeding

from . import seed_leak
from .inputs import VARIANTS, AuditInputs
from .results import Check, broadcast, episode_rows, row
from .validity import _geodesics, _ids, _needs_private, true_slots

FAMILY = "leakage"
PAIR_FIELDS_EXEMPT = ("episode_id", "history_evidence_ids")
WORLD_ID = re.compile(r"\bw_[0-9a-f]{16}\b|\bstatic:hh_[0-9a-f]{16}\b")
HEX_ID = re.compile(r"^[a-z]+_([0-9a-f]+)$")


def _p(key: str) -> Any:
    return manifest_params.value("release/release", key)


def _episodes_in_file(inp: AuditInputs) -> dict[str, list[str]]:
    out: dict[str, list[str]] = defaultdict(list)
    for f, e in zip(inp.public["_file"].to_pylist(), inp.public["episode_id"].to_pylist(), strict=True):
        out[f].append(e)
    return out


# ---------------------------------------------------------------------------------------


def future_timestamps(inp: AuditInputs) -> list[dict[str, Any]]:
    j = inp.joined
    t = inp.history["t"].to_numpy(zero_copy_only=False)
    files = inp.history["_file"].to_pylist()
    by_id = inp.history_by_id
    details, values = [], []
    for _, r in j.iterrows():
        late = [(e, t[by_id[e]], files[by_id[e]]) for e in _ids(r.history_evidence_ids)
                if e in by_id and t[by_id[e]] > r.query_time]
        values.append(len(late))
        details.append(None if not late else
                       f"{len(late)} history rows after the query time {r.query_time:.1f}: evidence {late[0][0]} "
                       f"at t={late[0][1]:.1f} in {late[0][2]}")
    return episode_rows(FAMILY, "future_timestamps", j.episode_id.tolist(), [v == 0 for v in values],
                        details=details, values=values, threshold=0)


def private_columns(inp: AuditInputs) -> list[dict[str, Any]]:
    summary, bad_files = [], {}
    for f in inp.files:
        if f.kind == "other" or f.path.suffix != ".parquet":
            continue
        schema = "observation" if f.kind == "history" else "episode_public"
        vis = schemas.visibility(schema)
        names = pq.read_schema(f.path).names
        bad = [c for c in names if vis.get(c) != "public"]
        if bad:
            why = ", ".join(f"{c} ({vis.get(c, 'not in schema ' + schema)})" for c in bad)
            bad_files[f.rel] = f"{f.rel} holds non-public columns: {why}"
        summary.append(row(FAMILY, "private_columns", not bad, value=len(bad), threshold=0,
                           detail=bad_files.get(f.rel) or f"{f.rel}: only public columns"))
    failures = {e: why for rel, why in bad_files.items() for e in _episodes_in_file(inp).get(rel, [])}
    if any(f.endswith(".parquet") and "history" in f for f in bad_files):
        # A leaking history file leaks into every episode that references it.
        hist_files = {rel for rel in bad_files if "history" in rel}
        hf = inp.history["_file"].to_pylist()
        ev_file = dict(zip(inp.history["evidence_id"].to_pylist(), hf, strict=True))
        for _, r in inp.joined.iterrows():
            hit = {ev_file.get(e) for e in _ids(r.history_evidence_ids)} & hist_files
            if hit:
                failures.setdefault(r.episode_id, bad_files[sorted(hit)[0]])
    return broadcast(FAMILY, "private_columns", inp.episode_ids, failures, summary)


def _private_tokens(inp: AuditInputs) -> set[str]:
    tokens = set()
    for sd in inp.scenes.values():
        tokens.update(sd.world_ids.values())
        tokens.update(sd.index.slots.slot_id.tolist())
    if inp.private.num_rows:
        tokens.update(inp.private["world_id"].to_pylist())
    return {t for t in tokens if t}


def _strings(value: Any) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, list | tuple | np.ndarray):
        return [s for v in value for s in _strings(v)]
    return []


def private_values(inp: AuditInputs) -> list[dict[str, Any]]:
    j = inp.joined
    tokens = _private_tokens(inp)
    summary, failures = [], {}
    # 1) Private ids anywhere in public data (exact values, and world ids inside any text).
    for f in inp.files:
        if f.path.suffix == ".parquet":
            t = pq.read_table(f.path)
            hits = set()
            for name in t.column_names:
                col = t.column(name)
                if pa.types.is_string(col.type) or pa.types.is_list(col.type):
                    for v in col.to_pylist():
                        for s in _strings(v):
                            if s in tokens or WORLD_ID.search(s):
                                hits.add((name, s))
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
        for _, r in j.iterrows():
            if not isinstance(r.current_state, str):
                continue
            where = [c for c in pub_cols if c in j.columns and r.current_state in _strings(r[c])]
            where += [c for c in pub_cols if c in j.columns and isinstance(r[c], str) and c != "current_state"
                      and r.current_state in r[c] and c not in where]
            if where:
                failures.setdefault(r.episode_id, f"the answer {r.current_state} appears in public column(s) "
                                                  f"{where} of {r._file}")
    return broadcast(FAMILY, "private_values", j.episode_id.tolist(), failures, summary)


# -- adversarial predictors ------------------------------------------------------------------


def _heldout_gain(x: np.ndarray, y: np.ndarray, fold: np.ndarray) -> float:
    """Held-out accuracy of 'majority label per feature value' minus the majority-class rate.

    Two folds (``fold`` is 0/1); each fold is predicted from the other, gains averaged.
    Vectorised with a (feature value x label) count table, so a release-size audit stays
    linear in the number of episodes. Ties go to the first label in sorted order.
    """
    xs, xi = np.unique(np.asarray(x).astype(str), return_inverse=True)
    ys, yi = np.unique(np.asarray(y).astype(str), return_inverse=True)
    gains = []
    for f in (0, 1):
        tr, te = fold != f, fold == f
        if not tr.any() or not te.any():
            continue
        counts = np.zeros((len(xs), len(ys)), dtype=np.int64)
        np.add.at(counts, (xi[tr], yi[tr]), 1)
        major = int(np.bincount(yi[tr], minlength=len(ys)).argmax())
        best = np.where(counts.sum(axis=1) > 0, counts.argmax(axis=1), major)
        gains.append(float(np.mean(best[xi[te]] == yi[te]) - np.mean(yi[te] == major)))
    return float(np.mean(gains)) if gains else 0.0


def _features(inp: AuditInputs, j) -> dict[str, np.ndarray]:
    rows = j["_row"].to_numpy()
    sizes = {f.rel: f.path.stat().st_size for f in inp.files}
    n_in = j.groupby("_file")["_row"].transform("count").to_numpy()
    feats = {f"row_mod_{m}": rows % m for m in _p("row_moduli")}
    feats["row_position_decile"] = np.floor(10 * rows / np.maximum(n_in, 1)).astype(int)
    for col in ("episode_id", "query_id", "pair_group_id"):
        hexes = [HEX_ID.match(v).group(1) if isinstance(v, str) and HEX_ID.match(v) else "" for v in j[col]]
        feats[f"{col}_hex1"] = np.array([h[:1] for h in hexes], dtype=object)
        feats[f"{col}_hex2"] = np.array([h[:2] for h in hexes], dtype=object)
        feats[f"{col}_last_hex"] = np.array([h[-1:] for h in hexes], dtype=object)
    feats["file_name"] = j["_file"].to_numpy(dtype=object)
    feats["file_size"] = np.array([sizes.get(f, -1) for f in j["_file"]], dtype=object)
    return feats


def _targets(j) -> dict[str, np.ndarray]:
    out = {}
    for c in ("world_variant", "mobility", "transition_class"):
        if c in j.columns and j[c].notna().any():
            out[c] = j[c].fillna("none").to_numpy(dtype=object)
    if "current_state" in j.columns:
        pos = [list(c).index(s) if c is not None and s in list(c) else -1
               for c, s in zip(j.candidate_states, j.current_state, strict=True)]
        out["answer_position"] = np.array(pos, dtype=object)
    return out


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
    summary, leaks = [], []
    for tname, y in sorted(targets.items()):
        perms = [g.permutation(len(y)) for _ in range(n_perm)]
        for fname, x in sorted(feats.items()):
            if fname in ("file_name", "file_size") and tname != "world_variant":
                # One file per (split, protocol): a file's answers may legitimately differ in
                # distribution (days, protocols); the hidden regime must not.
                continue
            gain = _heldout_gain(x, y, fold)
            null = max(_heldout_gain(x, y[p], fold) for p in perms)
            thr = max(min_gain, null + margin)
            ok = gain <= thr
            summary.append(row(FAMILY, "answer_correlation", ok, value=gain, threshold=thr,
                               detail=f"predict {tname} from {fname}: held-out gain {gain:.3f} "
                                      f"(chance up to {null:.3f})"))
            if not ok:
                leaks.append(f"{fname} predicts {tname} (held-out gain {gain:.2f} > {thr:.2f})")
    failures = {e: "; ".join(leaks[:3]) for e in j.episode_id} if leaks else {}
    return broadcast(FAMILY, "answer_correlation", j.episode_id.tolist(), failures, summary)


def ids_not_public_derivable(inp: AuditInputs) -> list[dict[str, Any]]:
    """Recompute ids as tasks.py builds them, under every public seed; none may match."""
    j = inp.joined
    ep, q, pg = set(j.episode_id), set(j.query_id), set(j.pair_group_id)
    fams = sorted(set(j.task_type))
    n_idx = max(int(_p("id_index_search")), 4 * len(q))
    summary, failures = [], {}
    for seed in _p("public_seeds"):
        secret = seeding.id_secret(int(seed))
        hits = 0
        for (scene, hh), grp in j.groupby(["scene_id", "household_id"]):
            for i in range(n_idx):
                qid = seeding.opaque_id(secret, scene, hh, "query", i, prefix="q_")
                if qid in q:
                    hits += 1
                    failures.update({e: f"query_id {qid} is recomputable from the public seed {seed}"
                                     for e in grp.episode_id[grp.query_id == qid]})
                for fam in fams:
                    gid = seeding.opaque_id(secret, scene, hh, "group", i, fam, prefix="pg_")
                    if gid in pg:
                        hits += 1
                        failures.update({e: f"pair_group_id {gid} is recomputable from the public seed {seed}"
                                         for e in grp.episode_id[grp.pair_group_id == gid]})
                    for v in VARIANTS:
                        eid = seeding.opaque_id(secret, scene, hh, "episode", i, fam, v, prefix="ep_")
                        if eid in ep:
                            hits += 1
                            failures[eid] = (f"episode_id is recomputable from the public seed {seed} "
                                             f"(query {i}, {fam}, {v} world)")
        summary.append(row(FAMILY, "ids_not_public_derivable", hits == 0, value=hits, threshold=0,
                           detail=f"public seed {seed}: {hits} ids recomputed from public inputs "
                                  f"(query indices 0..{n_idx - 1})"))
    return broadcast(FAMILY, "ids_not_public_derivable", j.episode_id.tolist(), failures, summary)


def cross_split_duplicates(inp: AuditInputs) -> list[dict[str, Any]]:
    j = inp.joined
    near = (j.scene_id + "|" + j.object_id + "|" + (j.query_time // 3600).astype(int).astype(str))
    keys = {"pair_group_id": j.pair_group_id, "query_id": j.query_id, "near_duplicate(object, hour)": near}
    summary, failures = [], {}
    for name, col in keys.items():
        splits = j.groupby(col)["split"].nunique()
        multi = splits[splits > 1].index
        summary.append(row(FAMILY, "cross_split_duplicates", len(multi) == 0, value=len(multi), threshold=0,
                           detail=f"{len(multi)} {name} groups in more than one split"
                                  + (f", e.g. {multi[0]}" if len(multi) else "")))
        for i in np.flatnonzero(col.isin(multi).to_numpy()):
            r = j.iloc[i]
            others = sorted(set(j.split[col == col.iloc[i]]))
            failures.setdefault(r.episode_id, f"{name} {col.iloc[i]} appears in splits {others}")
    return broadcast(FAMILY, "cross_split_duplicates", j.episode_id.tolist(), failures, summary)


def transition_groups_within_split(inp: AuditInputs) -> list[dict[str, Any]]:
    """Queries about the same hidden transition (target's last event before the query)."""
    if (r := _needs_private(inp, "transition_groups_within_split")) is not None:
        return r
    j = inp.joined
    keys = np.full(len(j), "", dtype=object)
    for (scene, variant), grp in j.groupby(["scene_id", "world_variant"]):
        sd = inp.scenes.get(scene)
        if sd is None:
            continue
        ev = sd.events[variant]
        if ev.num_rows == 0:
            continue
        obj = np.asarray(ev["object_id"].to_pylist(), dtype=object)
        t = ev["t"].to_numpy(zero_copy_only=False)
        idx = ev["event_index"].to_numpy(zero_copy_only=False)
        for i in grp.index:
            m = np.flatnonzero((obj == j.at[i, "object_id"]) & (t <= j.at[i, "query_time"]))
            if len(m):
                keys[i] = f"{scene}|{variant}|{int(idx[m[-1]])}"
    ser = j.assign(_tk=keys)
    ser = ser[ser._tk != ""]
    n_split = ser.groupby("_tk")["split"].nunique()
    multi = set(n_split[n_split > 1].index)
    failures = {r.episode_id: f"transition {r._tk} is asked about in splits "
                              f"{sorted(set(ser.split[ser._tk == r._tk]))}"
                for _, r in ser[ser._tk.isin(multi)].iterrows()}
    summary = [row(FAMILY, "transition_groups_within_split", not multi, value=len(multi), threshold=0,
                   detail=f"{len(multi)} hidden transitions queried from more than one split")]
    return broadcast(FAMILY, "transition_groups_within_split", j.episode_id.tolist(), failures, summary)


def _canon(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [_canon(x) for x in v.tolist()]
    if isinstance(v, list | tuple):
        return [_canon(x) for x in v]
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def paired_variants_consistent(inp: AuditInputs) -> list[dict[str, Any]]:
    j = inp.joined
    fields = [c for c in schemas.columns_with("episode_public", "public")
              if c in j.columns and c not in PAIR_FIELDS_EXEMPT]
    failures, n_bad = {}, 0
    has_private = "world_variant" in j.columns and j.world_variant.notna().any()
    for gid, grp in j.groupby("pair_group_id"):
        problems = []
        if len(grp) != len(VARIANTS):
            problems.append(f"{len(grp)} members, expected {len(VARIANTS)}")
        if has_private and sorted(grp.world_variant.fillna("?")) != sorted(VARIANTS):
            problems.append(f"variants {sorted(grp.world_variant.fillna('?'))}")
        diff = [c for c in fields if len({repr(_canon(v)) for v in grp[c]}) > 1]
        if diff:
            problems.append(f"public fields differ between variants: {diff}")
        if problems:
            n_bad += 1
            for e in grp.episode_id:
                failures[e] = f"pair group {gid}: " + "; ".join(problems)
    summary = [row(FAMILY, "paired_variants_consistent", n_bad == 0, value=n_bad, threshold=0,
                   detail=f"{n_bad} inconsistent pair groups of {j.pair_group_id.nunique()}")]
    return broadcast(FAMILY, "paired_variants_consistent", j.episode_id.tolist(), failures, summary)


def physics_valid(inp: AuditInputs) -> list[dict[str, Any]]:
    """The answer's placement is a kept, settled slot and the target pose is a valid rigid pose."""
    if (r := _needs_private(inp, "physics_valid")) is not None:
        return r
    j = inp.joined
    slots = true_slots(inp)
    details = []
    for i, r in j.iterrows():
        sd = inp.scenes.get(r.scene_id)
        s = int(slots[i])
        if sd is None or s < 0:
            details.append("target not placed on any slot at the query time")
            continue
        srow = sd.index.slots.iloc[s]
        pose = np.asarray(r.target_pose if r.target_pose is not None else [np.nan] * 7, float)
        problems = []
        if not np.all(np.isfinite(pose)) or abs(np.linalg.norm(pose[3:]) - 1.0) > 1e-6:
            problems.append("target rotation is not a unit quaternion")
        elif abs(math.remainder(2 * math.atan2(pose[6], pose[3]) - float(srow.yaw), 2 * math.pi)) > 1e-6:
            problems.append("target rotation differs from the slot's settled yaw")
        if srow.slot_id in set(sd.index.slot_exclusions.get("slot_id", [])):
            problems.append(f"slot {srow.slot_id} was excluded by the physical replay")
        details.append("; ".join(problems) or None)
    return episode_rows(FAMILY, "physics_valid", j.episode_id.tolist(), [d is None for d in details],
                        details=details)


def goals_reachable(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "goals_reachable")) is not None:
        return r
    j = inp.joined
    geo = _geodesics(inp)
    ok = [bool(len(geo.get(i, [])) and np.isfinite(geo[i]).any()) for i in j.index]
    details = [None if g else "no valid goal viewpoint is reachable from the start" for g in ok]
    return episode_rows(FAMILY, "goals_reachable", j.episode_id.tolist(), ok, details=details)


def patrol_independent_of_hidden_state(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "patrol_independent_of_hidden_state")) is not None:
        return r
    from evoworld_build import patrol
    from evoworld_build.observation import ObservationModel

    j = inp.joined
    days = int(manifest_params.value("build/default", "days"))
    pp = patrol.PatrolParams.from_manifest()
    summary, bad = [], {}
    for scene, sd in sorted(inp.scenes.items()):
        model = ObservationModel(sd.index)
        pmap = patrol.PatrolMap.build(sd.index, model, pp, model.state_ids(inp.root_seed))
        schedule = patrol.patrol_schedule(pp, inp.root_seed, sd.profile["household_id"], days)
        for v in VARIANTS:
            log = sd.public_log(v)
            routes = patrol.rederive_routes(pmap, log, schedule, days=days, params=pp)
            views = {(t, pmap.viewpoint_ids[s]) for r_ in routes for s, t in zip(r_.stops, r_.t_view, strict=True)}
            pose_of = {pmap.viewpoint_ids[s]: np.round(pmap.poses[s], 6) for s in range(len(pmap.viewpoint_ids))}
            view_at: dict[float, str] = {t: vp for t, vp in views}
            lt = log["t"].to_numpy(zero_copy_only=False)
            lp = np.asarray(log["camera_pose"].to_pylist(), float).reshape(-1, 5)
            n_bad, first = 0, ""
            for t, k in zip(*np.unique(lt, return_index=True), strict=True):
                vp = view_at.get(float(t))
                if vp is None or not np.allclose(pose_of[vp], np.round(lp[k], 6), atol=1e-5):
                    n_bad += 1
                    first = first or f"t={t:.1f}: logged view not on the re-derived route"
            summary.append(row(FAMILY, "patrol_independent_of_hidden_state", n_bad == 0, value=n_bad, threshold=0,
                               detail=f"{scene} {v} world: {len(np.unique(lt))} logged views, {n_bad} not "
                                      f"re-derivable from public inputs {first}"))
            if n_bad:
                bad[(scene, v)] = first
    failures = {r.episode_id: f"patrol of its world depends on hidden state: {bad[(r.scene_id, r.world_variant)]}"
                for _, r in j.iterrows() if (r.scene_id, r.world_variant) in bad}
    return broadcast(FAMILY, "patrol_independent_of_hidden_state", j.episode_id.tolist(), failures, summary)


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
    Check("answer_correlation", FAMILY, True, answer_correlation, True),
    Check("ids_not_public_derivable", FAMILY, True, ids_not_public_derivable),
    Check("cross_split_duplicates", FAMILY, True, cross_split_duplicates),
    Check("transition_groups_within_split", FAMILY, False, transition_groups_within_split, True,
          "non-blocking: splits.py links near-duplicates only (see report)"),
    Check("paired_variants_consistent", FAMILY, True, paired_variants_consistent),
    Check("physics_valid", FAMILY, True, physics_valid, True),
    Check("goals_reachable", FAMILY, True, goals_reachable, True),
    Check("patrol_independent_of_hidden_state", FAMILY, True, patrol_independent_of_hidden_state, True),
    Check("seed_in_public_files", FAMILY, True, seed_in_public_files),
    Check("public_file_schema", FAMILY, True, public_file_schema),
)
RELEASE_ONLY = (Check("canary_in_every_file", FAMILY, True, canary_in_every_file),)
