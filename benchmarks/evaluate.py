"""Evaluator speed: P-track rows scored per second and environment steps per second.

    .venv/bin/python benchmarks/evaluate.py [--rows 1000000] [--build OUT/<scene>]

P track: a synthetic split (episodes of 13 candidates, like the builds' candidate sets)
and a synthetic Parquet submission of ``--rows`` rows; timed is what ``evaluate_predictions``
does after loading the episodes: read the file, validate it (schema, ids, candidates,
finiteness, sums), score every metric and bootstrap CIs overall and per stratum.
Environment: the example agent's policy driven in-process on a real build's train
episodes (env steps/s), then the same agent as a subprocess through the JSON-lines
protocol (end-to-end steps/s). Without ``--build`` a quick build is made in a temp folder.
"""

from __future__ import annotations

import argparse
import atexit
import importlib.util
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from evoworld_build import evaluator, seeding  # noqa: E402
from evoworld_build.metrics import MetricParams  # noqa: E402

N_CAND = 13


def synthetic_split(n_episodes: int) -> evaluator.SplitEpisodes:
    g = seeding.rng(0, "benchmark", "evaluate")
    states = [f"st_{k:016x}" for k in range(200)]
    variants = ("static", "routine", "random")
    classes = ("unchanged", "returned", "within_region", "cross_region")
    mob = ("stable", "routine", "personal", "irregular")
    pub, priv = [], {}
    for e in range(n_episodes):
        cs = sorted(g.choice(len(states), N_CAND - 1, replace=False).tolist())
        cand = [states[c] for c in cs] + ["unknown"]
        eid = f"ep_{e:016x}"
        pub.append({"episode_id": eid, "query_id": f"q_{e // 3:016x}", "split": "test", "task_type": "P",
                    "query_time": 1000.0, "history_evidence_ids": [], "candidate_states": cand})
        priv[eid] = {"episode_id": eid, "current_state": cand[int(g.integers(0, N_CAND))],
                     "world_variant": variants[e % 3], "transition_class": classes[int(g.integers(0, 4))],
                     "mobility": mob[int(g.integers(0, 4))]}
    return evaluator.SplitEpisodes(pub, priv, {}, {})


def synthetic_submission(eps: evaluator.SplitEpisodes, path: Path) -> int:
    g = seeding.rng(0, "benchmark", "submission")
    n = len(eps.public)
    p = g.dirichlet(np.ones(N_CAND), size=n).ravel()
    ep_ids = np.repeat(np.array([r["episode_id"] for r in eps.public]), N_CAND)
    st_ids = np.concatenate([r["candidate_states"] for r in eps.public])
    pq.write_table(pa.table({"episode_id": ep_ids, "state_id": st_ids, "probability": p}), path)
    return len(p)


def bench_p(rows: int) -> None:
    n_ep = rows // N_CAND
    t = time.perf_counter()
    eps = synthetic_split(n_ep)
    pe = evaluator.p_index(eps)
    setup = time.perf_counter() - t
    params = MetricParams.from_manifest()
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "sub.parquet"
        n = synthetic_submission(eps, f)
        t0 = time.perf_counter()
        table, off = evaluator.read_submission(f, params)
        t1 = time.perf_counter()
        ep, prob, is_true = evaluator.validate_submission(table, pe, params, where=str(f), line_offset=off)
        t2 = time.perf_counter()
        res = evaluator.score_predictions(pe, ep, prob, is_true, params, split="test", out_dir=None)
        t3 = time.perf_counter()
    total = t3 - t0
    print(f"P track: {n} rows, {n_ep} episodes (episode index built in {setup:.2f} s, not timed)")
    print(f"  read {t1 - t0:.2f} s, validate {t2 - t1:.2f} s, score + {params.bootstrap_resamples} bootstrap "
          f"resamples x {sum(len(v) for v in res['strata'].values()) + 1} groups {t3 - t2:.2f} s")
    print(f"  total {total:.2f} s = {n / total:,.0f} rows/s  (goal: 1,000,000 rows in < 10 s)")


def _policy():
    spec = importlib.util.spec_from_file_location("nearest_candidate", REPO / "agents" / "nearest_candidate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.NearestCandidate


def bench_env(build: Path) -> None:
    from evoworld_build.env import HighLevelEnv, SceneWorld

    eps = evaluator.load_episodes(build, "train", evaluator.NAV_FAMILIES)
    world = SceneWorld.load(build, evaluator.dev_root_seed())
    agent_cls = _policy()
    steps, t = 0, time.perf_counter()
    for pub in eps.public:
        env = HighLevelEnv(world, pub, eps.private[pub["episode_id"]])
        agent = agent_cls()
        msg = env.reset()
        hist = [eps.history[e] for e in pub["history_evidence_ids"] if e in eps.history]
        agent.reset(msg["episode"], hist, msg)
        while not env.done:
            msg = env.step(agent.act(msg))
            steps += 1
    dt = time.perf_counter() - t
    print(f"environment: {steps} steps over {len(eps.public)} train episodes in {dt:.2f} s = {steps / dt:,.0f} steps/s "
          "(in-process policy)")
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        res = evaluator.evaluate_agent(build, "train", [sys.executable, str(REPO / "agents" / "nearest_candidate.py")],
                                       out_dir=Path(tmp) / "run")
        dt = time.perf_counter() - t
        n_steps = sum(1 for _ in open(Path(tmp) / "run" / "steps.jsonl"))
    print(f"end to end (subprocess agent, JSON lines, logging, summary): {res['completed']} episodes, {n_steps} steps "
          f"in {dt:.2f} s = {n_steps / dt:,.0f} steps/s; SR {res['overall']['SR']['value']:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--build", type=Path, default=None, help="a build-scene scene folder (OUT/<scene>)")
    ap.add_argument("--skip-env", action="store_true")
    a = ap.parse_args()
    bench_p(a.rows)
    if a.skip_env:
        return
    build = a.build
    if build is None:
        from click.testing import CliRunner

        from evoworld_build import catalog, cli

        base = Path(tempfile.mkdtemp(prefix="evoworld-bench-"))
        atexit.register(shutil.rmtree, base, ignore_errors=True)
        scene = catalog.default_scene_id()
        r = CliRunner().invoke(cli.main, ["build-scene", scene, "--out", str(base / "out"), "--cache",
                                          str(base / "cache"), "--queries-per-day", "2", "--no-solvability"])
        assert r.exit_code == 0, r.output
        build = base / "out" / scene
    bench_env(build)


if __name__ == "__main__":
    main()
