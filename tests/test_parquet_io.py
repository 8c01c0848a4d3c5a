"""Atomic, stamped Parquet IO that keeps public and private apart."""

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
from evoworld_build.errors import ManifestMismatchError, SchemaError, VisibilityError


def _episodes(n: int = 3) -> pa.Table:
    rows = [{"schema_version": "1.0.0", "episode_id": f"ep{i}", "query_id": f"q{i}",
             "pair_group_id": "g", "split": "train", "task_type": "N1", "scene_id": "s",
             "household_id": "h", "object_id": "o", "target_category": "mug",
             "target_description": "the red mug", "query_time": 3600.0 * i,
             "start_pose": [1.0, 2.0, 0.0, 0.5], "candidate_states": ["a", "unknown"],
             "budget_path_m": 100.0, "budget_inspections": 10, "budget_time_s": 3600.0,
             "success_radius_m": 1.0} for i in range(n)]
    return schemas.table_from_rows("episode_public", rows)


def test_training_labels_go_to_public_train_files_only(tmp_path):
    labelled = _episodes().set_column(schemas.arrow_schema("episode_public").get_field_index("label_state"),
                                      "label_state", pa.array(["a", "unknown", "a"]))
    parquet_io.write_table(labelled, tmp_path / "public" / "train.parquet", schema="episode_public",
                           tree="public", split="train")
    for split in ("val", "test", None):
        with pytest.raises(VisibilityError, match="label_state.*training labels"):
            parquet_io.write_table(labelled, tmp_path / "public" / f"{split}.parquet", schema="episode_public",
                                   tree="public", split=split)
    assert sorted(p.name for p in (tmp_path / "public").iterdir()) == ["train.parquet"]  # nothing half-written
    # an all-null label column is fine anywhere (the column exists in every split's files)
    parquet_io.write_table(_episodes(), tmp_path / "public" / "test.parquet", schema="episode_public",
                           tree="public", split="test")


def test_round_trip_keeps_schema_and_stamp(tmp_path):
    table = _episodes()
    path = parquet_io.write_table(table, tmp_path / "public" / "ep.parquet",
                                  schema="episode_public", tree="public", config_hash="abc")
    back = parquet_io.read_table(path, schema="episode_public", config_hash="abc")
    assert back.schema.remove_metadata().equals(schemas.arrow_schema("episode_public").remove_metadata())
    assert back.to_pylist() == table.to_pylist()
    stamp = parquet_io.file_stamp(path)
    assert stamp["schema_id"] == "urn:evoworld:schema:episode_public"
    assert stamp["schema_version"] == schemas.schema_version("episode_public") and stamp["tree"] == "public"
    assert stamp["config_hash"] == "abc" and stamp["code_version"]


def test_reading_with_another_config_hash_fails(tmp_path):
    path = parquet_io.write_table(_episodes(), tmp_path / "ep.parquet", schema="episode_public",
                                  tree="public", config_hash="abc")
    with pytest.raises(ManifestMismatchError, match="another configuration"):
        parquet_io.read_table(path, config_hash="xyz")
    with pytest.raises(ManifestMismatchError, match="another schema"):
        parquet_io.read_table(path, schema="query")


def test_private_column_refused_in_public_tree(tmp_path):
    row = {"evidence_id": "ev", "household_id": "h", "t": 5.0, "object_id": "o", "state_id": "s",
           "outcome": "seen", "confidence": 0.9, "coverage": 0.8, "new_coverage": 0.8,
           "source": "patrol", "world_id": "w-routine"}
    table = schemas.table_from_rows("observation", [row])
    target = tmp_path / "public" / "leak.parquet"
    with pytest.raises(VisibilityError, match="field 'world_id'.*private column to the public tree"):
        parquet_io.write_table(table, target, schema="observation", tree="public")
    assert not target.exists()
    public_cols = schemas.columns_with("observation", "public")
    parquet_io.write_table(table.select(public_cols), target, schema="observation", tree="public")
    assert "world_id" not in parquet_io.read_table(target, schema="observation").column_names
    parquet_io.write_table(table, tmp_path / "private" / "ok.parquet", schema="observation",
                           tree="private")


def test_analysis_column_refused_in_public_tree(tmp_path):
    table = schemas.table_from_rows("query", [
        {"query_id": "q", "household_id": "h", "scene_id": "s", "object_id": "o", "category": "mug",
         "query_time": 1.0, "candidate_states": ["unknown"], "start_pose": [0, 0, 0, 0],
         "sampling": "natural"}])
    with pytest.raises(VisibilityError, match="field 'sampling'"):
        parquet_io.write_table(table, tmp_path / "q.parquet", schema="query", tree="public")


def test_same_table_same_bytes(tmp_path):
    a = parquet_io.write_table(_episodes(), tmp_path / "a.parquet", schema="episode_public", tree="public")
    b = parquet_io.write_table(_episodes(), tmp_path / "b.parquet", schema="episode_public", tree="public")
    assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()


def test_failed_write_leaves_no_file(tmp_path, monkeypatch):
    def boom(table, where, **kw):
        with open(where, "wb") as fh:
            fh.write(b"PAR1 half a file")
        raise OSError("disk full")

    monkeypatch.setattr(parquet_io.pq, "write_table", boom)
    with pytest.raises(OSError, match="disk full"):
        parquet_io.write_table(_episodes(), tmp_path / "x.parquet", schema="episode_public", tree="public")
    assert list(tmp_path.iterdir()) == []


def test_write_killed_midway_leaves_no_file(tmp_path):
    """SIGKILL during a write: the target never exists, and the next write cleans up."""
    target = tmp_path / "big.json"
    script = textwrap.dedent(f"""
        import time
        from evoworld_build import parquet_io
        with parquet_io.atomic_path({str(target)!r}) as tmp:
            tmp.write_bytes(b"x" * 1000)
            print("writing", flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    assert not target.exists()
    leftovers = list(tmp_path.glob(".big.json.*.tmp"))
    assert len(leftovers) == 1  # SIGKILL cannot clean up; the next write does
    parquet_io.atomic_write_json(target, {"ok": True})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.json"]


def test_json_documents_are_validated_and_canonical(tmp_path):
    with pytest.raises(SchemaError, match="does not match schema 'release_manifest'"):
        parquet_io.atomic_write_json(tmp_path / "m.json", {"schema": "release_manifest"},
                                     schema="release_manifest")
    assert not (tmp_path / "m.json").exists()
    parquet_io.atomic_write_json(tmp_path / "d.json", {"b": 1, "a": [1, 2]})
    assert (tmp_path / "d.json").read_text() == '{\n  "a": [\n    1,\n    2\n  ],\n  "b": 1\n}\n'


def test_unstamped_file_is_rejected(tmp_path):
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"a": [1]}), tmp_path / "raw.parquet")
    with pytest.raises(SchemaError, match="no evoworld metadata"):
        parquet_io.read_table(tmp_path / "raw.parquet")

