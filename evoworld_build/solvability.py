"""The solvability gate, baseline and reference-agent scores, and the paper's validation tables.

What :func:`validate` does on a build (``OUT`` or ``OUT/<scene>``):

1. **Oracle Current State** (diagnostic, paper appendix A.5): an evaluator-side policy that
   reads the private true state at every step (which no agent ever gets) and drives the
   same high-level environment with the same actions as an agent: NAVIGATE_TO the state
   holding the target now (in N4 the live world, so it follows a moving target; while the
   target is carried it heads for the scheduled destination), INSPECT it on arrival, STOP on
   it. A target on a state outside the candidate set is reached by EXPLORE until the state
   is revealed. **The gate**: the oracle must solve every retained navigation episode it is
   run on (by default all of N1-N5 and VLN, every split); an episode it fails is a benchmark
   bug (an unreachable or unverifiable goal through the agent's action space) and is listed.
   The oracle is excluded from every ranking and labelled as a diagnostic wherever it appears.
2. **Agents through the protocol** (:mod:`evoworld_build.agent_protocol`, subprocesses with
   a scrubbed environment, public fields only): the baseline agents (``agents/baseline.py``,
   one per baseline predictor fitted from the public training split) and, when
   ``evoworld_build.belief`` and ``agents/reference.py`` exist, the reference agent in its
   variants (full, Top-1 only, no evidence update, hard removal, Bayesian, Bayesian +
   calibration). They run on a deterministic sample of ``limit`` episodes per protocol made
   of whole paired groups (the static, routine and random episode of each query), chosen by
   the opaque query id, so every paired-world comparison is on the same queries.
3. **Tables** (JSON + Markdown): per method and protocol and stratum; the share of episodes
   the reference agent solves; the paper's tables: prediction (Top-1, MRR, NLL per
   predictor on the P episodes, scored by the evaluator's own P-track scorer,
   :func:`evoworld_build.evaluator.evaluate_predictions`), paired worlds (SR of each method
   in static / routine / random worlds, routine gain over Last Seen), evidence update rules
   (no update, hard removal, Bayesian, Bayesian + calibration: rank, Top-1, NLL, ECE of the
   beliefs the agent reported after each update, plus SR).

The report is private (per-episode logs name true states); the summary tables hold
aggregates only. Numbers: ``manifests/baselines/baselines.json``.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import evaluator, metrics, parquet_io, predictors, seeding
from . import params as manifest_params
from .agent_protocol import AgentProcess
from .config import REPO_ROOT
from .env import HighLevelEnv, SceneWorld
from .errors import AuditError, EvaluationError, UsageError, describe
from .evaluator import _jsonable
from .metrics import MetricParams, NavOutcome
from .observation import UNPLACED
from .queries import TaskParams

ORACLE = "oracle_current_state"
ORACLE_LABEL = "Oracle Current State (diagnostic: reads the private true state; excluded from rankings)"
AGENT_FAMILIES = ("N1", "N2", "N3", "N4", "N5")
ORACLE_FAMILIES = ("N1", "N2", "N3", "N4", "N5", "VLN")
VARIANTS = ("static", "routine", "random")
#: reference-agent variants of agents/reference.py (--variant) and their table names
REFERENCE_VARIANTS = {"full": "Reference (full)", "top1": "Reference: Top-1 only",
                      "no_update": "Reference: No Evidence Update", "hard_removal": "Reference: Hard Removal",
                      "bayes": "Reference: Bayesian Update", "bayes_calibrated": "Reference: Bayesian + Calibration"}
EVIDENCE_RULES = {"no_update": "No Update", "hard_removal": "Hard Removal", "bayes": "Bayesian Update",
                  "bayes_calibrated": "Bayesian + Calibration"}
CHANGED = ("within_region", "cross_region")


#: Baselines also run through the reference agent's filter and planner with the predictor's
#: belief as the prior (paper, reporting controls: prediction-only systems use the shared
#: planner); the fixed-order baseline agents (agents/baseline.py) search by rank, then distance.
PLANNER_PRIORS = ("last_seen", "object_frequency", "time_frequency", "markov")


def gate_sample_default() -> int:
    return int(manifest_params.value(predictors.MANIFEST, "gate_sample_per_protocol"))


# ---------------------------------------------------------------------------------------
# Methods
# ---------------------------------------------------------------------------------------


@dataclass
class Method:
    """One row of the tables: a baseline, a reference-agent variant, or the oracle diagnostic."""

    name: str
    label: str
    kind: str  # "baseline" | "reference" | "diagnostic"
    argv: list[str] | None = None  # None: the evaluator-side oracle
    ranked: bool = True


def reference_available() -> bool:
    """Whether the reference agent (agents/reference.py + evoworld_build.belief) is present."""
    return (REPO_ROOT / "agents" / "reference.py").is_file() and importlib.util.find_spec(
        "evoworld_build.belief") is not None


def fit_models(build_dir: str | Path, models_dir: Path, *, scene_id: str | None = None,
               with_reference: bool = True) -> dict[str, Path]:
    """Fit every baseline predictor (and the reference belief model) from the public
    training split; returns name -> model file."""
    models_dir.mkdir(parents=True, exist_ok=True)
    out = {}
    for name in predictors.PREDICTORS:
        out[name] = predictors.fit(name, build_dir, scene_id).save(models_dir / f"{name}.json")
    if with_reference and reference_available():
        belief = importlib.import_module("evoworld_build.belief")
        model = belief.fit_from_build(build_dir, scene_id=scene_id)
        path = models_dir / "reference.json"
        model.save(path)
        out["reference"] = path
    return out


def build_methods(models: Mapping[str, Path], *, include: Sequence[str] | None = None) -> list[Method]:
    """The methods to run (baselines for every fitted predictor, reference variants if fitted)."""
    py = sys.executable
    # agents run in their own working folder, so a relative --out must not reach them as is
    models = {name: Path(path).resolve() for name, path in models.items()}
    methods = []
    for name in predictors.PREDICTORS:
        if name in models:
            argv = [py, str(REPO_ROOT / "agents" / "baseline.py"), "--predictor", name, "--model", str(models[name])]
            methods.append(Method(name, predictors.DISPLAY[name], "baseline", argv))
    if "reference" in models:
        for name in PLANNER_PRIORS:
            if name in models:
                argv = [py, str(REPO_ROOT / "agents" / "reference.py"), "--model", str(models["reference"]),
                        "--variant", "full", "--prior-model", str(models[name])]
                methods.append(Method(f"planner_{name}", f"{predictors.DISPLAY[name]} (shared planner)", "baseline",
                                      argv))
        for variant, label in REFERENCE_VARIANTS.items():
            argv = [py, str(REPO_ROOT / "agents" / "reference.py"), "--model", str(models["reference"]),
                    "--variant", variant]
            methods.append(Method(f"reference_{variant}" if variant != "full" else "reference", label,
                                  "reference", argv))
    if include is not None:
        unknown = [m for m in include if m not in {x.name for x in methods}]
        if unknown:
            msg = describe("unknown method", field="--methods", expected=[m.name for m in methods], found=unknown)
            raise UsageError(msg)
        methods = [m for m in methods if m.name in include]
    return methods


# ---------------------------------------------------------------------------------------
# Episode samples
# ---------------------------------------------------------------------------------------


def paired_sample(rows: Sequence[Mapping[str, Any]], per_protocol: int | None) -> list[dict[str, Any]]:
    """``per_protocol`` episodes per protocol as whole paired groups (ceil(n / 3) queries,
    each with all its world variants), the queries taken in order of their opaque id."""
    if per_protocol is None:
        return sorted((dict(r) for r in rows), key=lambda r: r["episode_id"])
    by_proto: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for r in rows:
        by_proto.setdefault(r["task_type"], {}).setdefault(r["query_id"], []).append(dict(r))
    out = []
    groups = max(1, math.ceil(per_protocol / len(VARIANTS)))
    for proto in sorted(by_proto):
        for q in sorted(by_proto[proto])[:groups]:
            out.extend(by_proto[proto][q])
    return sorted(out, key=lambda r: r["episode_id"])


# ---------------------------------------------------------------------------------------
# The oracle diagnostic (evaluator-side: it reads the private world)
# ---------------------------------------------------------------------------------------


class OracleCurrentState:
    """Evaluator-side policy that knows the target's true state at every moment.

    It uses exactly the agent's action space, so a failure means no agent could succeed.
    ``act(env, obs)`` returns the next action for the environment's current state.
    """

    def __init__(self, env: HighLevelEnv, private: Mapping[str, Any]) -> None:
        self.env = env
        self.schedule = metrics.parse_schedule(private.get("n4_schedule"))
        self.inspected_here: str | None = None

    def _true_state(self) -> str | None:
        slot = int(self.env.world_slots()[self.env.obj])
        return None if slot == UNPLACED else self.env.w.state_of_slot(slot)

    def _next_scheduled(self) -> str | None:
        """While the target is carried: the state it is scheduled to be put down at next."""
        for r in self.schedule:
            if float(r["time_s"]) > self.env.elapsed and r.get("slot_id"):
                return str(r["to_state"])
        return None

    def act(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        env = self.env
        state = self._true_state()
        if state is None:
            state = self._next_scheduled()
            if state is None:
                return {"action": "NOT_FOUND"}
            carried = True
        else:
            carried = False
        if state not in env.known:
            return {"action": "EXPLORE"}
        if obs.get("action") == "INSPECT" and obs.get("state_id") == state and not carried:
            # Stop only on a view the evaluator would accept; otherwise inspect again (the
            # environment may offer another viewpoint of the same state).
            if self._verifiable(state):
                return {"action": "STOP", "state_id": state}
            return {"action": "INSPECT", "state_id": state}
        if obs.get("arrived") and obs.get("state_id") == state:
            return {"action": "INSPECT", "state_id": state}
        return {"action": "NAVIGATE_TO", "state_id": state}

    def _verifiable(self, state: str) -> bool:
        """Whether STOP(state) now would succeed (the evaluator's own rule, private data)."""
        env = self.env
        slot = int(env.world_slots()[env.obj])
        if slot == UNPLACED or env.w.state_of_slot(slot) != state:
            return False
        slot_id = env.w.index.slots.slot_id.iloc[slot]
        vps = env.w.goals.of(slot_id)
        if len(vps) == 0:
            return False
        d = float(env.w.index.nav.geodesic_many(env.xy, vps[:, :2]).min())
        vis = env.w.index.object_visible_fraction(env.view_pose, slot_id)
        return d <= env.p.success_radius_m + 1e-9 and vis >= env.p.success_visible_fraction


def run_oracle_episode(env: HighLevelEnv, private: Mapping[str, Any]) -> str:
    """Drive one episode with :class:`OracleCurrentState`; returns '' (never an agent failure)."""
    policy = OracleCurrentState(env, private)
    obs: dict[str, Any] = env.reset()
    while not env.done:
        obs = env.step(policy.act(obs))
    return ""


# ---------------------------------------------------------------------------------------
# Running a method on a sample
# ---------------------------------------------------------------------------------------


@dataclass
class MethodRun:
    """Per-episode records of one method (the evaluator's ``episodes.jsonl`` fields)."""

    method: Method
    records: dict[str, dict[str, Any]] = field(default_factory=dict)
    seconds: float = 0.0


def _record(env: HighLevelEnv, pub: Mapping[str, Any], priv: Mapping[str, Any], failure: str) -> dict[str, Any]:
    o = evaluator.outcome_of(env, evaluator.reference_path(pub, priv), pub, priv, failure)
    return {"episode_id": pub["episode_id"], "task_type": pub["task_type"], "query_id": pub["query_id"],
            "split": pub["split"], "world_variant": priv["world_variant"], "end_reason": env.trace.end_reason,
            "failure": failure, "stop_checks": env.trace.stop_checks, "beliefs": env.trace.beliefs,
            "belief_problems": env.trace.belief_problems,
            **{k: getattr(o, k) for k in NavOutcome.__dataclass_fields__}}


class Worlds:
    """SceneWorld per scene folder, loaded once."""

    def __init__(self, root_seed: int) -> None:
        self.root_seed = root_seed
        self.cache: dict[Path, SceneWorld] = {}

    def of(self, scene_dir: Path) -> SceneWorld:
        if scene_dir not in self.cache:
            self.cache[scene_dir] = SceneWorld.load(scene_dir, self.root_seed)
        return self.cache[scene_dir]


def run_method(method: Method, eps: evaluator.SplitEpisodes, rows: Sequence[Mapping[str, Any]], worlds: Worlds,
               *, p: MetricParams, task: TaskParams, log_dir: Path | None = None,
               time_limit_s: float | None = None,
               progress: Callable[[str, int, int], None] | None = None) -> MethodRun:
    """Run one method on ``rows`` (public episode rows of ``eps``) in the high-level env."""
    run = MethodRun(method)
    start = time.perf_counter()
    agent = None
    work = None
    if method.argv is not None:
        work = Path(tempfile.mkdtemp(prefix=f"evoworld-{method.name}-"))
        agent = AgentProcess(method.argv, work, max_line_bytes=p.max_line_bytes)
    limit_s = p.agent_time_limit_s if time_limit_s is None else float(time_limit_s)
    try:
        for i, pub in enumerate(rows):
            priv = eps.private[pub["episode_id"]]
            env = HighLevelEnv(worlds.of(eps.scene_of[pub["episode_id"]]), pub, priv, p, task)
            if agent is None:
                failure = run_oracle_episode(env, priv)
            else:
                hist = [eps.history[e] for e in pub.get("history_evidence_ids") or [] if e in eps.history]
                failure = evaluator.run_episode(env, agent, hist, limit_s)
            run.records[pub["episode_id"]] = _record(env, pub, priv, failure)
            if progress is not None:
                progress(method.name, i + 1, len(rows))
    finally:
        if agent is not None:
            agent.stop()
        if work is not None:
            shutil.rmtree(work, ignore_errors=True)
    run.seconds = time.perf_counter() - start
    if log_dir is not None:
        text = "".join(json.dumps(_jsonable(run.records[r["episode_id"]]), sort_keys=True) + "\n" for r in rows)
        parquet_io.atomic_write_text(log_dir / method.name / "episodes.jsonl", text)
    return run


#: Failures that mean the project's own agent broke, not that it searched and missed.
AGENT_BROKE = ("agent_exited", "protocol_error")


def require_agent_ran(run: MethodRun, log: Path) -> None:
    """Refuse a report in which one of the project's own agents crashed: its SR would read as
    a search result (every episode a failure) when it is a bug or a broken setup."""
    failures = ((e, str(r.get("failure") or "")) for e, r in run.records.items())
    broke = [(e, f) for e, f in failures if f.startswith(AGENT_BROKE)]
    if broke:
        msg = describe(f"the {run.method.name} agent crashed instead of searching", file=log,
                       record=broke[0][0], expected="episodes that end in STOP, NOT_FOUND or a budget",
                       found=f"{len(broke)} of {len(run.records)} episodes: {broke[0][1][:400]}",
                       fix="fix the cause named in the agent's stderr and rerun")
        raise EvaluationError(msg)


def summarize_run(run: MethodRun, eps: evaluator.SplitEpisodes, rows: Sequence[Mapping[str, Any]],
                  p: MetricParams, split: str) -> dict[str, Any]:
    """Navigation metrics overall and per stratum (protocol, world variant, staleness,
    transition class, mobility, split) plus the calibration of reported beliefs."""
    rows = [r for r in rows if r["episode_id"] in run.records]
    recs = [run.records[r["episode_id"]] for r in rows]
    outcomes = [NavOutcome(**{k: rec[k] for k in NavOutcome.__dataclass_fields__}) for rec in recs]
    cols = metrics.navigation_columns(outcomes)
    sub = evaluator.SplitEpisodes(list(rows), eps.private, eps.scene_of, eps.history)
    summ = metrics.summarize(cols, metrics.NAV_METRICS, [r["query_id"] for r in rows],
                             evaluator.strata_labels(sub, p, protocol=True), p, seed_key=f"SOLV|{split}|{run.method.name}")
    failures: dict[str, int] = {}
    for rec in recs:
        if rec["failure"]:
            kind = rec["failure"].split(":", 1)[0]
            failures[kind] = failures.get(kind, 0) + 1
    ends: dict[str, int] = {}
    for rec in recs:
        ends[rec["end_reason"]] = ends.get(rec["end_reason"], 0) + 1
    beliefs = evaluator.belief_update_summary(rows, run.records, p, split) if run.method.argv else {}
    return {"method": run.method.name, "label": run.method.label, "kind": run.method.kind,
            "ranked": run.method.ranked, "episodes": len(rows), "seconds": round(run.seconds, 2),
            "agent_failures": failures, "end_reasons": dict(sorted(ends.items())), **summ.to_dict(),
            "beliefs": beliefs}


# ---------------------------------------------------------------------------------------
# The oracle gate
# ---------------------------------------------------------------------------------------


def oracle_gate(build_dir: str | Path, splits: Sequence[str], *, root_seed: int, p: MetricParams,
                task: TaskParams, families: Sequence[str] = ORACLE_FAMILIES, limit: int | None = None,
                split_limits: Mapping[str, int | None] | None = None,
                log_dir: Path | None = None) -> dict[str, Any]:
    """Run the oracle diagnostic on every retained episode of ``families`` in ``splits``
    (``limit``, or per split ``split_limits[split]``: a deterministic paired sample per
    protocol instead). ``passed`` iff it solves all of them; failures are listed with the
    environment's stop checks."""
    worlds = Worlds(root_seed)
    method = Method(ORACLE, ORACLE_LABEL, "diagnostic", None, ranked=False)
    per_split, failures, total, solved, seconds = {}, [], 0, 0, 0.0
    for split in splits:
        eps = evaluator.load_episodes(build_dir, split, families, with_history=False)
        n = (split_limits or {}).get(split, limit)
        rows = paired_sample(eps.public, n)
        if not rows:
            continue
        run = run_method(method, eps, rows, worlds, p=p, task=task,
                         log_dir=None if log_dir is None else log_dir / split)
        seconds += run.seconds
        n_ok = sum(1 for r in run.records.values() if r["success"])
        per_split[split] = {"episodes": len(rows), "solved": n_ok, "retained": len(eps.public),
                            "sampled_per_protocol": n,
                            "by_protocol": _count_by(run.records.values(), "task_type")}
        total += len(rows)
        solved += n_ok
        for rec in run.records.values():
            if not rec["success"]:
                failures.append({"episode_id": rec["episode_id"], "split": split, "task_type": rec["task_type"],
                                 "world_variant": rec["world_variant"], "end_reason": rec["end_reason"],
                                 "stop_checks": rec["stop_checks"]})
    sampled = {s: d["sampled_per_protocol"] for s, d in per_split.items() if d["sampled_per_protocol"]}
    return {"method": ORACLE, "label": ORACLE_LABEL, "families": list(families), "splits": list(splits),
            "sampled_per_protocol": sampled or None, "episodes": total, "solved": solved,
            "share_solved": (solved / total) if total else None, "passed": total > 0 and solved == total,
            "seconds": round(seconds, 2), "per_split": per_split,
            "failures": sorted(failures, key=lambda f: f["episode_id"])}


def _count_by(records, key: str) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    for r in records:
        d = out.setdefault(str(r[key]), {"episodes": 0, "solved": 0})
        d["episodes"] += 1
        d["solved"] += int(bool(r["success"]))
    return dict(sorted(out.items()))


# ---------------------------------------------------------------------------------------
# Prediction table (P track, through the evaluator's scorer)
# ---------------------------------------------------------------------------------------


class _ModelPredictor:
    """Adapter: anything with ``predict(episode, history)`` (the reference belief model)."""

    def __init__(self, name: str, model: Any) -> None:
        self.name = name
        self.model = model

    def predict(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]]) -> dict[str, float]:
        return self.model.predict(dict(episode), list(history))


def prediction_table(build_dir: str | Path, split: str, models: Mapping[str, Path], work: Path) -> dict[str, Any]:
    """Top-1 (%), MRR, NLL, ECE, Brier per predictor on the split's P episodes, scored by
    :func:`evaluator.evaluate_predictions`; also on the changed-only subset (the target is
    not where it was last seen: within- or cross-region transitions) and per world variant."""
    p = MetricParams.from_manifest()
    pe = evaluator.p_episodes(build_dir, split)
    labels = {r["episode_id"]: pe.episodes.private[r["episode_id"]] for r in pe.episodes.public}
    entries: list[tuple[str, str, Any]] = []
    for name in predictors.PREDICTORS:
        if name in models:
            entries.append((name, predictors.DISPLAY[name], predictors.load_model(models[name])))
    if "reference" in models:
        belief = importlib.import_module("evoworld_build.belief")
        entries.append(("reference", "Reference belief", _ModelPredictor("reference",
                                                                         belief.BeliefModel.load(models["reference"]))))
    rows = []
    for name, label, model in entries:
        path = _write_predictions(model, build_dir, split, work / "predictions" / f"{name}.parquet")
        res = evaluator.evaluate_predictions(build_dir, split, path, out_dir=work / "scores" / name, params=p)
        per_ep = [json.loads(x) for x in (work / "scores" / name / "episodes.jsonl").read_text().splitlines()]
        changed = [e for e in per_ep if labels[e["episode_id"]]["transition_class"] in CHANGED]
        row = {"predictor": name, "label": label, **_pmetrics(res["overall"]),
               "changed_only": _mean_pmetrics(changed),
               "by_world": {v: _pmetrics(res["strata"].get("world_variant", {}).get(v, {})) for v in VARIANTS}}
        rows.append(row)
    return {"split": split, "episodes": len(pe.ids),
            "changed_only_episodes": sum(1 for e in labels.values() if e["transition_class"] in CHANGED),
            "rows": rows}


# ---------------------------------------------------------------------------------------
# Leave-one-scene-out prediction table
# ---------------------------------------------------------------------------------------

LOSO_MIN_SCENES = 2


def loso_fit(train_scene_dirs: Sequence[Path], models_dir: Path,
             names: Sequence[str] | None = None) -> dict[str, predictors.Predictor]:
    """Every baseline predictor fitted on the public train split of ``train_scene_dirs`` only
    (the held-out scene is not among them and none of its files is opened)."""
    out = {}
    for name in names or list(predictors.PREDICTORS):
        model = predictors.predictor_class(name).fit_dirs(list(train_scene_dirs))
        model.save(models_dir / f"{name}.json")
        out[name] = model
    return out


def loso_prediction_table(build_dir: str | Path, split: str, work: Path,
                          names: Sequence[str] | None = None) -> dict[str, Any]:
    """Leave-one-scene-out current-state prediction (the paper's tab:predictors, LOSO columns).

    For each scene of the build folder in turn, every predictor is fitted on the **other**
    scenes' public train split and scored on the held-out scene's ``split`` P episodes by
    the evaluator's P-track scorer; Top-1 (%), MRR and NLL are pooled over all held-out
    episodes (and over the changed-only subset). What transfers: state ids are per-scene
    keyed hashes and the public tree holds no per-state attribute (receptacle category,
    room), so the scene-keyed count tables (Object Frequency, Time Frequency, Markov,
    Instance Hotspot) have no entry for a held-out scene and reduce to their smoothing
    (uniform) there; Last Seen needs no fit; History Role transfers through the target
    category and each candidate's role in the episode's own public history. With fewer
    than two scenes the table says so (``available: False``) and holds no rows. At most
    ``loso_max_heldout_scenes`` (manifest) scenes are held out, spread over the list.
    """
    scenes = predictors.public_scene_dirs(build_dir)
    if len(scenes) < LOSO_MIN_SCENES:
        return {"available": False, "scenes": [d.name for d in scenes],
                "reason": f"LOSO needs >= {LOSO_MIN_SCENES} scenes in the build folder; {Path(build_dir)} holds "
                          f"{len(scenes)} ({', '.join(d.name for d in scenes)}). Build more scenes into the same "
                          "--out folder and pass that folder as --build."}
    p = MetricParams.from_manifest()
    names = list(names or predictors.PREDICTORS)
    pooled: dict[str, list[dict[str, Any]]] = {n: [] for n in names}
    per_scene: dict[str, dict[str, Any]] = {}
    cap = int(manifest_params.value(predictors.MANIFEST, "loso_max_heldout_scenes"))
    step = len(scenes) / min(cap, len(scenes))
    held_out = [scenes[min(len(scenes) - 1, int(i * step))] for i in range(min(cap, len(scenes)))]
    for held in held_out:
        others = [d for d in scenes if d != held]
        base = work / "loso" / held.name
        models = loso_fit(others, base / "models", names)
        pe = evaluator.p_episodes(held, split)
        labels = {r["episode_id"]: pe.episodes.private[r["episode_id"]]["transition_class"]
                  for r in pe.episodes.public}
        per_scene[held.name] = {"fitted_on": [d.name for d in others], "episodes": len(pe.ids), "predictors": {}}
        for name in names:
            path = _write_predictions(models[name], held, split, base / "predictions" / f"{name}.parquet")
            evaluator.evaluate_predictions(held, split, path, out_dir=base / "scores" / name, params=p)
            per_ep = [json.loads(x) for x in (base / "scores" / name / "episodes.jsonl").read_text().splitlines()]
            for e in per_ep:
                e["changed"] = labels[e["episode_id"]] in CHANGED
            pooled[name].extend(per_ep)
            per_scene[held.name]["predictors"][name] = _mean_pmetrics(per_ep)
    rows = [{"predictor": n, "label": predictors.DISPLAY[n], **_mean_pmetrics(pooled[n]),
             "changed_only": _mean_pmetrics([e for e in pooled[n] if e["changed"]]),
             "transfers": n in LOSO_TRANSFERS}
            for n in names]
    return {"available": True, "split": split, "scenes": [d.name for d in scenes],
            "held_out": [d.name for d in held_out],
            "episodes": len(next(iter(pooled.values()))) if pooled else 0,
            "changed_only_episodes": sum(1 for e in next(iter(pooled.values()), []) if e["changed"]),
            "per_scene": per_scene, "rows": rows}


#: Predictors whose fitted tables carry over to an unseen scene (the others are keyed by
#: scene-specific household / object / state ids; Last Seen and Uniform need no fit).
LOSO_TRANSFERS = ("uniform", "last_seen", "history_role")


def _write_predictions(model: Any, build_dir: str | Path, split: str, path: Path) -> Path:
    import pyarrow as pa

    data = predictors.load_public(build_dir, split, ("P",))
    cols = predictors.prediction_rows(model, data)
    table = pa.table({"episode_id": pa.array(cols["episode_id"], pa.string()),
                      "state_id": pa.array(cols["state_id"], pa.string()),
                      "probability": pa.array(cols["probability"], pa.float64())})
    parquet_io.write_table(table, path, schema="submission_prediction", tree="public")
    return path


def _val(res: Mapping[str, Any], key: str) -> float | None:
    v = res.get(key) or {}
    return v.get("value") if isinstance(v, Mapping) else None


def _pmetrics(res: Mapping[str, Any]) -> dict[str, Any]:
    top1 = _val(res, "Top-1")
    return {"n": (res.get("_episodes") or {}).get("value", 0), "top1_pct": None if top1 is None else 100.0 * top1,
            "mrr": _val(res, "MRR"), "nll": _val(res, "NLL"), "ece": _val(res, "ECE"), "brier": _val(res, "Brier"),
            "rank": _val(res, "True-state rank")}


def _mean_pmetrics(per_ep: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    if not per_ep:
        return {"n": 0, "top1_pct": None, "mrr": None, "nll": None}
    return {"n": len(per_ep), "top1_pct": 100.0 * float(np.mean([e["top1"] for e in per_ep])),
            "mrr": float(np.mean([e["mrr"] for e in per_ep])), "nll": float(np.mean([e["nll"] for e in per_ep]))}


# ---------------------------------------------------------------------------------------
# Paired-world and evidence-update tables
# ---------------------------------------------------------------------------------------


def _stratum(summary: Mapping[str, Any], family: str, value: str, metric: str) -> float | None:
    return _val(summary.get("strata", {}).get(family, {}).get(value, {}), metric)


#: Gains are measured over the first of these methods that ran.
GAIN_REFERENCES = ("planner_last_seen", "last_seen")


def _gain_reference(items: Sequence[Any], name: Callable[[Any], str]) -> Any:
    """The item (summary or run) of the Last Seen method gains are measured against, or None."""
    return next((x for ref in GAIN_REFERENCES for x in items if name(x) == ref), None)


def paired_world_table(summaries: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """SR (%) per method in static / routine / random worlds and the routine gain over Last
    Seen (run through the shared planner when it ran, as in the paper, else the fixed-order
    Last Seen agent; ``gain_reference`` names which)."""
    rows = []
    last = _gain_reference(summaries, lambda s: s["method"])
    last_routine = None if last is None else _stratum(last, "world_variant", "routine", "SR")
    for s in summaries:
        sr = {v: _stratum(s, "world_variant", v, "SR") for v in VARIANTS}
        n = {v: (s.get("strata", {}).get("world_variant", {}).get(v, {}).get("_episodes") or {}).get("value", 0)
             for v in VARIANTS}
        gain = None
        if s is not last and sr["routine"] is not None and last_routine is not None:
            gain = 100.0 * (sr["routine"] - last_routine)
        rows.append({"method": s["method"], "label": s["label"], "ranked": s["ranked"],
                     **{f"{v}_sr_pct": None if sr[v] is None else 100.0 * sr[v] for v in VARIANTS},
                     **{f"{v}_n": n[v] for v in VARIANTS}, "routine_gain_over_last_seen_pts": gain})
    return {"rows": rows, "gain_reference": None if last is None else last["method"]}


def paired_gains(runs: Sequence[MethodRun], p: MetricParams, *, seed_key: str, root_seed: int = 0) -> dict[str, Any]:
    """Each method's SR gain over Last Seen (points) per world, and its routine gain minus its
    random gain (the paper's contrast), with paired percentile bootstrap intervals (see
    :func:`gain_table`). Gains over the shared-planner Last Seen when it ran. The bootstrap
    root defaults to 0, as in :func:`metrics.summarize`: intervals that go into a public card
    never depend on a release's secret seed."""
    base = _gain_reference(runs, lambda r: r.method.name)
    if base is None:
        return {"rows": [], "gain_reference": None}
    others = [(r.method.name, r.method.label, successes(r.records.values()))
              for r in runs if r is not base and r.method.ranked]
    return gain_table(successes(base.records.values()), others, p, base.method.name,
                      seeding.rng(root_seed, "bootstrap", seed_key))


def successes(records: Iterable[Mapping[str, Any]], cluster: Any = None) -> dict[tuple[Any, str], float]:
    """{(query, world variant): 1.0 or 0.0} of a method's episode records. ``cluster`` (e.g. a
    household) prefixes the query, so that records of several builds can be pooled."""
    return {((cluster, rec["query_id"]) if cluster is not None else rec["query_id"], rec["world_variant"]):
            float(bool(rec["success"])) for rec in records}


def gain_table(base: Mapping[tuple[Any, str], float], others: Sequence[tuple[str, str, Mapping[tuple[Any, str], float]]],
               p: MetricParams, base_name: str, g: np.random.Generator) -> dict[str, Any]:
    """Gain of each of ``others`` (name, label, successes) over ``base`` per world, and the
    routine-minus-random contrast. Every resample draws the same queries for both methods, so
    the interval is that of the difference, not of two independent SRs. Resampling unit: the
    query (its three paired episodes move together)."""
    queries = sorted({q for q, _ in base})
    n_boot = int(p.bootstrap_resamples) if len(queries) > 1 else 0
    weights = metrics.cluster_weights(len(queries), n_boot, g) if n_boot else np.zeros((0, len(queries)))
    alpha = (1.0 - p.bootstrap_confidence) / 2.0
    rows = []
    for name, label, m in others:
        diff = np.zeros((len(queries), len(VARIANTS)))
        count = np.zeros_like(diff)
        for i, q in enumerate(queries):
            for j, v in enumerate(VARIANTS):
                if (q, v) in base and (q, v) in m:
                    diff[i, j], count[i, j] = m[q, v] - base[q, v], 1.0
        with np.errstate(invalid="ignore", divide="ignore"):
            point = 100.0 * diff.sum(axis=0) / count.sum(axis=0)
            boot = 100.0 * (weights @ diff) / (weights @ count)
        row = {"method": name, "label": label}
        for j, v in enumerate(VARIANTS):
            row[v] = {"value": None if not np.isfinite(point[j]) else float(point[j]),
                      "ci": metrics.percentile_ci(boot[:, j], alpha)}
        contrast = point[1] - point[2]
        row["routine_minus_random"] = {"value": None if not np.isfinite(contrast) else float(contrast),
                                       "ci": metrics.percentile_ci(boot[:, 1] - boot[:, 2], alpha)}
        rows.append(row)
    return {"rows": rows, "gain_reference": base_name, "queries": len(queries),
            "confidence": p.bootstrap_confidence, "resamples": n_boot}


def evidence_update_table(summaries: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Belief quality after each update (rank, Top-1 %, NLL, ECE) and SR per update rule."""
    by = {s["method"]: s for s in summaries}
    rows = []
    for variant, label in EVIDENCE_RULES.items():
        s = by.get(f"reference_{variant}")
        if s is None:
            continue
        b = s.get("beliefs") or {}
        after = (b.get("strata", {}).get("update", {}).get("after_update")) or {}
        src = after if after else (b.get("overall") or {})
        top1 = _val(src, "Top-1")
        sr = _val(s["overall"], "SR")
        rows.append({"rule": variant, "label": label, "beliefs_scored": (src.get("_episodes") or {}).get("value", 0),
                     "scored_on": "after_update" if after else "all reported beliefs",
                     "rank": _val(src, "True-state rank"), "top1_pct": None if top1 is None else 100.0 * top1,
                     "nll": _val(src, "NLL"), "ece": _val(src, "ECE"),
                     "sr_pct": None if sr is None else 100.0 * sr, "episodes": s["episodes"]})
    return {"rows": rows}


def protocol_table(summaries: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """SR and SPL per method and protocol, and per stratum family value (SR only)."""
    out = []
    for s in summaries:
        row = {"method": s["method"], "label": s["label"], "ranked": s["ranked"],
               "overall": {"sr": _val(s["overall"], "SR"), "spl": _val(s["overall"], "SPL"),
                           "n": s["episodes"]},
               "strata": {fam: {v: {"sr": _val(r, "SR"), "spl": _val(r, "SPL"),
                                    "n": (r.get("_episodes") or {}).get("value", 0)}
                                for v, r in vals.items()}
                          for fam, vals in s.get("strata", {}).items()}}
        out.append(row)
    return {"rows": out}


# ---------------------------------------------------------------------------------------
# Everything
# ---------------------------------------------------------------------------------------


def validate(build_dir: str | Path, out_dir: str | Path, *, split: str = "test", limit: int | None = None,
             root_seed: int | None = None, oracle_splits: Sequence[str] | None = None,
             oracle_limit: int | None = None, oracle_split_limits: Mapping[str, int | None] | None = None,
             methods: Sequence[str] | None = None, agents: bool = True,
             predictions: bool = True, with_reference: bool = True, time_limit_s: float | None = None,
             on_gate: Callable[[dict[str, Any]], None] | None = None,
             echo: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """The solvability gate, the scores and the tables; writes ``out_dir/solvability.{json,md}``.

    Parameters
    ----------
    build_dir : a build (``OUT`` or ``OUT/<scene>``).
    split : split the agents and the prediction table are scored on (predictors are always
        fitted on the public train split).
    limit : agents run on this many episodes per protocol (whole paired groups); None: all.
    oracle_splits : splits the oracle gate covers (default: every split).
    oracle_limit : oracle on a paired sample per protocol instead of every episode.
    oracle_split_limits : per-split override of ``oracle_limit`` (None: every episode).
    methods : names of the methods to run (default: all available).
    on_gate : called with the gate result before anything else reads the build's episodes
        (build-scene takes its invalid simulator episodes out there, so the scores and tables
        cover the retained episodes only).
    Returns the report; ``report["gate"]["passed"]`` says whether the oracle solved every
    episode it ran on.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    p, task = MetricParams.from_manifest(), TaskParams.from_manifest()
    seed = evaluator.dev_root_seed() if root_seed is None else int(root_seed)
    if split not in evaluator.SPLITS:
        msg = describe("unknown split", field="--split", expected=list(evaluator.SPLITS), found=split)
        raise UsageError(msg)
    start = time.perf_counter()
    echo("oracle gate (Oracle Current State diagnostic) ...")
    gate = oracle_gate(build_dir, list(oracle_splits or evaluator.SPLITS), root_seed=seed, p=p, task=task,
                       limit=oracle_limit, split_limits=oracle_split_limits, log_dir=out / "runs" / "gate")
    echo(f"  solved {gate['solved']} of {gate['episodes']} in {gate['seconds']} s")
    if on_gate is not None:
        on_gate(gate)
    report: dict[str, Any] = {"build": str(build_dir), "split": split, "gate": gate,
                              "reference_available": reference_available(), "methods": [], "tables": {}}
    models: dict[str, Path] = {}
    if agents or predictions:
        echo("fitting baselines from the public train split ...")
        models = fit_models(build_dir, out / "models", with_reference=with_reference)
        report["models"] = {k: str(v) for k, v in models.items()}
    if predictions:
        echo("prediction table ...")
        report["tables"]["prediction"] = prediction_table(build_dir, split, models, out)
        echo("leave-one-scene-out prediction table ...")
        report["tables"]["prediction_loso"] = loso_prediction_table(build_dir, split, out)
    summaries: list[dict[str, Any]] = []
    if agents:
        eps = evaluator.load_episodes(build_dir, split, AGENT_FAMILIES)
        rows = paired_sample(eps.public, limit)
        if not rows:
            msg = describe("split has no navigation episodes to score agents on", file=build_dir, record=split,
                           expected="N1-N5 episodes", found="none", fix="choose another --split")
            raise EvaluationError(msg)
        worlds = Worlds(seed)
        oracle = Method(ORACLE, ORACLE_LABEL, "diagnostic", None, ranked=False)
        runs = []
        for m in [*build_methods(models, include=methods), oracle]:
            echo(f"  {m.name} on {len(rows)} episodes ...")
            run = run_method(m, eps, rows, worlds, p=p, task=task, log_dir=out / "runs" / split,
                             time_limit_s=time_limit_s)
            require_agent_ran(run, out / "runs" / split / m.name / "episodes.jsonl")
            runs.append(run)
            summaries.append(summarize_run(run, eps, rows, p, split))
        report["sample"] = {"per_protocol": limit, "episodes": len(rows),
                            "queries": len({r["query_id"] for r in rows}),
                            "by_protocol": {k: sum(1 for r in rows if r["task_type"] == k)
                                            for k in sorted({r["task_type"] for r in rows})}}
        report["methods"] = summaries
        report["tables"]["paired_worlds"] = paired_world_table(summaries)
        report["tables"]["paired_gains"] = paired_gains(runs, p, seed_key=f"GAINS|{split}")
        report["tables"]["evidence_update"] = evidence_update_table(summaries)
        report["tables"]["protocols"] = protocol_table(summaries)
        ref = next((s for s in summaries if s["method"] == "reference"), None)
        report["reference_share_solved"] = None if ref is None else _val(ref["overall"], "SR")
    report["seconds"] = round(time.perf_counter() - start, 2)
    parquet_io.atomic_write_json(out / "solvability.json", _jsonable(report))
    parquet_io.atomic_write_text(out / "solvability.md", format_report(report))
    return report


BUILD_METHODS = ("last_seen", "planner_last_seen", "reference")


def build_report_section(scene_dir: str | Path, *, root_seed: int, split: str = "test",
                         oracle_splits: Sequence[str] = ("test",), limit: int | None = None,
                         methods: Sequence[str] = BUILD_METHODS,
                         echo: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """The ``solvability`` section of ``build_report.json`` (post-build step of build-scene).

    Runs :func:`validate` into ``scene_dir/solvability`` (private: next to ``private/``):
    the oracle on every retained episode of ``oracle_splits`` and on a paired sample of
    ``limit`` per protocol of the other splits, Last Seen and the reference
    agent (when available) on ``limit`` episodes per protocol of ``split`` (default from
    the manifest), and the prediction table. Returns the compact section: gate, share the
    reference agent solves, paired-world SR and SR per protocol of each method.
    """
    scene_dir = Path(scene_dir)
    out = scene_dir / "solvability"
    have = set(predictors.PREDICTORS)
    if reference_available():
        have |= {"reference", *(f"reference_{v}" for v in REFERENCE_VARIANTS if v != "full"),
                 *(f"planner_{n}" for n in PLANNER_PRIORS)}
    chosen = [m for m in methods if m in have]
    sample = gate_sample_default() if limit is None else limit
    removed: dict[str, int] = {}
    rep = validate(scene_dir, out, split=split, limit=sample, root_seed=root_seed,
                   oracle_split_limits={s: (None if s in oracle_splits else sample) for s in evaluator.SPLITS},
                   methods=chosen,
                   with_reference="reference" in chosen or any(m.startswith("reference_") for m in chosen),
                   on_gate=lambda gate: removed.update(exclude_unsolvable(scene_dir, gate) or {}), echo=echo)
    g = rep["gate"]
    gate_row = {"passed": g["passed"], "solved": g["solved"], "episodes": g["episodes"], "scope": _scope(g),
                "families": g["families"], "failures": len(g["failures"]), "oracle": ORACLE_LABEL}
    if removed:  # the gate passes on what the build retains
        gate_row.update(passed=True, episodes=g["episodes"] - removed["unsolvable_removed"], **removed)
    section: dict[str, Any] = {
        "gate": gate_row,
        "reference_available": rep["reference_available"], "reference_share_solved": rep.get("reference_share_solved"),
        "sample": rep.get("sample"), "paired_worlds": rep["tables"].get("paired_worlds", {}).get("rows", []),
        "paired_gains": rep["tables"].get("paired_gains", {}),
        "sr_by_protocol": {r["method"]: {k: v["sr"] for k, v in r["strata"].get("protocol", {}).items()}
                           for r in rep["tables"].get("protocols", {}).get("rows", [])},
        "sr_by_stratum": {r["method"]: {fam: {k: v["sr"] for k, v in vals.items()}
                                        for fam, vals in r["strata"].items() if fam != "protocol"}
                          for r in rep["tables"].get("protocols", {}).get("rows", [])},
        "prediction": [{k: r[k] for k in ("predictor", "top1_pct", "mrr", "nll")}
                       for r in rep["tables"].get("prediction", {}).get("rows", [])],
        "seconds": rep["seconds"], "report": str(out / "solvability.json")}
    return _jsonable(section)


def exclude_unsolvable(scene_dir: str | Path, gate: Mapping[str, Any]) -> dict[str, int] | None:
    """Take a build's invalid simulator episodes out, as a release does.

    When the gate's unsolved episodes are at most ``oracle_unsolvable_max_share`` of those it
    checked, their pair groups are dropped from the published shards (public and private);
    returns ``{"unsolvable_removed", "episodes_removed"}``, or ``{}`` when the gate passed.
    Otherwise nothing changes and it returns None: :func:`require_build_section` fails the build.
    """
    from . import release

    bad = release.unsolvable_to_exclude(gate, float(release.release_params()["oracle_unsolvable_max_share"]))
    if not bad:
        return None if bad is None else {}
    excluded = release.unsolvable_exclusions([Path(scene_dir)], set(bad))
    release.drop_episodes(Path(scene_dir), set(excluded))
    return {"unsolvable_removed": len(bad), "episodes_removed": len(excluded)}


def require_build_section(section: Mapping[str, Any]) -> None:
    """Raise :class:`AuditError` when a build report's solvability gate failed (build exit 1)."""
    g = section["gate"]
    if g["passed"]:
        return
    msg = describe(f"solvability gate failed: the oracle solved {g['solved']} of {g['episodes']} retained episodes "
                   f"({g['scope']})", file=section["report"], field="gate.failures",
                   expected="every retained episode solved by Oracle Current State",
                   found=f"{g['failures']} unsolved episodes",
                   fix="see the failures in the report; an episode no oracle can solve through the agent's "
                       "actions is a build bug")
    raise AuditError(msg)


def require_gate(report: Mapping[str, Any], out_dir: str | Path) -> None:
    """Raise :class:`AuditError` when the oracle failed an episode (CLI exit 1)."""
    gate = report["gate"]
    if gate["passed"]:
        return
    first = gate["failures"][0] if gate["failures"] else {}
    msg = describe(f"solvability gate failed: the oracle solved {gate['solved']} of {gate['episodes']} retained "
                   "episodes", file=Path(out_dir) / "solvability.json", record=first.get("episode_id"),
                   field="end_reason", expected="every retained episode solved by Oracle Current State",
                   found=f"{len(gate['failures'])} failures, first: {first.get('task_type')} "
                         f"{first.get('end_reason')} {json.dumps(_jsonable(first.get('stop_checks')))}",
                   fix="see gate.failures in the report; an unsolvable episode is a build bug")
    raise AuditError(msg)


# ---------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------


def _f(v: Any, nd: int = 2) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def paired_gains_lines(pg: Mapping[str, Any]) -> list[str]:
    """Markdown table of :func:`paired_gains` (none without rows)."""
    if not pg.get("rows"):
        return []
    pct = f"{100 * pg['confidence']:.0f}%"
    lines = [f"Gain over {pg['gain_reference']} (SR points) with {pct} paired bootstrap intervals over the "
             f"{pg['queries']} queries ({pg['resamples']} resamples); the paper's pattern is a routine gain well "
             "above the random gain, i.e. a routine-minus-random interval above 0.", "",
             "| method | static | routine | random | routine - random |", "|---|---|---|---|---|"]
    for r in pg["rows"]:
        cells = " | ".join(format_gain(r[k]) for k in (*VARIANTS, "routine_minus_random"))
        lines.append(f"| {r['label']} | {cells} |")
    return [*lines, ""]


def format_gain(x: Mapping[str, Any]) -> str:
    if x["value"] is None:
        return "n/a"
    ci = x.get("ci")
    return f"{x['value']:+.1f}" + ("" if not ci else f" [{ci[0]:+.1f}, {ci[1]:+.1f}]")


def _scope(gate: Mapping[str, Any]) -> str:
    """'every retained episode' or which splits were sampled how."""
    sampled = gate.get("sampled_per_protocol") or {}
    if not sampled:
        return "every retained episode"
    full = [s for s in gate["splits"] if s not in sampled]
    parts = [f"every retained {', '.join(full)} episode"] if full else []
    parts += [f"a paired sample of {n} per protocol of {s}" for s, n in sorted(sampled.items())]
    return "; ".join(parts)


def format_report(report: Mapping[str, Any]) -> str:
    g = report["gate"]
    lines = ["# Solvability and validation tables", "",
             f"Build: `{report['build']}`; agents and predictions scored on split `{report['split']}`; predictors "
             "fitted on the public train split only.", "",
             "## Solvability gate", "",
             f"{ORACLE_LABEL}: solved **{g['solved']} of {g['episodes']}** retained episodes "
             f"({', '.join(g['families'])}; splits {', '.join(g['splits'])}"
             + f"; {_scope(g)}"
             + f"). Gate **{'passed' if g['passed'] else 'FAILED'}** ({g['seconds']} s).", ""]
    if g["failures"]:
        lines += ["| episode | split | protocol | world | end | checks |", "|---|---|---|---|---|---|"]
        for f in g["failures"][:30]:
            c = f.get("stop_checks") or {}
            checks = ", ".join(f"{k}={_f(v, 3)}" for k, v in sorted(c.items()) if k not in ("true_state",
                                                                                            "claimed_state"))
            lines.append(f"| {f['episode_id']} | {f['split']} | {f['task_type']} | {f['world_variant']} | "
                         f"{f['end_reason']} | {checks} |")
        lines.append("")
    t = report.get("tables", {})
    if "prediction" in t:
        pt = t["prediction"]
        lines += ["## Current-state prediction (P episodes)", "",
                  f"{pt['episodes']} P episodes of `{pt['split']}` ({pt['changed_only_episodes']} changed-only: the "
                  "target is not where it was last seen). Scored by the evaluator's P-track scorer; Top-1 in percent.",
                  "", "| predictor | Top-1 | MRR | NLL | ECE | changed-only Top-1 | MRR | NLL |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in pt["rows"]:
            c = r["changed_only"]
            lines.append(f"| {r['label']} | {_f(r['top1_pct'])} | {_f(r['mrr'], 4)} | {_f(r['nll'], 4)} | "
                         f"{_f(r['ece'], 3)} | {_f(c['top1_pct'])} | {_f(c['mrr'], 4)} | {_f(c['nll'], 4)} |")
        lines.append("")
    if "prediction_loso" in t:
        lines += format_loso(t["prediction_loso"], t.get("prediction"))
    if "paired_worlds" in t:
        s = report.get("sample", {})
        lines += ["## Paired worlds (navigation SR, %)", "",
                  f"Sample: {s.get('episodes')} episodes ({s.get('queries')} queries x 3 worlds; "
                  f"{json.dumps(s.get('by_protocol'))}).", "",
                  "| method | static SR | routine SR | random SR | routine gain over Last Seen |", "|---|---|---|---|---|"]
        for r in t["paired_worlds"]["rows"]:
            lines.append(f"| {r['label']} | {_f(r['static_sr_pct'])} | {_f(r['routine_sr_pct'])} | "
                         f"{_f(r['random_sr_pct'])} | {_f(r['routine_gain_over_last_seen_pts'])} |")
        lines.append("")
    lines += paired_gains_lines(t.get("paired_gains") or {})
    if "evidence_update" in t:
        rows = t["evidence_update"]["rows"]
        lines += ["## Evidence update rules (reference agent)", ""]
        if not rows and report.get("reference_available"):
            lines += ["Not run: no reference-agent variant was selected (--no-reference or --methods).", ""]
        elif not rows:
            lines += ["Not run: the reference agent (agents/reference.py, evoworld_build.belief) is not available.",
                      ""]
        else:
            lines += ["Beliefs the agent reported after each update, scored against the true state at that moment.",
                      "", "| update rule | rank | Top-1 | NLL | ECE | SR | beliefs |", "|---|---|---|---|---|---|---|"]
            for r in rows:
                lines.append(f"| {r['label']} | {_f(r['rank'])} | {_f(r['top1_pct'])} | {_f(r['nll'], 3)} | "
                             f"{_f(r['ece'], 3)} | {_f(r['sr_pct'])} | {r['beliefs_scored']} |")
            lines.append("")
    if "protocols" in t:
        protos = sorted({v for r in t["protocols"]["rows"] for v in r["strata"].get("protocol", {})})
        lines += ["## Per protocol (SR %, SPL)", "", "| method | overall | " + " | ".join(protos) + " |",
                  "|---|---|" + "---|" * len(protos)]
        for r in t["protocols"]["rows"]:
            cells = [f"{_f(100 * x['sr'] if x['sr'] is not None else None)} / {_f(x['spl'])}"
                     for x in [r["overall"], *[r["strata"].get("protocol", {}).get(pp, {"sr": None, "spl": None})
                                               for pp in protos]]]
            lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
        lines.append("")
        fams = ("staleness", "transition_class", "mobility")
        for fam in fams:
            vals = sorted({v for r in t["protocols"]["rows"] for v in r["strata"].get(fam, {})})
            if not vals:
                continue
            lines += [f"SR (%) by {fam}:", "", "| method | " + " | ".join(vals) + " |", "|---|" + "---|" * len(vals)]
            for r in t["protocols"]["rows"]:
                st = r["strata"].get(fam, {})
                lines.append(f"| {r['label']} | " + " | ".join(
                    f"{_f(100 * st[v]['sr'] if v in st and st[v]['sr'] is not None else None)} (n={st.get(v, {}).get('n', 0)})"
                    for v in vals) + " |")
            lines.append("")
    if report.get("reference_share_solved") is not None:
        lines += [f"Share of sampled episodes the reference agent solves: "
                  f"{100 * report['reference_share_solved']:.2f}%.", ""]
    elif not report.get("reference_available"):
        lines += ["The reference agent is not available in this checkout; only baselines were run.", ""]
    lines += ["The Oracle Current State row is a diagnostic: it reads the private true state, which no agent "
              "gets, and measures what remains of perception and navigation error; it is excluded from rankings.", ""]
    return "\n".join(lines)


def format_loso(loso: Mapping[str, Any], temporal: Mapping[str, Any] | None) -> list[str]:
    """Markdown of the Temporal vs LOSO prediction table (the paper's tab:predictors)."""
    lines = ["## Current-state prediction: Temporal vs leave-one-scene-out", ""]
    if not loso.get("available"):
        return [*lines, f"LOSO not computed: {loso['reason']}", ""]
    temp = {r["predictor"]: r for r in (temporal or {}).get("rows", [])}
    held = loso.get("held_out", loso["scenes"])
    lines += [f"LOSO: {len(held)} of {len(loso['scenes'])} scenes ({', '.join(held)}) held out in turn, predictors "
              f"fitted on all the other scenes' public train split, scored on the held-out scene's `{loso['split']}` P "
              f"episodes ({loso['episodes']} in all, {loso['changed_only_episodes']} changed-only). State ids are "
              "per-scene keyed hashes and the public tree has no per-state attribute, so only Uniform, Last Seen "
              "and History Role (target category x the candidate's role in its own public history) carry over; "
              "the scene-keyed count tables reduce to uniform on an unseen scene (marked *). Top-1 in percent.", "",
              "| predictor | Temporal Top-1 | MRR | NLL | LOSO Top-1 | MRR | NLL |", "|---|---|---|---|---|---|---|"]
    for r in loso["rows"]:
        tr = temp.get(r["predictor"], {})
        mark = "" if r["transfers"] else " *"
        lines.append(f"| {r['label']}{mark} | {_f(tr.get('top1_pct'))} | {_f(tr.get('mrr'), 4)} | "
                     f"{_f(tr.get('nll'), 4)} | {_f(r['top1_pct'])} | {_f(r['mrr'], 4)} | {_f(r['nll'], 4)} |")
    lines.append("")
    return lines


def card_section(report: Mapping[str, Any]) -> list[str]:
    """Dataset-card lines (Markdown) summarizing a solvability report (aggregates only)."""
    g = report["gate"]
    n_bad = len(g.get("unsolvable_excluded") or ())
    verdict = "passed" if g["passed"] else (f"passed after excluding {n_bad} unsolvable episodes" if n_bad else "FAILED")
    lines = ["## Solvability and baselines", "",
             f"Oracle Current State (a diagnostic that reads the private true state, excluded from rankings) "
             f"solved {g['solved']} of {g['episodes']} retained navigation episodes "
             f"({_scope(g)}"
             f"; gate {verdict}).", ""]
    if n_bad:
        lines += [f"The {n_bad} episodes it could not solve through the agent's actions are invalid simulator "
                  "episodes (e.g. an N1 target on a part of a large receptacle that its three inspections do not "
                  "show); they are excluded from this release with their pair groups and counted in the audit "
                  "summary under `solvability_oracle`.", ""]
    if report.get("reference_share_solved") is not None:
        lines += [f"The reference belief agent solves {100 * report['reference_share_solved']:.2f}% of the "
                  f"scored sample ({report.get('sample', {}).get('episodes')} episodes of split "
                  f"`{report['split']}`).", ""]
    t = report.get("tables", {})
    if "paired_worlds" in t:
        lines += ["| method | static SR | routine SR | random SR |", "|---|---|---|---|"]
        for r in t["paired_worlds"]["rows"]:
            lines.append(f"| {r['label']} | {_f(r['static_sr_pct'])} | {_f(r['routine_sr_pct'])} | "
                         f"{_f(r['random_sr_pct'])} |")
        lines.append("")
    lines += paired_gains_lines(t.get("paired_gains") or {})
    if "protocols" in t:
        protos = sorted({v for r in t["protocols"]["rows"] for v in r["strata"].get("protocol", {})})
        lines += ["SR (%) per protocol:", "", "| method | " + " | ".join(protos) + " |", "|---|" + "---|" * len(protos)]
        for r in t["protocols"]["rows"]:
            st = r["strata"].get("protocol", {})
            lines.append(f"| {r['label']} | " + " | ".join(
                _f(100 * st[pp]["sr"] if pp in st and st[pp]["sr"] is not None else None) for pp in protos) + " |")
        lines.append("")
    if "prediction" in t:
        lines += ["| predictor | Top-1 (%) | MRR | NLL |", "|---|---|---|---|"]
        for r in t["prediction"]["rows"]:
            lines.append(f"| {r['label']} | {_f(r['top1_pct'])} | {_f(r['mrr'], 4)} | {_f(r['nll'], 4)} |")
        lines.append("")
    loso = t.get("prediction_loso") or {}
    if loso.get("available"):
        lines += [f"Leave-one-scene-out ({len(loso.get('held_out', loso['scenes']))} of {len(loso['scenes'])} scenes "
                  "held out in turn; * = scene-keyed tables "
                  "that cannot transfer to an unseen scene):", "",
                  "| predictor | LOSO Top-1 (%) | MRR | NLL |", "|---|---|---|---|"]
        for r in loso["rows"]:
            lines.append(f"| {r['label']}{'' if r['transfers'] else ' *'} | {_f(r['top1_pct'])} | {_f(r['mrr'], 4)} | "
                         f"{_f(r['nll'], 4)} |")
        lines.append("")
    return lines
