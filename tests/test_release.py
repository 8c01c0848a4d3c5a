"""Release folder: Hugging Face layout, card, Croissant, checksums, canary, private bundle apart."""

from __future__ import annotations

import json
import re
import shutil

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from evoworld_build import params, release, schemas
from evoworld_build.errors import UsageError
from tests import release_fixture as rf


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    return rf.session_release(tmp_path_factory)


# -- fast ----------------------------------------------------------------------------------


def test_version_must_be_semantic():
    release.check_version("1.2.3")
    for bad in ("1.2", "v1.2.3", "01.2.3", "1.2.3-rc1"):
        with pytest.raises(UsageError):
            release.check_version(bad)


def test_release_refuses_a_public_seed(tmp_path):
    with pytest.raises(UsageError, match="public seed"):
        release.make_release("0.1.0", tmp_path, [], root_seed=int(params.value("build/default", "dev_root_seed")))


def test_a_second_run_of_the_same_release_stops_at_the_lock(tmp_path):
    from click.testing import CliRunner

    from evoworld_build.cli_release import release_group

    seed = tmp_path / "seed.txt"
    seed.write_text(str(rf.TEST_SEED))
    out = tmp_path / "out"
    public_dir, _ = release.folder_names(out, "0.1.0")
    with release.release_lock(out, public_dir) as lock:  # the first run, still going
        res = CliRunner().invoke(release_group, ["--version", "0.1.0", "--out", str(out), "--seed-file", str(seed)])
        assert res.exit_code != 0 and "another run is writing this release" in str(res.exception or res.output)
        assert str(lock) in str(res.exception or res.output)
        assert not (out / f".staging-{public_dir.name}").exists()  # it stopped before building anything
    assert not lock.exists()  # released and removed when the run ends
    with release.release_lock(out, public_dir):  # and free for the next run
        pass


def test_two_releases_sharing_one_staging_folder_do_not_run_together(tmp_path):
    from click.testing import CliRunner

    from evoworld_build.cli_release import release_group

    seed = tmp_path / "seed.txt"
    seed.write_text(str(rf.TEST_SEED))
    staging = tmp_path / "shared-staging"
    with release.staging_lock(staging) as lock:  # version 0.1.0 is building into it
        res = CliRunner().invoke(release_group, ["--version", "0.2.0", "--out", str(tmp_path / "out"),
                                                 "--seed-file", str(seed), "--staging", str(staging)])
        assert res.exit_code != 0 and "another run is using this staging folder" in str(res.exception or res.output)
        assert str(lock) in str(res.exception or res.output)
        assert not staging.exists()
    assert not lock.exists()
    with release.staging_lock(staging):
        pass


def test_a_lock_taken_on_a_file_its_holder_just_removed_is_retaken_at_the_path(tmp_path, monkeypatch):
    # Run B opens the lock file, run A ends (unlinks it and unlocks), run C creates and locks a
    # new file at the same path, then B's flock succeeds on the removed file. B must see that
    # the path no longer names its file, reopen it, and stop at C's lock.
    import fcntl

    path = tmp_path / ".release.lock"
    path.write_text("")
    real_flock = fcntl.flock
    third: list = []

    def flock_after_a_ends(fh, op):
        if not third:
            path.unlink()
            third.append(open(path, "a"))  # noqa: SIM115
            real_flock(third[0], fcntl.LOCK_EX | fcntl.LOCK_NB)
        return real_flock(fh, op)

    monkeypatch.setattr(fcntl, "flock", flock_after_a_ends)
    with pytest.raises(UsageError, match="the lock is held"):
        with release._flock(path, "another run is writing this release", "wait"):
            pass
    monkeypatch.setattr(fcntl, "flock", real_flock)
    real_flock(third[0], fcntl.LOCK_UN)
    third[0].close()
    with release._flock(path, "another run is writing this release", "wait"):  # free again
        assert path.exists()
    assert not path.exists()


def test_citations_cover_every_adapter():
    cites = release.citations()
    assert set(cites) == {"aras", "casas", "hd_epic", "homer", "opportunity", "parahome"}
    assert all(len(t) > 40 for t in cites.values())


def test_shard_names_follow_hf_layout():
    assert release.shard_name("train", 0, 1) == "train-00000-of-00001.parquet"
    assert release.shard_name("test", 2, 10) == "test-00002-of-00010.parquet"


# -- on the real release (slow) ------------------------------------------------------------


@pytest.mark.slow
def test_layout_public_only_and_private_bundle_apart(built):
    pub, priv = built
    assert not priv.is_relative_to(pub) and not pub.is_relative_to(priv)
    shards = sorted((pub / "data").rglob("*.parquet"))
    assert shards
    for path in shards:
        assert re.fullmatch(r"(train|val|test)-\d{5}-of-\d{5}\.parquet", path.name)
        schema = "observation" if path.parent.name == "history" else "episode_public"
        vis = schemas.visibility(schema)
        assert all(vis[c] in ("public", "analysis") for c in pq.read_schema(path).names)
        labels = [c for c in pq.read_schema(path).names if vis[c] == "analysis"]
        t = pq.read_table(path, columns=labels)
        filled = sum(t.num_rows - t[c].null_count for c in labels)
        if not path.name.startswith("train-"):
            assert filled == 0, path  # training labels in train files only
        elif schema == "episode_public":
            assert filled > 0, path
    assert (priv / "data").is_dir() and (priv / "scenes").is_dir()
    assert not list(pub.rglob("*private*"))
    for name in ("README.md", "croissant.json", "release_manifest.json", "SHA256SUMS", "assumptions.json",
                 "audit/audit_summary.json", "figures/change_density.png"):
        assert (pub / name).is_file(), name
    assert list((pub / "sources").glob("*.json"))


@pytest.mark.slow
def test_card_front_matter_and_sources(built):
    import yaml

    pub, _ = built
    text = (pub / "README.md").read_text()
    front = yaml.safe_load(text.split("---")[1])
    assert front["license"] == params.value("release/release", "license")
    configs = {c["config_name"] for c in front["configs"]}
    assert {"P", "history"} <= configs
    for info in front["dataset_info"]:
        for split in info["splits"]:
            files = sorted((pub / "data" / info["config_name"]).glob(f"{split['name']}-*.parquet"))
            assert sum(pq.read_metadata(f).num_rows for f in files) == split["num_examples"]
    for name in ("ARAS", "CASAS", "HD-EPIC", "ParaHome", "OPPORTUNITY"):
        assert name in text
    assumptions = json.loads((pub / "assumptions.json").read_text())
    assert "tasks/tasks" in assumptions and "provenance" in assumptions["tasks/tasks"]["protocol_mix"]


@pytest.mark.slow
def test_loads_with_datasets_and_duckdb(built):
    import datasets
    import duckdb

    pub, _ = built
    ds = datasets.load_dataset("parquet", data_dir=str(pub / "data" / "P"))
    assert set(ds) == {"train", "validation", "test"}  # datasets maps the file prefix "val" to "validation"
    for split in ds:
        prefix = {"validation": "val"}.get(split, split)
        files = sorted((pub / "data" / "P").glob(f"{prefix}-*.parquet"))
        assert ds[split].num_rows == sum(pq.read_metadata(f).num_rows for f in files)
    assert "candidate_states" in ds["train"].column_names
    n = duckdb.sql(f"SELECT count(*) FROM '{pub}/data/P/*.parquet'").fetchall()[0][0]
    assert n == sum(ds[s].num_rows for s in ds)
    joined = duckdb.sql(
        f"SELECT count(*) FROM (SELECT unnest(history_evidence_ids) AS e FROM '{pub}/data/P/train-*.parquet') h "
        f"JOIN '{pub}/data/history/train-*.parquet' o ON o.evidence_id = h.e").fetchall()[0][0]
    assert joined > 0


@pytest.mark.slow
def test_croissant_validates_with_per_file_sha256(built):
    pub, _ = built
    release.validate_croissant(pub / "croissant.json")
    doc = json.loads((pub / "croissant.json").read_text())
    files = {f["contentUrl"]: f["sha256"] for f in doc["distribution"]}
    shards = sorted((pub / "data").rglob("*.parquet"))
    assert set(files) == {p.relative_to(pub).as_posix() for p in shards}
    for p in shards:
        assert files[p.relative_to(pub).as_posix()] == release.sha256_file(p)
    assert any(k.startswith("rai:") for k in doc)


@pytest.mark.slow
def test_verify_files_passes_and_detects_tampering(built, tmp_path):
    pub, priv = built
    assert release.verify_files(pub) == []
    cpub, _ = rf.copy_release(pub, priv, tmp_path)
    target = next((cpub / "data" / "P").glob("train-*.parquet"))
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0xFF
    target.write_bytes(bytes(data))
    (cpub / "extra.txt").write_text("not listed")
    problems = release.verify_files(cpub)
    assert any("data/P/train" in p and "checksum" in p for p in problems)
    assert any("extra.txt" in p for p in problems)


@pytest.mark.slow
def test_canary_in_every_release_file(built, tmp_path):
    from audits import inputs, runner

    pub, priv = built
    canary = params.value("release/release", "canary").encode()
    assert all(canary in p.read_bytes() for p in pub.rglob("*") if p.is_file())
    cpub, cpriv = rf.copy_release(pub, priv, tmp_path)
    readme = cpub / "README.md"
    readme.write_text(readme.read_text().replace(canary.decode(), "removed"))
    rep = runner.run(inputs.load_release(cpub, cpriv, rf.TEST_SEED), ["canary_in_every_file"])
    assert not rep.passed
    assert "README.md" in (rep.summary[0].first_failure or "")


@pytest.mark.slow
def test_test_split_nulls_analysis_labels(built):
    from evoworld_build import parquet_io

    _, priv = built
    scene = next((priv / "scenes").iterdir())
    events = parquet_io.read_table(scene / "worlds" / "worlds" / "routine.parquet", schema="world_event")
    assert events["prior_refs"].null_count < events.num_rows
    nulled = release.null_analysis_labels(events, "world_event", "test")
    assert nulled["prior_refs"].null_count == nulled.num_rows
    assert nulled["t"].equals(events["t"])
    assert release.null_analysis_labels(events, "world_event", "train").equals(events)


@pytest.mark.slow
def test_cli_release_verify(built, tmp_path):
    from click.testing import CliRunner

    from evoworld_build.cli_release import release_group

    pub, priv = built
    seed = tmp_path / "seed.txt"
    seed.write_text(str(rf.TEST_SEED))
    res = CliRunner().invoke(release_group, ["verify", str(pub), "--seed-file", str(seed)])
    assert res.exit_code == 0, res.output
    assert "verified" in res.output
    shutil.rmtree(tmp_path / "x", ignore_errors=True)


@pytest.mark.slow
def test_card_reports_solvability_and_private_bundle_keeps_the_report(built):
    pub, priv = built
    card = (pub / "README.md").read_text()
    assert "## Solvability and baselines" in card
    doc = json.loads((priv / "audit" / "solvability.json").read_text())
    assert doc["gate"]["passed"] and doc["gate"]["episodes"] > 0
    assert f"solved {doc['gate']['solved']} of {doc['gate']['episodes']}" in card
    assert "| Last Seen |" in card and "static SR" in card
    # The report (with per-episode run details) stays private: no public file carries it.
    assert not list(pub.rglob("solvability*"))


def _layout_of(pub, priv, scene_id):
    """The shard layout of a one-scene release, read back from its files (every row group is
    the scene's)."""
    chunks = []
    for tree, root in (("public", pub), ("private", priv)):
        for path in sorted((root / "data").rglob("*.parquet")):
            meta = pq.ParquetFile(path).metadata
            first = 0
            for g in range(meta.num_row_groups):
                n = meta.row_group(g).num_rows
                chunks.append(release.Chunk(tree, path.parent.name, path.name.split("-")[0],
                                            path.relative_to(root).as_posix(), g, first, n))
                first += n
    return release.ShardLayout(sizes={}, chunks={scene_id: chunks})


@pytest.mark.slow
def test_release_audit_finds_a_private_id_planted_in_a_public_history_row(built, tmp_path):
    """The release-level private-id scan reads each scene's own rows of a shard (not whole
    files per scene) and still finds a slot id written into one public history row."""
    from evoworld_build import catalog
    from evoworld_build.replay import SceneIndex

    scene = catalog.default_scene_id()
    pub, priv = rf.copy_release(*built, tmp_path)
    layout = _layout_of(pub, priv, scene)
    ok, summary = release.audit_release(pub, priv, layout, rf.TEST_SEED, tmp_path / "a1", workers=1)
    assert summary["private_values"]["passed"], summary["private_values"]
    slot = SceneIndex.load(priv / "scenes" / scene / "index").slots.slot_id.iloc[0]
    path = rf.shard(pub, "history", "train")

    def plant(t):
        ids = t["frame_id"].to_pylist()
        ids[len(ids) // 2] = slot
        return t.set_column(t.column_names.index("frame_id"), "frame_id", pa.array(ids, t.schema.field("frame_id").type))

    rf.rewrite(path, plant)
    ok, summary = release.audit_release(pub, priv, _layout_of(pub, priv, scene), rf.TEST_SEED, tmp_path / "a2",
                                        workers=1)
    assert not ok
    assert not summary["private_values"]["passed"]
    assert slot in summary["private_values"]["first_failure"] or path.name in summary["private_values"]["first_failure"]


@pytest.mark.slow
def test_release_written_by_two_pool_workers_is_byte_identical(built, tmp_path):
    """Shards are written one (config, split) per pool task and the release audit runs one
    scene slice per task: the bytes must not depend on the worker count."""
    pub, priv = built
    builds, report = rf.builds_of(pub)
    res = release.make_release("0.1.0", tmp_path / "out", builds, root_seed=rf.TEST_SEED, solvability=report,
                               workers=2)

    def digest(root):
        return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    assert (res.public_dir / "SHA256SUMS").read_bytes() == (pub / "SHA256SUMS").read_bytes()
    assert digest(res.public_dir) == digest(pub)
    a, b = digest(res.private_dir / "data"), digest(priv / "data")
    assert a == b and a


def test_unsolvable_episode_excludes_its_whole_pair_group():
    """An episode the oracle cannot solve takes every episode of its pair group out of the
    release (all three worlds), and nothing else."""
    from tests.evaluation_fixtures import built_scene

    scene = built_scene()
    rows = pq.read_table(sorted((scene / "public" / "test" / "N1").glob("*.parquet"))[0],
                         columns=["episode_id", "pair_group_id"]).to_pylist()
    bad = rows[0]
    group = {r["episode_id"] for r in rows if r["pair_group_id"] == bad["pair_group_id"]}
    out = release.unsolvable_exclusions([scene], {bad["episode_id"]})
    assert set(out) == group and len(group) == 3
    assert set(out.values()) == {release.UNSOLVABLE}
    assert release.unsolvable_exclusions([scene], set()) == {}


def test_card_says_how_many_unsolvable_episodes_were_excluded():
    from evoworld_build import solvability

    gate = {"solved": 98, "episodes": 100, "passed": False, "splits": ["test"], "sampled_per_protocol": None,
            "failures": [{"episode_id": "ep_a"}, {"episode_id": "ep_b"}], "unsolvable_excluded": ["ep_a", "ep_b"]}
    text = "\n".join(solvability.card_section({"gate": gate, "tables": {}}))
    assert "passed after excluding 2 unsolvable episodes" in text
    assert "solvability_oracle" in text
    gate["unsolvable_excluded"] = []
    assert "gate FAILED" in "\n".join(solvability.card_section({"gate": gate, "tables": {}}))


def test_release_gate_excludes_a_few_unsolvable_episodes_and_fails_on_many():
    ok = {"passed": True, "episodes": 100, "failures": []}
    assert release.unsolvable_to_exclude(ok, 0.02) == []
    few = {"passed": False, "episodes": 100, "failures": [{"episode_id": "ep_b"}, {"episode_id": "ep_a"}]}
    assert release.unsolvable_to_exclude(few, 0.02) == ["ep_a", "ep_b"]
    many = {"passed": False, "episodes": 100, "failures": [{"episode_id": f"ep_{i}"} for i in range(3)]}
    assert release.unsolvable_to_exclude(many, 0.02) is None
    nothing_checked = {"passed": False, "episodes": 0, "failures": []}
    assert release.unsolvable_to_exclude(nothing_checked, 0.02) is None


def test_build_drops_the_pair_groups_of_unsolvable_episodes(tmp_path):
    """build-scene's gate: a few unsolvable episodes leave the published shards with their
    pair groups (public and private alike)."""
    from evoworld_build import parquet_io, solvability
    from tests.evaluation_fixtures import built_scene

    scene = tmp_path / built_scene().name
    shutil.copytree(built_scene(), scene, symlinks=True)
    n1 = sorted((scene / "public" / "test" / "N1").glob("*.parquet"))[0]
    rows = pq.read_table(n1, columns=["episode_id", "pair_group_id"]).to_pylist()
    bad = rows[0]["episode_id"]
    group = {r["episode_id"] for r in rows if r["pair_group_id"] == rows[0]["pair_group_id"]}
    before = {t: sum(pq.read_metadata(p).num_rows for p in (scene / t).rglob("*.parquet")) for t in ("public", "private")}
    gate = {"passed": False, "episodes": 100, "failures": [{"episode_id": bad}]}
    assert solvability.exclude_unsolvable(scene, gate) == {"unsolvable_removed": 1, "episodes_removed": 3}
    after = {t: sum(pq.read_metadata(p).num_rows for p in (scene / t).rglob("*.parquet")) for t in ("public", "private")}
    assert before["public"] - after["public"] == 3 == before["private"] - after["private"]
    for tree in ("public", "private"):
        left = {e for p in (scene / tree).rglob("*.parquet") if p.parent.name != "history"
                for e in pq.read_table(p, columns=["episode_id"])["episode_id"].to_pylist()}
        assert not left & group
    # the stamped schema metadata survives the rewrite
    assert parquet_io.read_table(n1, schema="episode_public").num_rows == len(rows) - 3
    # too many failures: nothing is dropped (the build then fails), and a passed gate drops nothing
    many = {"passed": False, "episodes": 100, "failures": [{"episode_id": f"ep_{i}"} for i in range(5)]}
    assert solvability.exclude_unsolvable(scene, many) is None
    assert solvability.exclude_unsolvable(scene, {"passed": True, "episodes": 100, "failures": []}) == {}
