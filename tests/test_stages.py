"""The stage runner: cache hits, downstream re-runs, resume after a kill, byte-identical runs."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import textwrap

import pyarrow as pa
import pytest

from evoworld_build import parquet_io, schemas
from evoworld_build.errors import StageError
from evoworld_build.stages import Stage, config_hash, run_pipeline

CALLS: list[str] = []


def make_predictions(ctx):
    CALLS.append("make")
    rng = ctx.rng("rows")
    n = ctx.config["n"]
    rows = [{"episode_id": f"e{i}", "state_id": f"s{int(rng.integers(0, 5))}",
             "probability": float(rng.random())} for i in range(n)]
    table = schemas.table_from_rows("submission_prediction", rows)
    parquet_io.write_table(table, ctx.out / "pred.parquet", schema="submission_prediction",
                           tree="public", config_hash=config_hash(ctx.config))
    return {"rows": n}


def summarize(ctx):
    CALLS.append("summarize")
    table = parquet_io.read_table(ctx.inputs["make"] / "pred.parquet")
    total = pa.compute.sum(table["probability"]).as_py()
    parquet_io.atomic_write_json(ctx.out / "summary.json", {"total": round(total, 9),
                                                            "scale": ctx.config["scale"]})
    return {"rows": table.num_rows}


PIPE = [Stage("make", make_predictions, config_keys=("n",)),
        Stage("summarize", summarize, inputs=("make",), config_keys=("scale",))]


def _hashes(result):
    out = {}
    for name, folder in result.outputs.items():
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                out[f"{name}/{f.name}"] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def test_rerun_is_a_cache_hit(tmp_path):
    CALLS.clear()
    cfg = {"n": 5, "scale": 1}
    first = run_pipeline(PIPE, config=cfg, root_seed=123456, cache=tmp_path)
    assert [r.cache for r in first.records] == ["miss", "miss"]
    second = run_pipeline(PIPE, config=cfg, root_seed=123456, cache=tmp_path)
    assert [r.cache for r in second.records] == ["hit", "hit"]
    assert CALLS == ["make", "summarize"]
    assert second.records[0].counts == {"rows": 5}


def test_changed_config_reruns_that_stage_and_downstream_only(tmp_path):
    cfg = {"n": 5, "scale": 1}
    run_pipeline(PIPE, config=cfg, root_seed=123456, cache=tmp_path)
    only_down = run_pipeline(PIPE, config={"n": 5, "scale": 2}, root_seed=123456, cache=tmp_path)
    assert [r.cache for r in only_down.records] == ["hit", "miss"]
    both = run_pipeline(PIPE, config={"n": 6, "scale": 2}, root_seed=123456, cache=tmp_path)
    assert [r.cache for r in both.records] == ["miss", "miss"]


def test_same_seed_byte_identical_other_seed_differs(tmp_path):
    cfg = {"n": 20, "scale": 1}
    a = run_pipeline(PIPE, config=cfg, root_seed=987654, cache=tmp_path / "a")
    b = run_pipeline(PIPE, config=cfg, root_seed=987654, cache=tmp_path / "b")
    c = run_pipeline(PIPE, config=cfg, root_seed=987655, cache=tmp_path / "c")
    assert _hashes(a) == _hashes(b)
    assert _hashes(a)["make/pred.parquet"] != _hashes(c)["make/pred.parquet"]


def test_failed_stage_leaves_no_entry_and_resumes(tmp_path):
    def broken(ctx):
        (ctx.out / "partial.txt").write_text("half")
        raise RuntimeError("boom")

    pipe = [PIPE[0], Stage("summarize", broken, inputs=("make",))]
    with pytest.raises(RuntimeError, match="boom"):
        run_pipeline(pipe, config={"n": 3, "scale": 1}, root_seed=123456, cache=tmp_path)
    assert not list((tmp_path / "summarize").iterdir())
    again = run_pipeline(PIPE, config={"n": 3, "scale": 1}, root_seed=123456, cache=tmp_path)
    assert [r.cache for r in again.records] == ["hit", "miss"]


def test_sigkill_midway_then_resume(tmp_path):
    """A run killed inside a stage leaves no entry for it; the rerun resumes from there."""
    script = textwrap.dedent(f"""
        import time
        from evoworld_build.stages import Stage, run_pipeline
        from tests.test_stages import PIPE
        def slow(ctx):
            (ctx.out / "partial.txt").write_text("half")
            print("inside", flush=True)
            time.sleep(60)
        run_pipeline([PIPE[0], Stage("summarize", slow, inputs=("make",), config_keys=("scale",))],
                     config={{"n": 4, "scale": 1}}, root_seed=123456, cache={str(tmp_path)!r})
    """)
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout.readline().strip() == "inside"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert not [p for p in (tmp_path / "summarize").iterdir() if not p.name.startswith(".")]
    resumed = run_pipeline(PIPE, config={"n": 4, "scale": 1}, root_seed=123456, cache=tmp_path)
    assert [r.cache for r in resumed.records] == ["hit", "miss"]
    assert [p.name for p in (tmp_path / "summarize").iterdir()] == [resumed.records[1].key]


def test_external_inputs_enter_the_key(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("one")

    def copy(ctx):
        parquet_io.atomic_write_text(ctx.out / "copy.txt", ctx.inputs["raw"].read_text())
        return {}

    pipe = [Stage("copy", copy, inputs=("raw",), uses_seed=False)]
    r1 = run_pipeline(pipe, config={}, root_seed=1, cache=tmp_path / "c", external={"raw": src})
    src.write_text("two")
    r2 = run_pipeline(pipe, config={}, root_seed=1, cache=tmp_path / "c", external={"raw": src})
    assert r2.records[0].cache == "miss" and r1.records[0].key != r2.records[0].key


def test_pipeline_declaration_errors_are_clear(tmp_path):
    with pytest.raises(StageError, match="reads \\['nope'\\]"):
        run_pipeline([Stage("x", make_predictions, inputs=("nope",))], config={}, root_seed=1,
                     cache=tmp_path)
    with pytest.raises(StageError, match="needs config keys \\['n'\\]"):
        run_pipeline(PIPE, config={}, root_seed=1, cache=tmp_path)


def test_cache_key_does_not_contain_the_seed(tmp_path):
    seed = 424242424
    run_pipeline(PIPE, config={"n": 2, "scale": 1}, root_seed=seed, cache=tmp_path)
    for f in tmp_path.rglob("*"):
        assert str(seed) not in f.name
        if f.is_file():
            assert str(seed).encode() not in f.read_bytes()


def test_two_processes_running_one_stage_do_not_break_each_other(tmp_path):
    """Parallel builds share a cache: a live run's temp folder is never deleted by another."""
    script = textwrap.dedent(f"""
        from evoworld_build.stages import run_pipeline
        from tests.test_stages import PIPE
        r = run_pipeline(PIPE, config={{"n": 50, "scale": 3}}, root_seed=123456, cache={str(tmp_path)!r})
        print(r.records[-1].key)
    """)
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    procs = [subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env)
             for _ in range(3)]
    keys = {p.communicate(timeout=60)[0].strip() for p in procs}
    assert all(p.returncode == 0 for p in procs)
    assert len(keys) == 1
    entries = [p.name for p in (tmp_path / "summarize").iterdir()]
    assert entries == [keys.pop()]
