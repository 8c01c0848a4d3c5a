"""Many-scene releases: scenes manifests, streaming shards, local vs Ray, kill and resume.

The slow tests build a real 3-scene release (two release houses and one held-out house,
one query group per scene-day) with the local process pool (2 workers), again on a local
Ray cluster, and again through a CLI run that is SIGKILLed midway and resumed; all three
must give the same SHA256SUMS and private shards. ``EVOWORLD_SCALE_TEST_CACHE`` may name
a stage cache to keep between runs of these tests.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from evoworld_build import catalog, config, executors, parquet_io, release, scale, schemas
from evoworld_build.errors import ConfigError, SchemaError, UsageError
from tests.release_fixture import TEST_SEED

PAPER = config.MANIFESTS_DIR / "release" / "paper_scale.json"
#: Three houses of the default's room program, one of them held out (its navigation groups are N5).
SCENES = ["evo-house-003", "evo-house-012", "evo-heldout-005"]
#: Stages the Ray build and the killed build recompute in their own cache (the rest is
#: copied from the local build's cache): the last stage, so that the Ray workers and the
#: resumed run write every scene's episode shards themselves, and the audits and merge run
#: in full, while the test stays within a shared 2-core machine's budget.
RECOMPUTED = ("episodes",)


# -- fast ----------------------------------------------------------------------------------


def test_paper_scale_manifest_is_54_catalog_houses_with_heldout_homes():
    from evoworld_build import params

    ids = scale.load_scene_manifest(PAPER)
    assert len(ids) == len(set(ids)) == 54
    splits = [catalog.entry(s).split for s in ids]
    assert 0 < splits.count("heldout") < 54
    doc = json.loads(PAPER.read_text())
    assert doc["days"]["value"] == params.value("build/default", "days")
    assert doc["paper_totals"]["value"]["scene_days"] == 54 * doc["days"]["value"]


def test_scene_manifest_errors_name_file_and_entry(tmp_path):
    bad = tmp_path / "m.json"
    bad.write_text(json.dumps({"scenes": {"value": ["evo-house-000", "no-such-house"], "provenance": "authored"}}))
    with pytest.raises(ConfigError, match=r"no-such-house") as e:
        scale.load_scene_manifest(bad)
    assert str(bad) in str(e.value) and "1" in str(e.value)
    bad.write_text(json.dumps({"scenes": ["evo-house-000", "evo-house-000"]}))
    with pytest.raises(ConfigError, match="twice"):
        scale.load_scene_manifest(bad)
    bad.write_text(json.dumps({"houses": []}))
    with pytest.raises(ConfigError, match="lacks a list"):
        scale.load_scene_manifest(bad)
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        scale.load_scene_manifest(bad)


def test_executor_choice_is_checked():
    with pytest.raises(UsageError, match="--address"):
        executors.make_executor("local", address="auto")
    with pytest.raises(UsageError, match="unknown executor"):
        executors.make_executor("dask")
    assert executors.make_executor("local", workers=2).workers == 2


def _audit_rows(n: int, start: int = 0) -> pa.Table:
    rows = [{"episode_id": f"ep_{i:04d}", "family": "validity", "check": "c", "passed": i % 2 == 0,
             "value": float(i), "threshold": None, "detail": None, "action": None} for i in range(start, start + n)]
    return schemas.table_from_rows("audit_result", rows)


def test_shard_stream_cuts_fixed_names_and_is_deterministic(tmp_path, monkeypatch):
    real = release.release_params()
    monkeypatch.setattr(release, "release_params", lambda: {**real, "max_shard_rows": 3})
    outs = []
    for k in range(2):
        root = tmp_path / f"r{k}"
        s = release.ShardStream(root, "X", "train", 7, schema="audit_result", tree="analysis", config_hash="h",
                                version="0.1.0")
        s.write(_audit_rows(4))
        s.write(_audit_rows(3, 4))
        paths = s.close()
        assert [p.name for p in paths] == [f"train-0000{i}-of-00003.parquet" for i in range(3)]
        assert [pq.read_metadata(p).num_rows for p in paths] == [3, 3, 1]
        assert [(c.rel.split("/")[-1][:11], c.row_group, c.first_row, c.rows) for c in s.chunks] == [
            ("train-00000", 0, 0, 3), ("train-00001", 0, 0, 1), ("train-00001", 1, 1, 2), ("train-00002", 0, 0, 1)]
        back = pa.concat_tables([pq.read_table(p) for p in paths])
        assert back["episode_id"].to_pylist() == [f"ep_{i:04d}" for i in range(7)]
        stamp = parquet_io.file_stamp(paths[0])
        assert stamp["canary"] == release.canary() and stamp["schema"] == "audit_result"
        outs.append([p.read_bytes() for p in paths])
    assert outs[0] == outs[1]
    s = release.ShardStream(tmp_path / "r3", "X", "train", 2, schema="audit_result", tree="analysis",
                            config_hash="h", version="0.1.0")
    with pytest.raises(SchemaError, match="more rows"):
        s.write(_audit_rows(3))
    s.abort()
    assert not list((tmp_path / "r3").rglob("*.parquet"))


def test_public_stream_refuses_private_columns(tmp_path):
    s = release.ShardStream(tmp_path, "P", "train", 1, schema="audit_result", tree="public", config_hash="h",
                            version="0.1.0")
    with pytest.raises(SchemaError):
        s.write(_audit_rows(1))


def test_failed_unit_records_its_reason(tmp_path):
    job = scale.SceneJob("no-such-house", TEST_SEED, str(tmp_path / "cache"), str(tmp_path / "staging"), 1)
    out = scale.run_scene_job(job, progress=lambda sid, step: None)
    assert out["status"] == "failed" and "unknown scene id" in out["reason"]
    doc = json.loads((job.folder / scale.FAILED_MARKER).read_text())
    assert doc["reason"] == out["reason"] and "Traceback" in doc["traceback"]
    assert not (job.folder / scale.DONE_MARKER).exists()


def test_a_unit_runs_native_math_on_one_thread_and_the_patrol_in_one_process(monkeypatch):
    """Units run one per core: inside one, OpenBLAS (already loaded, or loaded later through
    the environment it reads) and the patrol use one thread / process; outside, the defaults."""
    from threadpoolctl import threadpool_info

    from evoworld_build import patrol

    for k in scale.NATIVE_THREAD_VARS:
        monkeypatch.delenv(k, raising=False)
    before = [i["num_threads"] for i in threadpool_info()]
    with scale.one_cpu():
        assert patrol._MAX_WORKERS == 1
        assert all(i["num_threads"] == 1 for i in threadpool_info())
        assert all(os.environ[k] == "1" for k in scale.NATIVE_THREAD_VARS)
    assert patrol._MAX_WORKERS is None
    assert [i["num_threads"] for i in threadpool_info()] == before
    assert not any(k in os.environ for k in scale.NATIVE_THREAD_VARS)


def test_completion_marker_must_match_the_job(tmp_path):
    job = scale.SceneJob("evo-house-003", TEST_SEED, str(tmp_path / "cache"), str(tmp_path / "staging"), 1)
    key = scale.job_key(job, scale.scene_config(job))
    other = scale.SceneJob("evo-house-003", TEST_SEED + 1, job.cache, job.staging, 1)
    assert scale.job_key(other, scale.scene_config(other)) != key
    two = scale.SceneJob("evo-house-003", TEST_SEED, job.cache, job.staging, 2)
    assert scale.job_key(two, scale.scene_config(two)) != key
    job.folder.mkdir(parents=True)
    (job.folder / scale.DONE_MARKER).write_text(json.dumps({"job_key": "stale"}))
    assert scale.completed(job, key) is None
    (job.folder / scale.DONE_MARKER).write_text(json.dumps({"job_key": key, "scene_id": job.scene_id}))
    assert scale.completed(job, key)["scene_id"] == job.scene_id


# -- real 3-scene releases (slow) ----------------------------------------------------------


def _seed_file(base: Path) -> Path:
    p = base / "seed.txt"
    p.write_text(str(TEST_SEED))
    return p


def _copy_cache(src: Path, dst: Path) -> None:
    """A copy of the local build's stage cache without the :data:`RECOMPUTED` stages."""
    for stage in sorted(p for p in src.iterdir() if p.is_dir() and p.name not in RECOMPUTED):
        shutil.copytree(stage, dst / stage.name, dirs_exist_ok=True, symlinks=True)
    assert not any((dst / s).exists() for s in RECOMPUTED)


def _sums(out: Path) -> str:
    (pub,) = [p for p in out.iterdir() if p.is_dir() and not p.name.startswith(".") and not p.name.endswith("private")]
    return (pub / "SHA256SUMS").read_text()


def _private_sums(out: Path) -> dict[str, str]:
    (priv,) = [p for p in out.iterdir() if p.name.endswith("-private")]
    return {p.relative_to(priv).as_posix(): release.sha256_file(p) for p in sorted((priv / "data").rglob("*.parquet"))}


def _release(base: Path, executor, cache: Path) -> Path:
    out = base / "out"
    builds, failed, _ = executors.build_scenes(SCENES, root_seed=TEST_SEED, cache=cache, staging=base / "staging",
                                               queries_per_day=1, executor=executor)
    assert failed == {}
    release.make_release("0.1.0", out, builds, root_seed=TEST_SEED, failed_scenes=failed)
    return out


@pytest.fixture(scope="module")
def local_build(tmp_path_factory):
    base = tmp_path_factory.mktemp("local")
    # The stage cache is content-addressed, so a cache kept from an earlier run may be reused.
    cache = Path(os.environ.get("EVOWORLD_SCALE_TEST_CACHE") or base / "cache")
    return _release(base, executors.LocalExecutor(2), cache), cache


@pytest.mark.slow
def test_local_release_holds_every_scene_and_n5(local_build):
    out, _ = local_build
    (pub,) = [p for p in out.iterdir() if p.is_dir() and not p.name.endswith("private") and not p.name.startswith(".")]
    assert release.verify_files(pub) == []
    summary = json.loads((pub / "audit" / "audit_summary.json").read_text())
    assert summary["passed"] and summary["scenes"] == sorted(SCENES) and summary["failed_scenes"] == {}
    assert all("seconds" not in c for c in summary["checks"])
    scenes = set()
    for path in (pub / "data").rglob("*.parquet"):
        if path.parent.name != "history":
            scenes |= set(pq.read_table(path, columns=["scene_id"])["scene_id"].to_pylist())
    assert scenes == set(SCENES)
    assert list((pub / "data" / "N5").glob("test-*.parquet"))


@pytest.mark.slow
def test_ray_release_is_byte_identical_to_local(local_build, tmp_path):
    out_local, cache = local_build
    _copy_cache(cache, tmp_path / "cache")
    out_ray = _release(tmp_path, executors.RayExecutor(workers=2), tmp_path / "cache")
    assert _sums(out_ray) == _sums(out_local)
    assert _private_sums(out_ray) == _private_sums(out_local)


@pytest.mark.slow
def test_killed_build_resumes_to_the_same_bytes(local_build, tmp_path):
    out_local, cache = local_build
    _copy_cache(cache, tmp_path / "cache")
    manifest = tmp_path / "scenes.json"
    manifest.write_text(json.dumps({"scenes": {"value": SCENES, "provenance": "authored"}}))
    out = tmp_path / "out"
    cmd = [sys.executable, "-c", "from evoworld_build.cli import main; main()", "release", "--version", "0.1.0",
           "--out", str(out), "--scenes-manifest", str(manifest), "--seed-file", str(_seed_file(tmp_path)),
           "--cache", str(tmp_path / "cache"), "--queries-per-day", "1", "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    staging = out / ".staging-evoworld-bench-0.1.0"
    deadline = time.time() + 1800
    while time.time() < deadline and proc.poll() is None:
        if list(staging.glob(f"*/{scale.DONE_MARKER}")):  # one scene done, others midway
            break
        time.sleep(0.5)
    assert proc.poll() is None, "the build finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "evoworld-bench-0.1.0").exists()
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert _sums(out) == _sums(out_local)
    assert _private_sums(out) == _private_sums(out_local)
    assert not staging.exists()
