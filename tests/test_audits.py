"""Audits: the checks run on a real release of the default house; planted leaks are named."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from audits import inputs, leakage, runner, statistics, validity
from audits.results import FAMILIES
from evoworld_build import seeding
from tests import release_fixture as rf


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    return rf.session_release(tmp_path_factory)


def _audit(pub, priv, names=None):
    return runner.run(inputs.load_release(pub, priv, rf.TEST_SEED), names)


# -- fast ----------------------------------------------------------------------------------


def test_check_registry_is_complete_and_unique():
    names = [c.name for c in runner.ALL_CHECKS] + [c.name for c in leakage.RELEASE_ONLY]
    assert len(names) == len(set(names))
    assert {c.family for c in runner.ALL_CHECKS} == set(FAMILIES)
    for required in ("future_timestamps", "private_columns", "answer_correlation", "cross_split_duplicates",
                     "paired_variants_consistent", "placement_collision_free", "ids_not_public_derivable",
                     "patrol_independent_of_hidden_state", "seed_in_public_files", "not_solved_at_start"):
        assert required in names


def test_adversarial_predictor_flags_a_leak_and_stays_at_chance_otherwise():
    g = seeding.rng(5, "test")
    y = g.choice(np.array(["static", "routine", "random"], dtype=object), 900)
    fold = g.integers(0, 2, 900)
    leaky = np.array([{"static": 0, "routine": 1, "random": 2}[v] for v in y])
    noise = g.integers(0, 4, 900)
    assert leakage._heldout_gain(leaky, y, fold) > 0.6
    assert abs(leakage._heldout_gain(noise, y, fold)) < 0.05


def test_strata_bins():
    assert statistics._bin(0.5, [1, 6, 24], "h") == "0-1h"
    assert statistics._bin(7.0, [1, 6, 24], "h") == "6-24h"
    assert statistics._bin(30.0, [1, 6, 24], "h") == ">=24h"
    assert statistics._bin(float("inf"), [1, 6, 24], "h") == "none"


def test_slots_at_equals_replaying_the_timeline():
    """The vectorised per-object lookup gives tl.state_at(t)[o] for every (o, t), ties included."""
    from evoworld_build.observation import ObjectSet, WorldTimeline

    g = seeding.rng(11, "test-slots-at")
    n_obj, n_ev = 7, 400
    objects = ObjectSet(tuple(f"obj_{k}" for k in range(n_obj)), ("mug",) * n_obj)
    t = np.round(g.uniform(0, 1000, n_ev))  # rounded: many events share a time
    tl = WorldTimeline(objects, g.integers(-1, 20, n_obj), t, g.integers(0, n_obj, n_ev), g.integers(-1, 20, n_ev))
    q_obj, q_t = g.integers(0, n_obj, 300), np.concatenate([t[:100], g.uniform(-10, 1010, 200)])
    got = validity.slots_at(tl, q_obj, q_t)
    want = [tl.state_at(float(tt))[o] for o, tt in zip(q_obj, q_t, strict=True)]
    assert got.tolist() == [int(w) for w in want]


def test_geodesics_from_starts_equal_geodesic_many(scenes_root):
    """Batched Dijkstra fields give NavGrid.geodesic_many's values bit for bit (real stage)."""
    from evoworld_build import hssd, navgrid, tolerances
    from evoworld_build.replay import raycaster_for

    cfg = scenes_root / "habitat-sim-test-assets" / "test_assets" / "scenes" / "simple_room.stage_config.json"
    scene = hssd.scene_from_configs("simple_room", stage_config=cfg)
    params = tolerances.load_params({"allow_outdoor": True})
    nav = navgrid.build_navgrid(raycaster_for(scene, params), params, scene.regions)
    g = seeding.rng(3, "test-geodesics")
    starts = nav.random_points(12, g)
    starts[0] = [100.0, 100.0]  # off the grid: every geodesic from it is inf
    points = np.concatenate([nav.random_points(150, g), g.uniform(-6, 6, (50, 2))])  # some off the floor
    owner = g.integers(0, len(starts), len(points))
    got = validity.geodesics_from_starts(nav, starts, points, owner)
    want = np.array([nav.geodesic_many(starts[o], points[q:q + 1])[0] for q, o in enumerate(owner)])
    assert np.isfinite(want).sum() > 100 and np.isinf(want).any()
    assert np.array_equal(got, want)


def test_goal_side_geodesics_equal_the_start_side_definition(scenes_root):
    """Fields run from the goal cells give the start-side (geodesic_many) values within
    GEODESIC_EPS_M, with the same inf pattern, on a real stage: few goals, many starts."""
    from evoworld_build import hssd, navgrid, tolerances
    from evoworld_build.replay import raycaster_for

    cfg = scenes_root / "habitat-sim-test-assets" / "test_assets" / "scenes" / "simple_room.stage_config.json"
    scene = hssd.scene_from_configs("simple_room", stage_config=cfg)
    params = tolerances.load_params({"allow_outdoor": True})
    nav = navgrid.build_navgrid(raycaster_for(scene, params), params, scene.regions)
    g = seeding.rng(4, "test-goal-side")
    starts = np.concatenate([nav.random_points(80, g), [[100.0, 100.0]]])  # the last cannot snap
    goals = np.concatenate([nav.random_points(6, g), [[-100.0, 0.0]]])  # the last cannot snap
    pick = g.integers(0, len(goals), 400)
    points, owner = goals[pick], g.integers(0, len(starts), 400)
    want = validity.pair_geodesics(nav, starts, points, owner, sources="start")
    assert np.array_equal(want, [nav.geodesic_many(starts[o], p[None])[0] for p, o in zip(points, owner, strict=True)])
    for side in ("goal", "auto"):  # auto picks the goal side here (7 goal cells, 81 start cells)
        got = validity.pair_geodesics(nav, starts, points, owner, sources=side)
        fin = np.isfinite(want)
        assert fin.sum() > 300 and (~fin).any()
        assert np.array_equal(np.isfinite(got), fin)
        assert np.abs(got[fin] - want[fin]).max() <= validity.GEODESIC_EPS_M
    with pytest.raises(ValueError, match="sources"):
        validity.pair_geodesics(nav, starts, points, owner, sources="both")
    # Nearest point of a set (the viewpoint-set sources of nearest_geodesics), same definition.
    rc, _ = nav.snap(goals[:1])
    on_centre = nav.cell_to_world(rc)  # a point on its cell centre: a 0 m segment
    sets = [goals[:3], np.concatenate([goals[3:], on_centre]), goals[6:], nav.random_points(1, g)]
    a_set = g.integers(-1, len(sets), len(starts))
    want = np.array([nav.geodesic_many(a, sets[k]).min() if k >= 0 else np.inf for a, k in zip(starts, a_set,
                                                                                               strict=True)])
    got = validity.nearest_geodesics(nav, starts, sets, a_set)
    fin = np.isfinite(want)
    assert fin.sum() > 40 and (~fin).any()
    assert np.array_equal(np.isfinite(got), fin)
    assert np.abs(got[fin] - want[fin]).max() <= validity.GEODESIC_EPS_M


def test_lookup_and_fast_ids_match_their_definitions():
    assert inputs.lookup(["a", "b", "a", "c"], ["a", "c", "x", "b"]).tolist() == [2, 3, -1, 1]  # last wins
    secret = seeding.id_secret(20260101)
    ids = leakage._GroupIds(leakage._keyed_hex(secret), secret, "scene-a", "hh_1", ["N1", "P"])
    assert ids.verified((0, 7, 12345))
    assert ids.episode(5, 1, 2) == seeding.opaque_id(secret, "scene-a", "hh_1", "episode", 5, "P", "random",
                                                     prefix="ep_")


def test_canonical_codes_follow_repr():
    vals = [1.0, 1.0, -0.0, 0.0, float("nan"), None, "None", "a", "a", np.array([1, 2]), np.array([1, 2]), 3]
    codes = leakage._canon_codes(vals)
    reprs = [repr(leakage._canon(v)) for v in vals]
    for a in range(len(vals)):
        for b in range(len(vals)):
            assert (codes[a] == codes[b]) == (reprs[a] == reprs[b]), (vals[a], vals[b])


def test_canonical_codes_of_array_columns_follow_repr():
    """The fast keys of list columns (as pandas gives them) split values as repr does."""
    nan = float("nan")
    other_nan = np.array([0x7FF8000000000001, 0x3FF0000000000000], dtype=np.uint64).view(np.float64)
    floats = [np.array([1.0, 2.0]), np.array([1.0, 2.0]), np.array([-0.0, 2.0]), np.array([0.0, 2.0]),
              np.array([nan, 1.0]), other_nan, np.array([]), None, np.array([], dtype=np.float32),
              np.array([1.0, 2.0], dtype=np.float32), np.array([1.0])]
    strings = [np.array(["a", "unknown"], dtype=object), np.array(["a", "unknown"], dtype=object),
               np.array(["unknown", "a"], dtype=object), np.array([], dtype=object), None,
               np.array(["None"], dtype=object)]
    mixed = [np.array(["a"], dtype=object), np.array([1.0]), None]  # not one kind: the repr path
    for vals in (floats, strings, mixed, [None, None]):
        codes = leakage._canon_codes(vals)
        reprs = [repr(leakage._canon(v)) for v in vals]
        for a in range(len(vals)):
            for b in range(len(vals)):
                assert (codes[a] == codes[b]) == (reprs[a] == reprs[b]), (vals[a], vals[b])
    assert leakage._array_keys(floats) is not None and leakage._array_keys(strings) is not None
    assert leakage._array_keys(mixed) is None


def test_concat_ranges_and_objects_differ():
    import pyarrow as pa

    starts, ends = np.array([3, 0, 7, 7, 2]), np.array([5, 0, 7, 9, 1])
    want = np.concatenate([np.arange(a, b) for a, b in zip(starts, ends, strict=True)])
    assert validity.concat_ranges(starts, ends).tolist() == want.tolist()
    assert validity.concat_ranges(np.array([], int), np.array([], int)).tolist() == []
    a_vals, b_vals = ["x", None, "y", None, "z"], ["x", None, None, "y", "w"]
    a_rows, b_rows = np.array([0, 1, 2, 3, 4, 0]), np.array([0, 1, 2, 3, 4, 4])
    a_obj, b_obj = np.array(a_vals, dtype=object), np.array(b_vals, dtype=object)
    want = (a_obj[a_rows] != b_obj[b_rows]).tolist()
    assert want == [False, False, True, True, True, True]
    for a_col, b_col in ((pa.chunked_array([a_vals[:2], a_vals[2:]]), pa.array(b_vals)),  # Arrow path
                         (pa.array([1, 2, 3, 4, 5]), pa.array(b_vals))):  # types differ: the object path
        got = validity.objects_differ(a_col, a_rows, b_col, b_rows, a_obj, b_obj)
        assert got.tolist() == want


def test_pose_matrix_equals_the_list_path():
    import pyarrow as pa

    col = pa.chunked_array([[[1.0, 2, 3, 4, 5]], [[6.0, 7, 8, 9, 0.5], [1, 1, 1, 1, 1]]])
    assert np.array_equal(leakage._pose_matrix(col), np.asarray(col.to_pylist(), float).reshape(-1, 5))
    fixed = pa.chunked_array([pa.array(col.to_pylist(), pa.list_(pa.float64(), 5)).slice(1)])  # as the logs store it
    assert np.array_equal(leakage._pose_matrix(fixed), np.asarray(fixed.to_pylist(), float).reshape(-1, 5))
    with pytest.raises(ValueError):
        leakage._pose_matrix(pa.chunked_array([[[1.0, 2, 3, 4, 5], [1.0, 2]]]))  # ragged: raises as before


def test_fast_derivable_hits_equal_the_slow_path():
    """Planted ids (recomputed under the secret) are found by the inlined HMAC loop exactly as
    by seeding.opaque_id, in the same order."""
    secret = seeding.id_secret(20260101)
    fams = ["N1", "P"]
    fast = leakage._GroupIds(leakage._keyed_hex(secret), secret, "scene-a", "hh_1", fams)
    slow = leakage._SlowGroupIds(fast.keyed, secret, "scene-a", "hh_1", fams)
    q = {slow.query(3), "q_0000000000000000"}
    pg = {slow.group(5, 1), "pg_zz"}
    ep = {slow.episode(3, 0, 2), slow.episode(9, 1, 0)}
    got = list(leakage._derivable_hits(fast, 12, q, pg, ep))
    assert got == list(leakage._derivable_hits(slow, 12, q, pg, ep))
    assert [(i, kind) for i, kind, *_ in got] == [(3, "query"), (3, "episode"), (5, "group"), (9, "episode")]


def test_permutation_gains_equal_one_gain_per_permutation():
    """The batched chance null gives _gain_from_codes' floats, ties and a one-fold split included."""
    g = seeding.rng(5, "test-null-gains")
    n = 500
    xi, yi = g.integers(0, 7, n), g.integers(0, 4, n)
    xi[:50] = 6  # a rare feature value: some tables have empty rows
    ys = np.stack([yi[g.permutation(n)] for _ in range(9)])
    for fold in (g.integers(0, 2, n), np.zeros(n, dtype=np.int64)):
        split = leakage._fold_split(fold)
        want = [leakage._gain_from_codes(xi, 7, y, 4, split) for y in ys]
        folds = leakage._permutation_folds(ys, 4, split)
        assert leakage._gains_of_permutations(xi, 7, len(ys), 4, folds) == want


def test_training_labels_outside_train_files_are_named(tmp_path):
    import pyarrow as pa

    from evoworld_build import schemas

    files = []
    for split, labels in (("train", ["a", "unknown"]), ("val", [None, None]), ("test", ["a", None])):
        path = tmp_path / f"{split}.parquet"
        pq.write_table(pa.table({"episode_id": [f"ep_{split}0", f"ep_{split}1"],
                                 "label_state": pa.array(labels, pa.string())}), path)
        files.append(inputs.PublicFile(path, path.name, "episodes", split, "P"))
    empty = schemas.empty_table("episode_public")
    inp = inputs.AuditInputs(root=tmp_path, layout="release", root_seed=1, public=empty,
                             private=schemas.empty_table("episode_private"),
                             history=schemas.empty_table("observation"), files=files, scenes={})
    rows = {r["detail"].split(" ")[0]: r for r in leakage.analysis_labels_train_only(inp)}
    assert rows["train.parquet"]["passed"] and rows["val.parquet"]["passed"]
    assert not rows["test.parquet"]["passed"] and rows["test.parquet"]["value"] == 1


def test_unknown_check_is_refused(tmp_path):
    from evoworld_build.errors import AuditError

    inp = inputs.AuditInputs(tmp_path, "build", 1, *([None] * 3), [], {})
    with pytest.raises(AuditError, match="unknown audit check"):
        runner.checks_for(inp, ["no_such_check"])


def test_cross_episode_futures_match_a_brute_force_join_on_a_real_build():
    """The check's verdict equals its definition: walk the episodes linked through shared
    evidence ids (transitively, same split and target) and look for a later sighting."""
    from collections import defaultdict

    from evoworld_build import evaluator
    from tests.evaluation_fixtures import built_scene

    inp = inputs.load_build(built_scene(), evaluator.dev_root_seed())
    rows = leakage.cross_episode_futures(inp)
    failed = {r["episode_id"] for r in rows if r["episode_id"] and not r["passed"]}
    pub = inp.public.to_pandas()
    hist = inp.history.to_pandas().set_index("evidence_id")
    by_id: dict[str, set[int]] = defaultdict(set)
    for i, ids in enumerate(pub.history_evidence_ids):
        for e in ids if ids is not None else []:
            by_id[e].add(i)
    g = seeding.rng(3, "cross-episode-sample")
    sample = g.choice(len(pub), size=min(150, len(pub)), replace=False)
    for i in sample.tolist():
        seen_eps, todo = {i}, [i]
        while todo:  # the episodes an adversary can join to episode i
            k = todo.pop()
            for e in pub.history_evidence_ids[k] if pub.history_evidence_ids[k] is not None else []:
                for m in by_id[e] - seen_eps:
                    seen_eps.add(m)
                    todo.append(m)
        ids = {e for k in seen_eps if pub.split[k] == pub.split[i]
               for e in (pub.history_evidence_ids[k] if pub.history_evidence_ids[k] is not None else [])}
        h = hist.loc[sorted(e for e in ids if e in hist.index)]
        later = h[(h.object_id == pub.object_id[i]) & (h.outcome == "seen") & (h.t > pub.query_time[i])]
        assert (pub.episode_id[i] in failed) == (len(later) > 0), pub.episode_id[i]
    assert 0 < len(failed) < len(pub)  # many queries per world link later sightings, not all do


# -- on the real release (slow) ------------------------------------------------------------


@pytest.mark.slow
def test_clean_release_passes_and_manifest_covers_every_episode(built):
    pub, priv = built
    report = _audit(pub, priv, [c.name for c in runner.ALL_CHECKS] + ["canary_in_every_file"])
    assert report.passed, runner.format_table(report)
    episodes = set(inputs.load_release(pub, priv, rf.TEST_SEED).episode_ids)
    checks = {s.check for s in report.summary}
    covered = {(r["episode_id"], r["check"]) for r in report.rows if r["episode_id"]}
    assert covered == {(e, c) for e in episodes for c in checks}
    table = report.table()
    assert set(table.column_names) >= {"episode_id", "family", "check", "passed"}


@pytest.mark.slow
@pytest.mark.parametrize("check", sorted(rf.PLANTS))
def test_planted_leak_is_named(built, tmp_path, check):
    pub, priv = rf.copy_release(*built, tmp_path)
    clean = _audit(pub, priv, [check])
    assert clean.passed, runner.format_table(clean)
    planted = rf.PLANTS[check](pub, priv)
    report = _audit(pub, priv, [check])
    assert check in report.failures_named(), runner.format_table(report)
    assert not report.passed
    failed = [r for r in report.rows if not r["passed"]]
    if isinstance(planted, str):  # the planted episode, file or group is named in the details
        assert any(planted in (r["episode_id"] or "") or planted in (r["detail"] or "") for r in failed)


@pytest.mark.slow
def test_full_audit_names_every_planted_leak(built, tmp_path):
    pub, priv = rf.copy_release(*built, tmp_path)
    for plant in rf.PLANTS.values():
        plant(pub, priv)
    report = _audit(pub, priv)
    assert not report.passed
    assert set(rf.PLANTS) <= report.failures_named(), runner.format_table(report)
    # Non-leaky checks still pass: the audit names what was planted, not everything.
    assert "ids_not_public_derivable" not in report.failures_named()
    assert "seed_in_public_files" not in report.failures_named()


@pytest.mark.slow
def test_cli_audit_exit_code_and_manifest(built, tmp_path):
    from evoworld_build.cli_release import audit_command

    pub, priv = rf.copy_release(*built, tmp_path)
    seed = tmp_path / "seed.txt"
    seed.write_text(str(rf.TEST_SEED))
    ok = CliRunner().invoke(audit_command, [str(pub), "--seed-file", str(seed), "--check", "leakage",
                                            "--out", str(tmp_path / "a1")])
    assert ok.exit_code == 0, ok.output
    assert "future_timestamps" in ok.output
    assert pq.read_table(tmp_path / "a1" / "audit_manifest.parquet").num_rows > 0
    rf.plant_future_timestamp(pub, priv)
    bad = CliRunner().invoke(audit_command, [str(pub), "--seed-file", str(seed), "--check", "future_timestamps",
                                             "--out", str(tmp_path / "a2")])
    assert bad.exit_code != 0
    assert "future_timestamps" in bad.output


@pytest.mark.slow
def test_wrong_seed_is_refused(built):
    from evoworld_build.errors import AuditError

    pub, priv = built
    with pytest.raises(AuditError, match="seed commitment"):
        runner.run(inputs.load_release(pub, priv, rf.TEST_SEED + 1), ["future_timestamps"])


@pytest.mark.slow
def test_validity_rederives_answers_from_private_products(built):
    """Sanity of the validity machinery on the real release: replayed true states match."""
    pub, priv = built
    inp = inputs.load_release(pub, priv, rf.TEST_SEED)
    slots = validity.true_slots(inp)
    assert (slots >= 0).all()
    rows = validity.target_episode_correspondence(inp)
    assert all(r["passed"] for r in rows)


@pytest.mark.slow
def test_geodesic_table_equals_start_side_fields_on_the_release(built):
    """The audit's geodesic table (goal-side fields) equals the start-side definition within
    GEODESIC_EPS_M on a slice of the real default-house release."""
    pub, priv = built
    inp = inputs.load_release(pub, priv, rf.TEST_SEED)
    geo = validity.geodesic_table(inp)
    starts, vps, scene_ids = inp.column("start_pose"), inp.column("valid_viewpoints"), inp.column("scene_id")
    rows = [i for i in range(inp.public.num_rows) if starts[i] is not None and scene_ids[i] in inp.scenes][:60]
    assert rows
    for i in rows:
        nav = inp.scenes[scene_ids[i]].index.nav
        v = validity._viewpoint_array(vps[i])[:, :2]
        want = nav.geodesic_many(np.asarray(starts[i], float)[:2], v).min() if len(v) else np.inf
        assert abs(geo.nearest_goal[i] - want) <= validity.GEODESIC_EPS_M or geo.nearest_goal[i] == want == np.inf


@pytest.mark.slow
def test_review_packet_and_filled_log(built, tmp_path):
    from audits import review
    from evoworld_build.errors import AuditError

    pub, priv = built
    inp = inputs.load_release(pub, priv, rf.TEST_SEED)
    log = review.write_packet(inp, 8, tmp_path / "rev")
    items = sorted((tmp_path / "rev" / "items").iterdir())
    assert len(items) == 8
    assert all((i / "sheet.md").is_file() and (i / "map.png").stat().st_size > 1000 for i in items)
    j = inp.joined
    picked = j.loc[review.sample(inp, 8)]
    assert picked.task_type.nunique() > 1 and picked.world_variant.nunique() == 3  # stratified
    lines = log.read_text().splitlines()
    filled = [lines[0]] + [ln[:-2] + ("reject,ann,wrong room" if k == 0 else "accept,ann,ok") + ""
                           for k, ln in enumerate(lines[1:])]
    log.write_text("\n".join(filled) + "\n")
    rows = review.review_rows([log])
    assert rows[0]["passed"] is False and "reject=1" in rows[0]["detail"]
    bad = tmp_path / "bad.csv"
    bad.write_text(lines[0] + "\n" + lines[1][:-2] + "maybe,ann,x\n")
    with pytest.raises(AuditError, match="unknown review decision"):
        review.read_review_log(bad)


def test_null_permutes_a_query_level_label_query_by_query():
    """A label every member of a query shares keeps its clustering under the null, so a small
    build's fold noise is not mistaken for a leak; other labels are permuted row by row."""
    from audits.leakage import _null_permutations
    from evoworld_build import seeding

    query = np.repeat(np.arange(40), 3)
    shared = np.array([f"m{q % 4}" for q in query], dtype=object)
    g = seeding.rng(5, "null-test")
    for p in _null_permutations(shared, query, 40, 5, g):
        permuted = shared[p].reshape(40, 3)
        assert (permuted == permuted[:, :1]).all()  # still one label per query
        assert sorted(permuted[:, 0]) == sorted(shared.reshape(40, 3)[:, 0])  # same query labels
    varying = shared.copy()
    varying[1::3] = "other"
    rows = _null_permutations(varying, query, 40, 3, g)
    assert any(not (varying[p].reshape(40, 3) == varying[p].reshape(40, 3)[:, :1]).all() for p in rows)


def test_private_resident_id_in_a_public_history_row_is_named(tmp_path):
    """Resident ids are private tokens: a build whose public history holds one fails private_values."""
    import shutil

    import pyarrow as pa

    from evoworld_build import params, parquet_io
    from tests.evaluation_fixtures import built_scene

    seed = int(params.value("build/default", "dev_root_seed"))
    scene = tmp_path / built_scene().name
    shutil.copytree(built_scene(), scene)
    clean = runner.run(inputs.load_build(scene, seed), ["private_values"])
    assert clean.passed, runner.format_table(clean)
    resident = parquet_io.read_json(scene / "stages" / "worlds" / "household_profile.json")["residents"][0]["resident_id"]
    path = sorted((scene / "public" / "train" / "history").glob("*.parquet"))[0]
    t = pq.read_table(path)
    ids = t["frame_id"].to_pylist()
    ids[len(ids) // 2] = resident
    pq.write_table(t.set_column(t.column_names.index("frame_id"), "frame_id",
                                pa.array(ids, t.schema.field("frame_id").type)), path)
    report = runner.run(inputs.load_build(scene, seed), ["private_values"])
    assert not report.passed
    assert any(resident in (s.first_failure or "") for s in report.summary if not s.passed), runner.format_table(report)
