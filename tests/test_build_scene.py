"""End to end: `evoworld build-scene` on the built-in default house, as `make build-scene` runs it."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from audits import seed_leak
from evoworld_build import catalog, cli, params, schemas
from tests.conftest import shared_stage_cache

STAGES = ["scene", "scene_index", "priors", "worlds", "patrol", "episodes"]
QUICK = ["--queries-per-day", "2"]


def _build(base: Path, *extra: str, cache: Path | None = None):
    scene = catalog.default_scene_id()
    cache = cache or shared_stage_cache()
    args = ["build-scene", scene, "--out", str(base / "out"), "--cache", str(cache), *QUICK, *extra]
    result = CliRunner().invoke(cli.main, args)
    assert result.exit_code == 0, result.output
    return base / "out" / scene, result


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    base = tmp_path_factory.mktemp("build")
    scene_out, first = _build(base)
    _, second = _build(base)
    return scene_out, first, second


def _tables(root: Path, tree: str, family: str | None = None):
    pattern = f"*/{family}/*.parquet" if family else "*/*/*.parquet"
    return {p: pq.read_table(p) for p in sorted((root / tree).glob(pattern))}


def test_report_lists_every_stage_and_protocol(built):
    scene_out, first, _ = built
    report = json.loads((scene_out / "build_report.json").read_text())
    assert set(report["stages"]) == set(STAGES)
    families = {k.split("/")[0] for k in report["episodes"]["episodes"]}
    assert {"P", "N1", "N2", "N3", "N4", "EQA"} <= families
    assert "rejected by reason" in first.output and "episodes by protocol and split" in first.output


def test_report_carries_the_solvability_gate(built):
    """The build runs the gate: the oracle solves every retained test episode, the reference
    agent and Last Seen are scored per world variant, and the run logs stay out of public/."""
    scene_out, first, _ = built
    section = json.loads((scene_out / "build_report.json").read_text())["solvability"]
    gate = section["gate"]
    assert gate["passed"] and gate["solved"] == gate["episodes"] > 0
    methods = {row["method"] for row in section["paired_worlds"]}
    assert {"last_seen", "reference", "oracle_current_state"} <= methods
    assert (scene_out / "solvability" / "solvability.json").is_file()
    assert not list((scene_out / "public").rglob("solvability*"))
    assert "solvability gate: passed" in first.output
    gains = section["paired_gains"]
    assert gains["gain_reference"] == "planner_last_seen"
    assert {row["method"] for row in gains["rows"]} == {"last_seen", "reference"}
    assert "routine - random" in first.output
    # the agents ran after the gate's exclusions: every scored episode is a published one
    published = {e for t in _tables(scene_out, "private").values() for e in t["episode_id"].to_pylist()}
    for log in (scene_out / "solvability" / "runs" / "test").glob("*/episodes.jsonl"):
        scored = {json.loads(line)["episode_id"] for line in log.read_text().splitlines()}
        assert scored and scored <= published, (log, len(scored - published))


def test_rerun_is_all_cache_hits(built):
    scene_out, _, second = built
    log = json.loads((scene_out / "run_log.json").read_text())
    assert [s["cache"] for s in log["stages"]] == ["hit"] * len(STAGES)
    assert "hit" in second.output


def test_public_tree_holds_only_public_columns(built):
    scene_out, _, _ = built
    public = _tables(scene_out, "public")
    assert public
    for path, table in public.items():
        schema = json.loads(table.schema.metadata[b"evoworld"])["schema"]
        labels = set(schemas.columns_with(schema, "analysis"))
        assert set(table.column_names) <= set(schemas.columns_with(schema, "public")) | labels, path
        split = path.relative_to(scene_out / "public").parts[0]
        for c in labels & set(table.column_names):  # training labels hold values in train only
            assert split == "train" or table[c].null_count == table.num_rows, (path, c)


def test_train_episodes_carry_the_label_the_evaluator_scores(built):
    from evoworld_build import belief

    scene_out, _, _ = built
    truth = {r["episode_id"]: r["current_state"] for t in _tables(scene_out, "private").values()
             for r in t.select(["episode_id", "current_state"]).to_pylist()}
    n_labelled = 0
    for path, t in _tables(scene_out, "public").items():
        if "label_state" not in t.column_names:
            continue
        split = path.relative_to(scene_out / "public").parts[0]
        for r in t.select(["episode_id", "candidate_states", "label_state"]).to_pylist():
            want = None
            if split == "train" and truth[r["episode_id"]] is not None:
                want = truth[r["episode_id"]] if truth[r["episode_id"]] in r["candidate_states"] else "unknown"
            assert r["label_state"] == want, (path, r["episode_id"])
            n_labelled += want is not None
    assert n_labelled > 100
    # the reference belief learns from them (fitted on public files only)
    eps, hist = belief.read_public_split(scene_out, "train")
    assert len(belief.labelled_queries(eps, hist)) > 50


def test_no_public_file_reveals_the_root_seed(built):
    scene_out, _, _ = built
    seed = params.value("build/default", "dev_root_seed")
    files = [p for p in (scene_out / "public").rglob("*") if p.is_file()]
    assert files and seed_leak.find_seed_anywhere(files, seed) == []
    # The check itself finds a seed when one is there.
    probe = scene_out.parent / "probe.txt"
    probe.write_text(f"seed={seed}")
    assert seed_leak.find_seed_anywhere([probe], seed) == [(str(probe), "decimal")]


def test_seed_check_matches_whole_numbers_only(tmp_path):
    """Public ids are hex hashes: the seed's hex digits inside a longer hex id are chance (the
    dev seed's 0x1352505 sat inside ev_1e1352505e064f49), the seed as a value is a leak."""
    import pyarrow as pa

    seed = 20260101
    cases = {"chance": (["ev_1e1352505e064f49", "ev_120260101f"], []),
             "hex": (["ev_00", "seed 0x1352505"], ["column c (text)"]),
             "decimal": (["seed=20260101"], ["column c (text)"])}
    for name, (values, expected) in cases.items():
        path = tmp_path / f"{name}.parquet"
        pq.write_table(pa.table({"c": values}), path)
        assert seed_leak._parquet_values_hit(path, seed) == expected, name
    text = tmp_path / "card.md"
    text.write_text("checksum 9f1352505ab, run 120260101")
    assert seed_leak.find_seed([text], seed) == []
    text.write_text("hex seed: 1352505")
    assert seed_leak.find_seed([text], seed) == [(str(text), "hex")]


def test_histories_end_at_the_query(built):
    scene_out, _, _ = built
    for split in ("train", "val", "test"):
        hist = pq.read_table(scene_out / "public" / split / "history" / "part-00000.parquet")
        t_of = dict(zip(hist["evidence_id"].to_pylist(), hist["t"].to_pylist(), strict=True))
        episodes = [pq.read_table(p) for p in (scene_out / "public" / split).glob("[!h]*/*.parquet")]
        rows = [r for t in episodes for r in t.select(["query_time", "history_evidence_ids"]).to_pylist()]
        assert rows and any(r["history_evidence_ids"] for r in rows)
        for row in rows:
            assert all(t_of[e] <= row["query_time"] for e in row["history_evidence_ids"])


def test_paired_worlds_share_every_public_query_field(built):
    scene_out, _, _ = built
    table = pa.concat_tables(list(_tables(scene_out, "public", "N1").values()))
    # per-world fields: the id, the history and the training label (not query fields)
    table = table.drop_columns(["episode_id", "history_evidence_ids", *schemas.columns_with("episode_public",
                                                                                          "analysis")])
    groups = {}
    for row in table.to_pylist():
        groups.setdefault(row["pair_group_id"], []).append(json.dumps(row, sort_keys=True))
    assert groups and all(len(v) == 3 and len(set(v)) == 1 for v in groups.values())


def test_private_answers_cover_every_public_episode(built):
    scene_out, _, _ = built
    pub = {e for t in _tables(scene_out, "public").values() if "episode_id" in t.column_names
           and "task_type" in t.column_names for e in t["episode_id"].to_pylist()}
    priv_tables = _tables(scene_out, "private")
    priv = {e for t in priv_tables.values() for e in t["episode_id"].to_pylist()}
    assert pub == priv
    variants = {v for t in priv_tables.values() for v in pc.unique(t["world_variant"]).to_pylist()}
    assert variants == {"static", "routine", "random"}


def test_map_png_is_written(built):
    scene_out, _, _ = built
    assert (scene_out / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unknown_scene_is_a_usage_error():
    result = CliRunner().invoke(cli.main, ["build-scene", "no-such-house"])
    assert result.exit_code == 2 and "unknown scene 'no-such-house'" in result.output
    assert catalog.default_scene_id() in result.output


def test_missing_scene_lists_the_scenes():
    result = CliRunner().invoke(cli.main, ["build-scene"])
    assert result.exit_code == 2 and catalog.default_scene_id() in result.output


@pytest.mark.slow
def test_two_builds_with_the_same_seed_are_byte_identical(tmp_path):
    a, _ = _build(tmp_path / "a", cache=tmp_path / "cache-a")
    b, _ = _build(tmp_path / "b", cache=tmp_path / "cache-b")

    def digests(root: Path) -> dict[str, str]:
        return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                for tree in ("public", "private") for p in sorted((root / tree).rglob("*")) if p.is_file()}

    assert digests(a) == digests(b)


def test_every_retained_episode_satisfies_the_validity_rules(built):
    """Rules (i)-(v) of the paper's appendix, re-checked from the written shards."""
    import numpy as np

    from evoworld_build import replay

    scene_out, _, _ = built
    index = replay.SceneIndex.load(scene_out / "stages" / "scene_index" / "index")
    logs = {v: pq.read_table(scene_out / "stages" / "patrol" / "public" / f"{v}.parquet")
            for v in ("static", "routine", "random")}
    seen = {v: {} for v in logs}
    for v, log in logs.items():
        for o, t, out in zip(log["object_id"].to_pylist(), log["t"].to_pylist(), log["outcome"].to_pylist(),
                             strict=True):
            if out == "seen":
                seen[v][o] = min(seen[v].get(o, np.inf), t)
    pub = pa.concat_tables(list(_tables(scene_out, "public", "N2").values()))
    priv = pa.concat_tables(list(_tables(scene_out, "private", "N2").values()))
    answers = {r["episode_id"]: r for r in priv.to_pylist()}
    assert pub.num_rows
    for ep in pub.to_pylist():
        ans = answers[ep["episode_id"]]
        v, t = ans["world_variant"], ep["query_time"]
        assert seen[v].get(ep["object_id"], np.inf) <= t  # (i) a positive before the query
        assert ans["current_state"] in ep["candidate_states"]  # (ii) the state is known ...
        assert ans["oracle_path_m"] <= ep["budget_path_m"]  # the budget permits a search
        x, y, z = ans["target_pose"][:3]
        slot = index.slots[(abs(index.slots.x - x) < 1e-9) & (abs(index.slots.y - y) < 1e-9)]
        assert len(slot) == 1  # ... and on a collision-free slot
        assert len(ans["valid_viewpoints"]) >= 5  # (iii) at least one valid viewpoint
        sx, sy, sz, yaw = ep["start_pose"]
        assert index.is_navigable(np.array([[sx, sy]]))[0]  # (iv) on the floor,
        assert index.nav.geodesic_to_target(np.array([sx, sy]), np.array([x, y])) >= 3.0  # >= 3 m away,
        cam = np.array([sx, sy, sz + index.params.camera_height_m, yaw, 0.0])
        assert index.object_visible_fraction(cam, slot.slot_id.iloc[0]) <= 0.02  # not revealing it
        vps = np.asarray(ans["valid_viewpoints"]).reshape(-1, 5)
        nearest = index.nav.geodesic_many(np.array([sx, sy]), vps[:, :2]).min()
        assert nearest > ep["success_radius_m"]  # not solved at its start
        if ep["task_type"] != "N4":
            assert abs(ans["oracle_path_m"] - nearest) < 1e-3  # the oracle is the exact geodesic
        # (v) is test_histories_end_at_the_query


def test_splits_share_no_day(built):
    scene_out, _, _ = built
    days = {}
    for split in ("train", "val", "test"):
        tables = [pq.read_table(p) for p in (scene_out / "public" / split).glob("[!h]*/*.parquet")]
        days[split] = {int(t // 86400) for table in tables for t in table["query_time"].to_pylist()}
    assert days["train"] and days["test"]
    assert not (days["train"] & days["val"]) and not (days["train"] & days["test"])
    assert not (days["val"] & days["test"])
    assert max(days["train"]) <= 79 and min(days["test"]) >= 85


def test_candidate_sets_depend_only_on_the_target(built):
    """A candidate set that always held the truth plus a varying sample would leak it."""
    scene_out, _, _ = built
    sets = {}
    for table in _tables(scene_out, "public", "P").values():
        for row in table.select(["object_id", "candidate_states"]).to_pylist():
            sets.setdefault(row["object_id"], set()).add(tuple(row["candidate_states"]))
    assert sets and all(len(v) == 1 for v in sets.values())


def test_the_build_passes_every_blocking_audit(built):
    """The validity and leakage audits (issue 7) over the quick build of the default house."""
    from audits import inputs, runner

    scene_out, _, _ = built
    checks = [c.name for c in runner.ALL_CHECKS
              # The dev seed is public by design, so ids of a dev build are recomputable;
              # releases refuse public seeds (tests/test_release.py audits a secret-seed one).
              if c.name != "ids_not_public_derivable"]
    report = runner.run(inputs.load(scene_out, params.value("build/default", "dev_root_seed")), checks)
    assert report.passed, runner.format_table(report)


REFERENCE_PUBLIC_KEYS = {"id", "scene", "target", "query_time", "history", "candidate_states", "start",
                         "navigation_budget", "task_type", "pair_group_id"}
REFERENCE_PRIVATE_KEYS = {"id", "scene", "target_object", "current_state", "mobility_regime", "world",
                          "history_world", "evolution_during_execution", "dynamic_denominator_member",
                          "hidden_future_events", "private_answer"}


def test_reference_layout_export_round_trip(built, tmp_path):
    from evoworld_build import export

    scene_out, _, _ = built
    result = CliRunner().invoke(cli.main, ["export", str(scene_out), "--layout", "reference",
                                           "--out", str(tmp_path / "ref"), "--private-out",
                                           str(tmp_path / "ref-private")])
    assert result.exit_code == 0, result.output
    # Every public column has a home in the reference layout.
    assert set(export.PUBLIC_FIELD_MAP) == set(schemas.columns_with("episode_public", "public"))
    ours = {r["episode_id"]: r for t in _tables(scene_out, "public").values() if "task_type" in t.column_names
            for r in t.to_pylist()}
    for split in ("train", "val", "test"):
        pub = [json.loads(x) for x in (tmp_path / "ref" / "episodes" / f"{split}.jsonl").read_text().splitlines()]
        priv = [json.loads(x) for x in (tmp_path / "ref-private" / "private" / f"{split}.jsonl").read_text().splitlines()]
        assert [p["id"] for p in pub] == [p["id"] for p in priv]  # same order and ids
        for p, q in zip(pub, priv, strict=True):
            assert REFERENCE_PUBLIC_KEYS <= set(p) and REFERENCE_PRIVATE_KEYS <= set(q)
            mine = ours[p["id"]]
            assert [c["state_id"] for c in p["candidate_states"]] == mine["candidate_states"]
            assert [h["evidence_id"] for h in p["history"]] == mine["history_evidence_ids"]
            assert all(h["timestamp"] <= p["query_time"] for h in p["history"])
            assert p["navigation_budget"]["max_distance_m"] == mine["budget_path_m"]
            assert "current_state" not in json.dumps(p)
    assert not (tmp_path / "ref" / "private").exists()
    bad = CliRunner().invoke(cli.main, ["export", str(scene_out), "--layout", "reference", "--out",
                                        str(tmp_path / "x"), "--private-out", str(tmp_path / "x" / "p")])
    assert bad.exit_code == 2 and "outside --out" in bad.output


def test_seed_check_ignores_chance_bytes_in_parquet_pages(tmp_path):
    """Any 4 bytes turn up in megabytes of compressed pages (the dev seed's int32 bytes sat in a
    7 MB P-track shard); a seed stored as a value is still found, decoded."""
    import struct

    import pyarrow as pa

    seed = 20260101
    # a float whose 8 bytes start with the seed's little-endian int32 bytes: chance, not a leak
    chance = struct.unpack("<d", seed.to_bytes(4, "little") + b"\x00\x00\xf0\x3f")[0]
    path = tmp_path / "chance.parquet"
    pq.write_table(pa.table({"x": [chance, 2.5]}), path, compression="none")
    assert seed.to_bytes(4, "little") in path.read_bytes()
    assert seed_leak.find_seed_anywhere([path], seed) == []
    leak = tmp_path / "leak.parquet"
    pq.write_table(pa.table({"c": pa.array([1, seed], type=pa.int32())}), leak)
    assert seed_leak.find_seed_anywhere([leak], seed) == [(str(leak), "column c (integer)")]
    raw = tmp_path / "frame.bin"
    raw.write_bytes(b"\x00" + seed.to_bytes(4, "little"))
    assert seed_leak.find_seed([raw], seed) == [(str(raw), "int32-le")]
