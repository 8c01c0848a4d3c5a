"""The private evaluator on a real build: P-track files (good and malformed) and agents in the loop."""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from evoworld_build import evaluator, schemas
from evoworld_build.cli_evaluate import evaluate as evaluate_cmd
from evoworld_build.errors import EvaluationError
from evoworld_build.metrics import MetricParams
from tests.evaluation_fixtures import built_scene

REPO = Path(__file__).resolve().parents[1]
AGENT = f"{sys.executable} {REPO / 'agents' / 'nearest_candidate.py'}"


@pytest.fixture(scope="module")
def scene():
    return built_scene()


@pytest.fixture(scope="module")
def p_test(scene):
    return evaluator.p_episodes(scene, "test")


def _truth_rows(pe, mass=1.0):
    """One row per candidate: ``mass`` on the true state, the rest spread evenly."""
    rows = []
    for r in pe.episodes.public:
        truth = pe.episodes.private[r["episode_id"]]["current_state"]
        cs = r["candidate_states"]
        rest = (1.0 - mass) / (len(cs) - 1)
        rows += [{"episode_id": r["episode_id"], "state_id": s, "probability": mass if s == truth else rest}
                 for s in cs]
    return rows


def _write_jsonl(path: Path, rows) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    return path


def _write_parquet(path: Path, rows) -> Path:
    pq.write_table(pa.Table.from_pylist(rows), path)
    return path


# -- P track --------------------------------------------------------------------------------


def test_perfect_prediction_scores_top1_one_nll_zero(scene, p_test, tmp_path):
    f = _write_parquet(tmp_path / "perfect.parquet", _truth_rows(p_test))
    res = evaluator.evaluate_predictions(scene, "test", f, out_dir=tmp_path / "out")
    o = res["overall"]
    assert o["Top-1"]["value"] == 1.0 and o["NLL"]["value"] == pytest.approx(0.0)
    assert o["MRR"]["value"] == 1.0 and o["True-state rank"]["value"] == 1.0
    assert o["Brier"]["value"] == pytest.approx(0.0) and o["ECE"]["value"] == pytest.approx(0.0)
    assert set(res["strata"]) == set(evaluator.P_STRATA)
    assert sum(v["_episodes"]["value"] for v in res["strata"]["world_variant"].values()) == len(p_test.ids)
    saved = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert saved["overall"]["Top-1"]["value"] == 1.0
    assert "| overall |" in (tmp_path / "out" / "summary.md").read_text()


def test_uniform_jsonl_gives_log_n_nll(scene, p_test, tmp_path):
    rows = []
    for r in p_test.episodes.public:
        cs = r["candidate_states"]
        rows += [{"episode_id": r["episode_id"], "state_id": s, "probability": 1.0 / len(cs)} for s in cs]
    res = evaluator.evaluate_predictions(scene, "test", _write_jsonl(tmp_path / "u.jsonl", rows))
    expected = np.mean([math.log(len(r["candidate_states"])) for r in p_test.episodes.public])
    assert res["overall"]["NLL"]["value"] == pytest.approx(expected)
    expected_mrr = np.mean([sum(1 / k for k in range(1, len(r["candidate_states"]) + 1)) / len(r["candidate_states"])
                            for r in p_test.episodes.public])
    assert res["overall"]["MRR"]["value"] == pytest.approx(expected_mrr)


def _mutate(pe, how):
    rows = _truth_rows(pe, mass=0.9)
    how(rows)
    return rows


@pytest.mark.parametrize(("name", "how", "pattern"), [
    ("nan", lambda rows: rows[3].update(probability=float("nan")), r"row 3 .*probability.*not finite"),
    ("negative", lambda rows: rows[5].update(probability=-0.1), r"row 5 .*negative"),
    ("unnormalized", lambda rows: rows[0].update(probability=0.5), r"row 0 .*do not sum to 1"),
    ("unknown candidate", lambda rows: rows[2].update(state_id="st_nope"), r"row 2 .*state_id.*not a candidate.*st_nope"),
    ("unknown episode", lambda rows: rows[7].update(episode_id="ep_nope"), r"row 7 .*episode_id.*unknown episode"),
    ("missing ids", lambda rows: rows[4].update(episode_id=None), r"row 4 .*episode_id.*missing value"),
    ("duplicate", lambda rows: rows.append(dict(rows[0])), r"duplicate"),
])
def test_malformed_parquet_is_refused_with_row_and_field(scene, p_test, tmp_path, name, how, pattern):
    f = _write_parquet(tmp_path / "bad.parquet", _mutate(p_test, how))
    with pytest.raises(EvaluationError, match=pattern):
        evaluator.evaluate_predictions(scene, "test", f)


def test_missing_episodes_are_named(scene, p_test, tmp_path):
    keep = set(p_test.ids[1:])
    rows = [r for r in _truth_rows(p_test) if r["episode_id"] in keep]
    with pytest.raises(EvaluationError, match=rf"episodes without predictions \(1 of {len(p_test.ids)}\).*{p_test.ids[0]}"):
        evaluator.evaluate_predictions(scene, "test", _write_parquet(tmp_path / "m.parquet", rows))


def test_wrong_types_and_columns(scene, p_test, tmp_path):
    rows = [{**r, "probability": str(r["probability"])} for r in _truth_rows(p_test)]
    with pytest.raises(EvaluationError, match=r"probability.*float64.*found 'string'"):
        evaluator.evaluate_predictions(scene, "test", _write_parquet(tmp_path / "t.parquet", rows))
    rows = [{"episode_id": r["episode_id"], "prob": r["probability"]} for r in _truth_rows(p_test)]
    with pytest.raises(EvaluationError, match=r"state_id, probability.*lacks required columns"):
        evaluator.evaluate_predictions(scene, "test", _write_parquet(tmp_path / "c.parquet", rows))


def test_malformed_jsonl_names_the_line(scene, p_test, tmp_path):
    rows = _truth_rows(p_test)
    lines = [json.dumps(r) for r in rows]
    lines[6] = lines[6].replace(json.dumps(rows[6]["probability"]), '"high"')
    f = tmp_path / "t.jsonl"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(EvaluationError, match=r"\.jsonl:7 field 'probability'.*a number.*'high'"):
        evaluator.evaluate_predictions(scene, "test", f)
    lines = [json.dumps(r) for r in rows]
    lines[2] = lines[2].replace(json.dumps(rows[2]["probability"]), "NaN")
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(EvaluationError, match=r"line 3\) field 'probability'.*not finite"):
        evaluator.evaluate_predictions(scene, "test", f)
    lines[2] = "{not json"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(EvaluationError, match=r"\.jsonl:3.*not JSON"):
        evaluator.evaluate_predictions(scene, "test", f)


def test_huge_file_is_refused_before_reading(scene, tmp_path):
    f = tmp_path / "huge.parquet"
    with f.open("wb") as fh:  # sparse: no disk used
        fh.truncate(MetricParams.from_manifest().max_submission_bytes + 1)
    with pytest.raises(EvaluationError, match="too large"):
        evaluator.evaluate_predictions(scene, "test", f)


def test_evalai_entry_point(scene, p_test, tmp_path):
    f = _write_jsonl(tmp_path / "s.jsonl", _truth_rows(p_test))
    out = evaluator.evaluate(str(scene), str(f), "prediction-test")
    assert out["result"][0]["test"]["Top-1"] == 1.0
    with pytest.raises(Exception, match="phase codename"):
        evaluator.evaluate(str(scene), str(f), "dev")


def test_scores_are_byte_identical_on_rerun(scene, p_test, tmp_path):
    f = _write_parquet(tmp_path / "s.parquet", _truth_rows(p_test, mass=0.6))
    evaluator.evaluate_predictions(scene, "test", f, out_dir=tmp_path / "a")
    evaluator.evaluate_predictions(scene, "test", f, out_dir=tmp_path / "b")
    for name in ("summary.json", "summary.md", "episodes.jsonl"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_evalai_navigation_phase_runs_an_agent_file(scene, tmp_path):
    out = evaluator.evaluate(str(scene), str(REPO / "agents" / "nearest_candidate.py"), "navigation-test",
                             out_dir=tmp_path / "run")
    assert 0.0 <= out["result"][0]["test"]["SR"] <= 1.0
    assert out["submission_result"]["completed"] == out["submission_result"]["total"]


def test_cli_predictions(scene, p_test, tmp_path):
    f = _write_parquet(tmp_path / "s.parquet", _truth_rows(p_test))
    res = CliRunner().invoke(evaluate_cmd, ["--split", "test", "--predictions", str(f), "--build", str(scene.parent),
                                            "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert "Top-1" in res.output and (tmp_path / "o" / "summary.json").is_file()


# -- agents in the loop ---------------------------------------------------------------------------


def test_reference_agent_runs_every_test_episode(scene, tmp_path):
    out = tmp_path / "run"
    res = evaluator.evaluate_agent(scene, "test", AGENT, out_dir=out)
    total = res["total"]
    assert total > 0 and res["completed"] == total and res["remaining"] == 0 and res["agent_failures"] == {}
    o = res["overall"]
    assert 0.0 <= o["SPL"]["value"] <= o["SR"]["value"] <= 1.0
    assert o["SR"]["value"] > 0.5  # last-seen-first on a quick build finds most targets
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == total
    steps = [json.loads(s) for s in (out / "steps.jsonl").read_text().splitlines()]
    assert steps and set(steps[0]) <= set(schemas.properties("agent_step"))
    assert json.loads((out / "progress.json").read_text())["status"] == "complete"
    # the example agent reports a belief with every action: scored for calibration per update
    beliefs = res["beliefs"]
    assert beliefs["invalid"] == 0 and beliefs["updates"] == len(steps)
    assert set(beliefs["strata"]["update"]) == {"initial", "after_update"}
    assert beliefs["strata"]["update"]["initial"]["_episodes"]["value"] == total
    assert 0.0 <= beliefs["overall"]["ECE"]["value"] <= 1.0


@pytest.mark.parametrize(("name", "code", "reason"), [
    ("exits", "import sys; sys.exit(3)", "agent_exited"),
    ("hangs", "import time; time.sleep(30)", "timeout"),
    ("garbage", "import sys, time; sys.stdout.write('hello\\n'); sys.stdout.flush(); time.sleep(30)", "protocol_error"),
    ("bad action", "import sys, json\nfor l in sys.stdin:\n    print(json.dumps({'action': 'JUMP'}), flush=True)",
     "invalid_action"),
])
def test_failing_agents_fail_their_episodes_and_the_run_goes_on(scene, tmp_path, name, code, reason):
    prog = tmp_path / "agent.py"
    prog.write_text(code + "\n")
    res = evaluator.evaluate_agent(scene, "test", [sys.executable, str(prog)], out_dir=tmp_path / "run", limit=3,
                                   time_limit_s=1.0)
    assert res["completed"] == 3 and res["remaining"] == 0
    assert res["overall"]["SR"]["value"] == 0.0 and res["overall"]["_episodes"]["value"] == 3
    assert res["overall"]["Agent failure rate"]["value"] == 1.0
    logged = [json.loads(x) for x in (tmp_path / "run" / "episodes.jsonl").read_text().splitlines()]
    assert all(r["failure"].startswith(reason) for r in logged), [r["failure"] for r in logged]


def test_default_agent_folder_is_removed_and_its_stderr_kept(scene, tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    prog = tmp_path / "agent.py"
    prog.write_text("import sys; sys.stderr.write('agent says goodbye\\n'); sys.exit(3)\n")
    evaluator.evaluate_agent(scene, "test", [sys.executable, str(prog)], out_dir=tmp_path / "run", limit=2,
                             time_limit_s=1.0)
    assert list((tmp_path / "tmp").iterdir()) == []  # no evoworld-agent-* folder left behind
    assert (tmp_path / "run" / "agent_stderr.log").read_text().count("agent says goodbye") == 2


def test_interrupted_run_reports_what_it_completed(scene, tmp_path, monkeypatch):
    calls = {"n": 0}
    real = evaluator.run_episode

    def stop_after_two(*args, **kwargs):
        if calls["n"] == 2:
            raise KeyboardInterrupt
        calls["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluator, "run_episode", stop_after_two)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        evaluator.evaluate_agent(scene, "test", AGENT, out_dir=out, limit=4)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] == 2 and summary["remaining"] == 2 and summary["status"] == "partial"
    assert json.loads((out / "progress.json").read_text())["status"] == "partial"


SPY = """
import json, os, sys
here = os.getcwd()
with open(os.path.join(here, "seen.json"), "a") as fh:
    fh.write(json.dumps({"argv": sys.argv, "env": dict(os.environ), "cwd": here}) + "\\n")
for line in sys.stdin:
    msg = json.loads(line)
    with open(os.path.join(here, "messages.jsonl"), "a") as fh:
        fh.write(line)
    if msg["type"] in ("reset", "observation"):
        print(json.dumps({"action": "EXPLORE"} if msg["type"] == "reset" else {"action": "NOT_FOUND"}), flush=True)
    if msg["type"] == "close":
        break
"""


def test_agent_gets_public_data_and_no_private_path(scene, tmp_path):
    prog = tmp_path / "spy.py"
    prog.write_text(SPY)
    out = tmp_path / "run"
    work = tmp_path / "agent"
    evaluator.evaluate_agent(scene, "test", [sys.executable, str(prog)], out_dir=out, limit=2, agent_workdir=work)
    assert not (out / "agent_work").exists()
    seen = (work / "seen.json").read_text()
    messages = (work / "messages.jsonl").read_text()
    build_root = str(scene.parent)
    for text in (seen, messages):
        assert build_root not in text and "/private" not in text and str(out) not in text
    info = json.loads(seen.splitlines()[0])
    assert set(info["env"]) <= {"PATH", "HOME", "TMPDIR", "LANG", "LC_ALL", "PYTHONUNBUFFERED",
                                "PYTHONDONTWRITEBYTECODE", "PWD", "LC_CTYPE"}
    public = set(schemas.columns_with("episode_public", "public"))
    private_only = (set(schemas.columns_with("episode_private", "private"))
                    | {"true_visible_fraction", "world_id"}) - {"episode_id"}
    for line in messages.splitlines():
        msg = json.loads(line)
        if msg["type"] == "reset":
            assert set(msg["episode"]) <= public
            assert all(set(h) <= set(schemas.columns_with("observation", "public")) for h in msg["history"])
        assert not private_only & set(_keys(msg))


def _keys(obj):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield k
            yield from _keys(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _keys(v)


def test_stopped_run_reports_partial_progress_and_resumes(scene, tmp_path):
    out = tmp_path / "run"
    evaluator.evaluate_agent(scene, "test", AGENT, out_dir=out, limit=2)
    partial = evaluator.summarize_run(scene, "test", out, limit=5)
    assert partial["completed"] == 2 and partial["remaining"] == 3 and partial["status"] == "partial"
    # a run killed mid-write leaves a torn last line: it is dropped and the episode rerun
    with (out / "episodes.jsonl").open("a") as fh:
        fh.write('{"episode_id": "ep_torn", "succ')
    res = evaluator.evaluate_agent(scene, "test", AGENT, out_dir=out, limit=5)
    assert res["completed"] == 5 and res["remaining"] == 0
    ids = [json.loads(x)["episode_id"] for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(ids) == len(set(ids)) == 5


def test_scene_folders_of_a_build(tmp_path):
    """One finder for both trees: a scene folder itself, or the scene folders of OUT; a folder
    without the tree is refused with a message naming it and the expected layout."""
    from evoworld_build.belief import public_scene_dirs
    from evoworld_build.errors import UsageError

    for name in ("evo-a", "evo-b"):
        (tmp_path / name / "private").mkdir(parents=True)
    (tmp_path / "evo-a" / "public").mkdir()
    assert evaluator.scene_dirs(tmp_path) == [tmp_path / "evo-a", tmp_path / "evo-b"]
    assert evaluator.scene_dirs(tmp_path / "evo-b") == [tmp_path / "evo-b"]
    assert public_scene_dirs(tmp_path) == [tmp_path / "evo-a"]
    with pytest.raises(UsageError, match=r"evo-b.*no scene build with a public tree.*OUT/<scene>/public/"):
        public_scene_dirs(tmp_path / "evo-b")
    with pytest.raises(UsageError, match=r"record evo-c: no scene build with a public tree"):
        public_scene_dirs(tmp_path, "evo-c")
    with pytest.raises(UsageError, match="build folder not found"):
        evaluator.scene_dirs(tmp_path / "missing")
