"""The solvability gate and the validation tables on a real build of the default house."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from evoworld_build import evaluator, release, solvability
from evoworld_build.cli_validate import validate_solvability
from evoworld_build.errors import AuditError
from evoworld_build.metrics import MetricParams
from evoworld_build.queries import TaskParams
from tests.evaluation_fixtures import built_scene


@pytest.fixture(scope="module")
def scene() -> Path:
    return built_scene()


@pytest.fixture(scope="module")
def seed() -> int:
    return evaluator.dev_root_seed()


# -- pure table logic --------------------------------------------------------------------------


def _rows(n_queries: int, proto: str) -> list[dict]:
    return [{"episode_id": f"ep_{proto}_{q}_{v}", "query_id": f"q_{proto}_{q:02d}", "task_type": proto}
            for q in range(n_queries) for v in solvability.VARIANTS]


def test_paired_sample_keeps_whole_groups_per_protocol():
    rows = _rows(5, "N1") + _rows(4, "N4")
    got = solvability.paired_sample(rows, 4)  # ceil(4 / 3) = 2 queries per protocol
    assert len(got) == 12
    by_q: dict[str, int] = {}
    for r in got:
        by_q[r["query_id"]] = by_q.get(r["query_id"], 0) + 1
    assert sorted(by_q) == ["q_N1_00", "q_N1_01", "q_N4_00", "q_N4_01"]
    assert set(by_q.values()) == {3}
    assert solvability.paired_sample(list(reversed(rows)), 4) == got  # order-independent
    assert len(solvability.paired_sample(rows, None)) == len(rows)


def _summary(method: str, static: float, routine: float, random: float, kind: str = "baseline") -> dict:
    def m(v):
        return {"SR": {"value": v}, "SPL": {"value": v / 2}, "_episodes": {"value": 10}}
    return {"method": method, "label": method, "kind": kind, "ranked": kind != "diagnostic", "episodes": 30,
            "overall": m((static + routine + random) / 3),
            "strata": {"world_variant": {"static": m(static), "routine": m(routine), "random": m(random)},
                       "protocol": {"N1": m(0.5)}}, "beliefs": {}}


def test_paired_world_table_and_routine_gain():
    t = solvability.paired_world_table([_summary("last_seen", 0.9, 0.4, 0.3),
                                        _summary("reference", 0.85, 0.6, 0.35, "reference")])
    ls, ref = t["rows"]
    assert ls["static_sr_pct"] == pytest.approx(90.0) and ls["routine_gain_over_last_seen_pts"] is None
    assert ref["routine_gain_over_last_seen_pts"] == pytest.approx(20.0)
    assert ref["random_n"] == 10


def _run(name, succ):
    """A MethodRun whose episode (query q, world v) succeeded when succ(q, v) is true."""
    m = solvability.Method(name, name, "baseline", None)
    recs = {f"ep_{q}_{v}": {"query_id": f"q_{q:03d}", "world_variant": v, "success": bool(succ(q, v))}
            for q in range(40) for v in solvability.VARIANTS}
    return solvability.MethodRun(m, recs)


def test_paired_gains_by_hand():
    """Last Seen solves every static episode and half of the routine and random ones; the
    other method solves everything except a quarter of the random ones: gains 0 / +50 / +25
    and routine minus random +25, each inside its paired interval; the same seed gives the
    same intervals; an identical method has a zero-width interval."""
    p = MetricParams.from_manifest()
    base = _run("planner_last_seen", lambda q, v: v == "static" or q % 2 == 0)
    other = _run("reference", lambda q, v: v != "random" or q % 4 != 1)
    same = _run("copy", lambda q, v: v == "static" or q % 2 == 0)
    t = solvability.paired_gains([base, other, same], p, root_seed=7, seed_key="t")
    assert t["gain_reference"] == "planner_last_seen" and t["queries"] == 40
    ref, cp = t["rows"]
    for key, want in (("static", 0.0), ("routine", 50.0), ("random", 25.0), ("routine_minus_random", 25.0)):
        assert ref[key]["value"] == pytest.approx(want)
        lo, hi = ref[key]["ci"]
        assert lo <= want <= hi
    assert ref["routine"]["ci"][0] > 30.0 and ref["routine_minus_random"]["ci"][0] > 0.0
    assert cp["routine"]["ci"] == [0.0, 0.0]
    again = solvability.paired_gains([base, other, same], p, root_seed=7, seed_key="t")
    assert again == t
    md = solvability.format_report({"build": "b", "split": "test", "gate": {
        "solved": 1, "episodes": 1, "families": ["N1"], "splits": ["test"], "passed": True, "seconds": 0.0,
        "failures": [], "sampled_per_protocol": None}, "tables": {"paired_gains": t}})
    assert "| reference | +0.0 [" in md and "routine - random" in md


def test_gain_table_pools_households_by_cluster():
    """Two households reuse the same query ids: keyed by household, their queries stay apart
    (80 pooled queries, not 40), and the pooled gain is the mean of the two households'."""
    p = MetricParams.from_manifest()
    h0 = (_run("planner_last_seen", lambda q, v: v == "static" or q % 2 == 0),
          _run("reference", lambda q, v: v != "random" or q % 4 != 1))
    h1 = (_run("planner_last_seen", lambda q, v: True), _run("reference", lambda q, v: v != "routine" or q % 2 == 0))
    base, ref = {}, {}
    for k, (b, r) in enumerate((h0, h1)):
        base.update(solvability.successes(b.records.values(), cluster=k))
        ref.update(solvability.successes(r.records.values(), cluster=k))
    assert len(base) == 2 * 40 * len(solvability.VARIANTS)
    t = solvability.gain_table(base, [("reference", "Reference", ref)], p, "planner_last_seen", np.random.default_rng(0))
    row = t["rows"][0]
    assert t["queries"] == 80 and t["gain_reference"] == "planner_last_seen"
    assert row["routine"]["value"] == pytest.approx((50.0 - 50.0) / 2)
    assert row["random"]["value"] == pytest.approx((25.0 + 0.0) / 2)
    assert row["routine_minus_random"]["value"] == pytest.approx(-12.5)
    lo, hi = row["routine_minus_random"]["ci"]
    assert lo < -12.5 < hi


def test_agents_get_absolute_model_paths(tmp_path, monkeypatch):
    """validate-solvability --out results/solv: the agents run in their own working folder,
    so a relative model path would not be found there (every episode then failed)."""
    monkeypatch.chdir(tmp_path)
    models = {"last_seen": Path("results/models/last_seen.json"), "reference": Path("results/models/reference.json")}
    for m in solvability.build_methods(models, include=["planner_last_seen", "reference"]):
        paths = [a for a in m.argv if a.endswith(".json")]
        assert paths and all(Path(a).is_absolute() and a.startswith(str(tmp_path)) for a in paths)


def test_crashed_agent_refuses_the_report(tmp_path):
    run = _run("reference", lambda q, v: False)
    solvability.require_agent_ran(run, tmp_path / "episodes.jsonl")
    first = next(iter(run.records))
    run.records[first]["failure"] = "agent_exited: return code 1; stderr: belief model file not found"
    with pytest.raises(solvability.EvaluationError, match=r"reference agent crashed.*1 of 120 episodes.*not found"):
        solvability.require_agent_ran(run, tmp_path / "episodes.jsonl")


def test_evidence_update_table_reads_after_update_beliefs():
    s = _summary("reference_hard_removal", 0.5, 0.5, 0.5, "reference")
    s["beliefs"] = {"overall": {"Top-1": {"value": 0.9}},
                    "strata": {"update": {"after_update": {"Top-1": {"value": 0.4}, "NLL": {"value": 11.5},
                                                           "True-state rank": {"value": 10.1}, "ECE": {"value": 0.2},
                                                           "_episodes": {"value": 7}}}}}
    rows = solvability.evidence_update_table([s, _summary("last_seen", 1, 1, 1)])["rows"]
    assert len(rows) == 1
    r = rows[0]
    assert r["label"] == "Hard Removal" and r["scored_on"] == "after_update"
    assert r["top1_pct"] == pytest.approx(40.0) and r["nll"] == 11.5 and r["beliefs_scored"] == 7


def test_reference_variants_become_methods(tmp_path):
    models = {"last_seen": tmp_path / "ls.json", "reference": tmp_path / "ref.json"}
    methods = solvability.build_methods(models)
    names = [m.name for m in methods]
    assert names[0] == "last_seen"
    assert {"reference", "reference_top1", "reference_no_update", "reference_hard_removal", "reference_bayes",
            "reference_bayes_calibrated"} <= set(names)
    ref = next(m for m in methods if m.name == "reference_bayes")
    assert ref.argv[-2:] == ["--variant", "bayes"] and str(models["reference"]) in ref.argv
    assert all(m.ranked for m in methods)


# -- the oracle on a real build ----------------------------------------------------------------


def test_oracle_gate_covers_every_test_episode(scene, seed):
    """The oracle runs on every retained test episode and names each one it cannot solve.

    The 100% requirement itself is :func:`test_gate_on_every_retained_episode` (slow). With
    the environment's current INSPECT (always the state's nearest viewpoint) a target at the
    far end of a large receptacle cannot be verified through the agent's actions, so the
    oracle can end on ``budget_inspections`` after inspecting the true state; anything else
    (an unreachable goal, a wrong state) would be a build bug.
    """
    gate = solvability.oracle_gate(scene, ["test"], root_seed=seed, p=MetricParams.from_manifest(),
                                   task=TaskParams.from_manifest())
    eps = evaluator.load_episodes(scene, "test", solvability.ORACLE_FAMILIES, with_history=False)
    assert gate["episodes"] == len(eps.public) > 0
    assert sum(v["episodes"] for v in gate["per_split"]["test"]["by_protocol"].values()) == gate["episodes"]
    assert gate["passed"] == (gate["solved"] == gate["episodes"])
    assert gate["share_solved"] >= 0.9, gate["failures"][:3]
    for f in gate["failures"]:
        assert f["end_reason"] == "budget_inspections", f
    assert "excluded from rankings" in gate["label"]


def test_gate_fails_when_an_episode_is_unsolvable(scene, seed, tmp_path):
    """A budget too short to reach the target makes the oracle fail, and the gate says so."""
    p, task = MetricParams.from_manifest(), TaskParams.from_manifest()
    eps = evaluator.load_episodes(scene, "test", solvability.AGENT_FAMILIES, with_history=False)
    rows = solvability.paired_sample(eps.public, 1)
    assert rows
    starved = [{**r, "budget_path_m": 0.5} for r in rows]
    method = solvability.Method(solvability.ORACLE, solvability.ORACLE_LABEL, "diagnostic", None, ranked=False)
    run = solvability.run_method(method, eps, starved, solvability.Worlds(seed), p=p, task=task)
    assert not any(r["success"] for r in run.records.values())
    assert {r["end_reason"] for r in run.records.values()} == {"budget_path"}
    report = {"gate": {"passed": False, "solved": 0, "episodes": len(rows),
                       "failures": [{"episode_id": r["episode_id"], "task_type": r["task_type"],
                                     "end_reason": r["end_reason"], "stop_checks": {}}
                                    for r in run.records.values()]}}
    with pytest.raises(AuditError, match="solvability gate failed: the oracle solved 0 of"):
        solvability.require_gate(report, tmp_path)


def test_validate_end_to_end_with_baseline_agents(scene, tmp_path, monkeypatch):
    """Oracle gate on a sample, two baseline agents through the protocol, tables, the card.
    ``--out`` is relative, as in the README (``make build-scene`` passes ``--out build``): the
    agents, which run in their own folder, must still find their models (no agent failures)."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "solv"
    args = ["--build", str(scene), "--out", "solv", "--limit", "3", "--oracle-limit", "3",
            "--oracle-split", "test", "--methods", "uniform,last_seen", "--no-reference"]
    res = CliRunner().invoke(validate_solvability, args, catch_exceptions=False)
    assert res.exit_code == 0, res.output
    report = json.loads((out / "solvability.json").read_text())
    assert report["gate"]["passed"] and report["gate"]["episodes"] > 0
    names = [m["method"] for m in report["methods"]]
    assert names == ["uniform", "last_seen", solvability.ORACLE]
    oracle = report["methods"][-1]
    assert oracle["ranked"] is False and oracle["overall"]["SR"]["value"] == 1.0
    for m in report["methods"]:
        assert m["episodes"] == report["sample"]["episodes"] > 0
        assert m["agent_failures"] == {}, m["agent_failures"]
        assert 0.0 <= m["overall"]["SR"]["value"] <= 1.0
    # Last Seen reports its belief with its first action: scored as the initial belief.
    ls = report["methods"][1]
    assert ls["beliefs"]["updates"] == ls["episodes"]
    pw = {r["method"]: r for r in report["tables"]["paired_worlds"]["rows"]}
    assert set(pw) == set(names)
    assert all(pw[m][f"{v}_n"] > 0 for m in names for v in solvability.VARIANTS)
    pred = {r["predictor"]: r for r in report["tables"]["prediction"]["rows"]}
    assert set(pred) == {"uniform", "last_seen", "object_frequency", "time_frequency", "markov", "instance_hotspot",
                         "history_role"}
    assert pred["last_seen"]["top1_pct"] > pred["uniform"]["top1_pct"]
    loso = report["tables"]["prediction_loso"]
    assert loso["available"] is False and loso["scenes"] == [scene.name]
    md = (out / "solvability.md").read_text()
    assert "LOSO not computed: LOSO needs >= 2 scenes in the build folder" in md
    assert "## Paired worlds" in md and "Oracle Current State (diagnostic" in md
    gains = {r["method"]: r for r in report["tables"]["paired_gains"]["rows"]}
    assert report["tables"]["paired_gains"]["gain_reference"] == "last_seen" and set(gains) == {"uniform"}
    assert (out / "models" / "last_seen.json").is_file()
    card = release.dataset_card("1.0.0", {"P": {"test": 1}}, {}, {"passed": True, "checks": []}, [scene.name], {},
                                solvability=report)
    assert "## Solvability and baselines" in card and "excluded from rankings" in card
    assert "| Uniform | " in card and "routine - random" in card
    assert str(scene) not in card  # aggregates only: no build paths in the public card


@pytest.mark.slow
def test_gate_on_every_retained_episode(scene, seed, tmp_path):
    """The issue's gate: the oracle solves 100% of retained navigation episodes (all splits).
    The fixture build skips the build's gate, so it still holds the invalid simulator
    episodes a build excludes: at most oracle_unsolvable_max_share of them, and after the
    build's exclusion (their pair groups dropped) the oracle solves every one left."""
    import shutil

    p, task = MetricParams.from_manifest(), TaskParams.from_manifest()
    gate = solvability.oracle_gate(scene, list(evaluator.SPLITS), root_seed=seed, p=p, task=task)
    bad = release.unsolvable_to_exclude(gate, float(release.release_params()["oracle_unsolvable_max_share"]))
    assert bad is not None, f"{len(gate['failures'])} unsolved of {gate['episodes']}: {gate['failures'][:2]}"
    kept = tmp_path / scene.name  # a copy: the module's other tests share the fixture build
    shutil.copytree(scene, kept, ignore=lambda d, names: ["stages"] if Path(d) == scene else [])
    (kept / "stages").symlink_to(scene / "stages")  # stage outputs are only read
    release.drop_episodes(kept, set(release.unsolvable_exclusions([kept], set(bad))))
    again = solvability.oracle_gate(kept, list(evaluator.SPLITS), root_seed=seed, p=p, task=task)
    assert again["passed"], again["failures"][:2]
    assert again["episodes"] <= gate["episodes"] - len(bad)


def test_scores_and_tables_cover_only_the_episodes_the_gate_leaves(scene, seed, tmp_path):
    """build-scene takes the gate's invalid simulator episodes out before the agents run
    (validate's on_gate hook), so no score or table counts an episode the build drops."""
    import shutil

    kept = tmp_path / scene.name
    shutil.copytree(scene, kept, ignore=lambda d, names: ["stages"] if Path(d) == scene else [])
    (kept / "stages").symlink_to(scene / "stages")
    eps = evaluator.load_episodes(kept, "test", ("N1",), with_history=False)
    first = solvability.paired_sample(eps.public, 3)  # the sample an unchanged build would score
    dropped = set(release.unsolvable_exclusions([kept], {first[0]["episode_id"]}))
    seen = []

    def exclude(gate):
        seen.append(gate["episodes"])
        release.drop_episodes(kept, dropped)

    rep = solvability.validate(kept, tmp_path / "out", split="test", limit=3, root_seed=seed,
                               oracle_split_limits={s: 2 for s in evaluator.SPLITS}, methods=["last_seen"],
                               predictions=False, with_reference=False, on_gate=exclude)
    assert seen and rep["gate"]["episodes"] == seen[0]
    ran = [json.loads(line)["episode_id"] for line in
           (tmp_path / "out" / "runs" / "test" / "last_seen" / "episodes.jsonl").read_text().splitlines()]
    assert ran and not dropped & set(ran)
    assert rep["sample"]["by_protocol"]["N1"] == len([r for r in first if r["task_type"] == "N1"])


def test_baseline_agent_speaks_the_protocol(scene, tmp_path):
    """agents/baseline.py through the evaluator's own `evaluate_agent` (subprocess, scrubbed env)."""
    from evoworld_build import predictors

    model = predictors.fit("last_seen", scene).save(tmp_path / "ls.json")
    agent = f"{sys.executable} {Path(solvability.REPO_ROOT) / 'agents' / 'baseline.py'} --predictor last_seen " \
            f"--model {model}"
    res = evaluator.evaluate_agent(scene, "test", agent, out_dir=tmp_path / "run", limit=4)
    assert res["completed"] == 4 and res["agent_failures"] == {}


# -- leave-one-scene-out ---------------------------------------------------------------------


def _two_scene_build(scene: Path, root: Path) -> Path:
    """A build folder holding two scene folders (copies of the real build's public and
    private trees under two names): enough to exercise which files each LOSO fit opens."""
    import shutil

    for name in ("scene_a", "scene_b"):
        for tree in ("public", "private"):
            shutil.copytree(scene / tree, root / name / tree)
    return root


def test_loso_fit_never_opens_the_held_out_scene(scene, tmp_path, monkeypatch):
    from evoworld_build import predictors

    build = _two_scene_build(scene, tmp_path / "out")
    calls: list[tuple[list[Path], list[Path]]] = []
    real_parts, real_fit = predictors._parts, solvability.loso_fit
    opened: list[Path] | None = None

    def parts_spy(folder, schema):
        if opened is not None:
            opened.append(Path(folder).resolve())
        return real_parts(folder, schema)

    def fit_spy(train_dirs, models_dir, names=None):
        nonlocal opened
        opened = []
        try:
            return real_fit(train_dirs, models_dir, names)
        finally:
            calls.append(([Path(d).resolve() for d in train_dirs], opened))
            opened = None

    monkeypatch.setattr(predictors, "_parts", parts_spy)
    monkeypatch.setattr(solvability, "loso_fit", fit_spy)
    names = ["uniform", "last_seen", "object_frequency", "history_role"]
    table = solvability.loso_prediction_table(build, "test", tmp_path / "work", names)
    assert table["available"] and table["scenes"] == ["scene_a", "scene_b"]
    assert [sorted(d.name for d in dirs) for dirs, _ in calls] == [["scene_b"], ["scene_a"]]
    for dirs, files in calls:
        assert files
        held = ({build.resolve() / "scene_a", build.resolve() / "scene_b"} - set(dirs)).pop()
        for f in files:
            assert not f.is_relative_to(held), f
            assert any(f.is_relative_to(d / "public" / "train") for d in dirs), f
    n = len(evaluator.p_episodes(scene, "test").ids)
    assert table["episodes"] == 2 * n
    assert table["per_scene"]["scene_a"]["fitted_on"] == ["scene_b"]
    rows = {r["predictor"]: r for r in table["rows"]}
    assert set(rows) == set(names) and rows["history_role"]["transfers"] and not rows["object_frequency"]["transfers"]
    md = "\n".join(solvability.format_loso(table, None))
    assert "| History Role |" in md and "| Object Frequency * |" in md


def test_loso_needs_two_scenes(scene, tmp_path):
    table = solvability.loso_prediction_table(scene, "test", tmp_path)
    assert table == {"available": False, "scenes": [scene.name], "reason": table["reason"]}
    assert table["reason"].startswith("LOSO needs >= 2 scenes in the build folder")
    assert "LOSO not computed" in "\n".join(solvability.format_loso(table, None))


@pytest.mark.slow
def test_loso_on_two_real_scenes(scene, tmp_path):
    """Two real houses: the scene-keyed count tables cannot transfer (they equal Uniform on the
    held-out house), History Role transfers and beats Uniform."""
    import shutil

    from evoworld_build import catalog, cli
    from tests.conftest import shared_stage_cache

    out = tmp_path / "out"
    shutil.copytree(scene, out / scene.name, symlinks=True)
    ids = [e.scene_id for e in catalog.load_catalog()]
    other = next(s for s in ("evo-house-017", "evo-house-010") if s != scene.name and s in ids)
    args = ["build-scene", other, "--out", str(out), "--cache", str(shared_stage_cache()), "--queries-per-day", "2",
            "--no-solvability"]
    res = CliRunner().invoke(cli.main, args)
    assert res.exit_code == 0, res.output
    table = solvability.loso_prediction_table(out, "test", tmp_path / "work")
    assert table["available"] and sorted(table["scenes"]) == sorted([scene.name, other])
    rows = {r["predictor"]: r for r in table["rows"]}
    for name in ("object_frequency", "time_frequency", "markov", "instance_hotspot"):
        assert rows[name]["nll"] == pytest.approx(rows["uniform"]["nll"]), name
    assert rows["history_role"]["top1_pct"] > rows["uniform"]["top1_pct"] + 30
    assert rows["history_role"]["nll"] < rows["uniform"]["nll"]


def test_loso_holds_out_at_most_the_manifest_cap(scene, tmp_path, monkeypatch):
    from evoworld_build import params

    build = _two_scene_build(scene, tmp_path / "out")
    real = params.value
    monkeypatch.setattr(params, "value",
                        lambda m, k: 1 if k == "loso_max_heldout_scenes" else real(m, k))
    table = solvability.loso_prediction_table(build, "test", tmp_path / "work", ["uniform", "last_seen"])
    assert table["scenes"] == ["scene_a", "scene_b"] and table["held_out"] == ["scene_a"]
    assert list(table["per_scene"]) == ["scene_a"]
    assert "1 of 2 scenes" in "\n".join(solvability.format_loso(table, None))
