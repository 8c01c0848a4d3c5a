"""Benchmark: reference agent decisions per second and episodes per second on a real build.

Drives the high-level environment in-process with the reference policy (no subprocess), so
the agent's own decision time is measured apart from the environment's (travel, ray casts,
detector), then optionally runs the same episodes through the real protocol
(``evaluate_agent`` with ``agents/reference.py`` as a subprocess) for end-to-end episodes/s.

    .venv/bin/python benchmarks/agent.py --build OUT [--model model.json] [--split test]
        [--families N1,N2,N3,N4] [--variant full] [--limit N] [--protocol]

Without ``--build`` it builds the default house quickly (``--queries-per-day 2``) into a
temporary folder with the shared stage cache; without ``--model`` it fits one from the
build's public shards. Goal (issue 9): the default house's N1-N4 episodes in minutes on
2 cores.
"""

from __future__ import annotations

import argparse
import atexit
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from evoworld_build import belief, catalog, config, evaluator  # noqa: E402
from evoworld_build.belief_filter import VARIANTS, ReferencePolicy  # noqa: E402
from evoworld_build.env import HighLevelEnv, SceneWorld  # noqa: E402
from evoworld_build.metrics import MetricParams  # noqa: E402
from evoworld_build.queries import TaskParams  # noqa: E402


def quick_build() -> Path:
    from click.testing import CliRunner

    from evoworld_build import cli

    base = Path(tempfile.mkdtemp(prefix="evoworld-bench-agent-"))
    atexit.register(shutil.rmtree, base, ignore_errors=True)
    out = base / "out"
    scene = catalog.default_scene_id()
    args = ["build-scene", scene, "--out", str(out), "--cache", str(config.cache_dir()), "--queries-per-day", "2", "--no-solvability"]
    res = CliRunner().invoke(cli.main, args)
    if res.exit_code != 0:
        raise SystemExit(res.output)
    return out


def in_process(build: Path, model: belief.BeliefModel, split: str, families: tuple[str, ...], variant: str,
               limit: int | None) -> dict[str, float]:
    p = MetricParams.from_manifest()
    task = TaskParams.from_manifest()
    eps = evaluator.load_episodes(build, split, families)
    todo = eps.public[:limit] if limit else eps.public
    seed = evaluator.dev_root_seed()
    worlds: dict[Path, SceneWorld] = {}
    policy = ReferencePolicy(model, variant)
    agent_s = env_s = 0.0
    decisions = successes = 0
    t0 = time.perf_counter()
    for pub in todo:
        sd = eps.scene_of[pub["episode_id"]]
        if sd not in worlds:
            worlds[sd] = SceneWorld.load(sd, seed)
        env = HighLevelEnv(worlds[sd], pub, eps.private[pub["episode_id"]], p, task)
        msg = env.reset()
        hist = [eps.history[e] for e in pub.get("history_evidence_ids") or [] if e in eps.history]
        a = time.perf_counter()
        policy.reset(msg["episode"], hist, msg)
        action = policy.act(msg)
        agent_s += time.perf_counter() - a
        decisions += 1
        while True:
            e = time.perf_counter()
            obs = env.step(action)
            env_s += time.perf_counter() - e
            if obs["done"]:
                break
            a = time.perf_counter()
            action = policy.act(obs)
            agent_s += time.perf_counter() - a
            decisions += 1
        successes += int(env.trace.success)
    wall = time.perf_counter() - t0
    n = len(todo)
    return {"episodes": n, "decisions": decisions, "success_rate": successes / max(n, 1),
            "agent_decisions_per_s": decisions / max(agent_s, 1e-9), "agent_s": agent_s, "env_s": env_s,
            "wall_s": wall, "episodes_per_s": n / max(wall, 1e-9), "decisions_per_episode": decisions / max(n, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build", type=Path, default=None)
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--split", default="test", choices=evaluator.SPLITS)
    ap.add_argument("--families", default="N1,N2,N3,N4")
    ap.add_argument("--variant", default="full", choices=VARIANTS)
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--protocol", action="store_true", help="also run through the subprocess protocol")
    args = ap.parse_args()
    build = args.build or quick_build()
    t = time.perf_counter()
    model = belief.BeliefModel.load(args.model) if args.model else belief.fit_from_build(build)
    print(f"model: {'loaded' if args.model else 'fitted'} in {time.perf_counter() - t:.2f} s")
    fams = tuple(args.families.split(","))
    r = in_process(build, model, args.split, fams, args.variant, args.limit)
    print(f"in-process, {args.split} {args.families} ({args.variant}): {r['episodes']} episodes, "
          f"{r['decisions']} decisions ({r['decisions_per_episode']:.1f}/episode), SR {r['success_rate']:.3f}")
    print(f"  agent decisions/s: {r['agent_decisions_per_s']:.0f} (agent {r['agent_s']:.2f} s, "
          f"environment {r['env_s']:.2f} s)")
    print(f"  episodes/s: {r['episodes_per_s']:.2f} (wall {r['wall_s']:.1f} s)")
    if args.protocol:
        with tempfile.TemporaryDirectory() as tmp:
            mpath = Path(tmp) / "model.json"
            model.save(mpath)
            cmd = [sys.executable, str(Path(__file__).resolve().parents[1] / "agents" / "reference.py"),
                   "--model", str(mpath), "--variant", args.variant]
            t = time.perf_counter()
            res = evaluator.evaluate_agent(build, args.split, cmd, out_dir=Path(tmp) / "run", families=fams,
                                           limit=args.limit)
            wall = time.perf_counter() - t
            print(f"protocol (subprocess): {res['completed']} episodes in {wall:.1f} s = "
                  f"{res['completed'] / max(wall, 1e-9):.2f} episodes/s, failures {res['agent_failures']}")


if __name__ == "__main__":
    main()
