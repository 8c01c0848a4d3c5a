"""Shards: public and private trees apart; public row order keyed by the secret seed."""

from __future__ import annotations

import numpy as np

from evoworld_build import parquet_io, schemas, shards

VARIANTS = ("static", "routine", "random")


def _tables(n_queries: int):
    pub, priv = [], []
    for q in range(n_queries):
        for v in VARIANTS:
            eid = f"ep-{q:03d}-{v}"  # a transparent id, to check the order hides it
            pub.append({"schema_version": "1.0.0", "episode_id": eid, "query_id": f"q{q}",
                        "pair_group_id": f"g{q}", "split": "test", "task_type": "N1",
                        "scene_id": "s", "household_id": "h", "object_id": "o",
                        "target_category": "mug", "target_description": "the mug",
                        "query_time": 100.0 * q, "candidate_states": ["a", "unknown"],
                        "budget_path_m": 50.0, "budget_inspections": 5, "budget_time_s": 600.0,
                        "success_radius_m": 1.0})
            priv.append({"episode_id": eid, "world_id": f"w-{v}", "world_variant": v,
                         "current_state": "a"})
    return (schemas.table_from_rows("episode_public", pub),
            schemas.table_from_rows("episode_private", priv))


def test_trees_are_separate_and_private_stays_private(tmp_path):
    pub, priv = _tables(10)
    paths = shards.write_family(tmp_path, "test", "N1", pub, priv, root_seed=31337001, config_hash="c")
    assert sorted(p.relative_to(tmp_path).parts[0] for p in paths) == ["private", "public"]
    public = parquet_io.read_table(tmp_path / "public/test/N1/part-00000.parquet", schema="episode_public")
    assert "world_variant" not in public.column_names and public.num_rows == 30


def test_public_row_order_does_not_reveal_the_variant(tmp_path):
    pub, priv = _tables(200)
    shards.write_family(tmp_path, "test", "N1", pub, priv, root_seed=31337001, config_hash="c")
    public = parquet_io.read_table(tmp_path / "public/test/N1/part-00000.parquet")
    variant = {e: e.rsplit("-", 1)[1] for e in pub["episode_id"].to_pylist()}
    order = np.array([VARIANTS.index(variant[e]) for e in public["episode_id"].to_pylist()])
    # Index mod 3 must not predict the variant better than chance (1/3).
    for m in (2, 3, 4, 6):
        best = max(np.mean(order[np.arange(len(order)) % m == r] == k)
                   for r in range(m) for k in range(3))
        assert best < 0.5, f"row index mod {m} predicts the variant ({best:.2f})"


def test_order_depends_on_the_seed_and_is_reproducible(tmp_path):
    pub, priv = _tables(20)
    a = shards.write_family(tmp_path / "a", "test", "N1", pub, priv, root_seed=31337001, config_hash="c")
    b = shards.write_family(tmp_path / "b", "test", "N1", pub, priv, root_seed=31337001, config_hash="c")
    c = shards.write_family(tmp_path / "c", "test", "N1", pub, priv, root_seed=31337002, config_hash="c")
    assert a[0].read_bytes() == b[0].read_bytes()
    assert a[0].read_bytes() != c[0].read_bytes()
