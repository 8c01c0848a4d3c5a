"""Release shards: a public tree and a private tree, fixed names, secret row order.

Layout (relative to a build or release root)::

    public/<split>/<family>/part-00000.parquet    episode_public rows
    private/<split>/<family>/part-00000.parquet   episode_private rows

Public rows are written in a permutation keyed by the root seed, so a row's position
says nothing about its world variant or its answer (the paper's reference code leaked the
hidden regime as row index mod 4). Paired worlds share files: the test split never puts
one variant in a file of its own. Private rows are sorted by episode id.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from . import parquet_io, schemas, seeding

PUBLIC_SCHEMA = "episode_public"
PRIVATE_SCHEMA = "episode_private"
ROWS_PER_PART = 100_000


def shard_path(root: Path, tree: str, split: str, family: str, part: int) -> Path:
    return Path(root) / tree / split / family / f"part-{part:05d}.parquet"


def write_family(root: Path, split: str, family: str, public: pa.Table, private: pa.Table, *,
                 root_seed: int, config_hash: str) -> list[Path]:
    """Write one (split, task family): public rows permuted, private rows sorted by id."""
    public = schemas.conform(PUBLIC_SCHEMA, public)
    private = schemas.conform(PRIVATE_SCHEMA, private)
    # Start from a canonical order so the permutation alone decides the public order.
    public = public.sort_by([("episode_id", "ascending")])
    order = seeding.secret_permutation(root_seed, public.num_rows, "shards", split, family)
    public = public.take(pa.array(order, pa.int64()))
    private = private.sort_by([("episode_id", "ascending")])
    written = []
    for tree, table, schema in (("public", public, PUBLIC_SCHEMA), ("private", private, PRIVATE_SCHEMA)):
        for part, start in enumerate(range(0, max(table.num_rows, 1), ROWS_PER_PART)):
            written.append(parquet_io.write_table(
                table.slice(start, ROWS_PER_PART), shard_path(root, tree, split, family, part),
                schema=schema, tree=tree, config_hash=config_hash, split=split,
                extra={"seed_commitment": seeding.public_seed_commitment(root_seed)}))
    return written
