"""Leakage check: no public file may contain the root seed or a secret derived from it.

The generator is open source, so anyone holding the seed regenerates every answer. This
scans the bytes of every file for the encodings a seed would take if it slipped through:
decimal text, hex text, 4/8-byte little/big-endian integers, and the id secret.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from evoworld_build import seeding


def seed_patterns(root_seed: int) -> dict[str, bytes]:
    """Byte patterns that would reveal ``root_seed`` (only those long enough to be meaningful)."""
    pats = {
        "decimal": str(root_seed).encode(),
        "hex": f"{root_seed:x}".encode(),
        "int64-le": root_seed.to_bytes(8, "little"),
        "int64-be": root_seed.to_bytes(8, "big"),
        "id-secret": seeding.id_secret(root_seed),
        "id-secret-hex": seeding.id_secret(root_seed).hex().encode(),
    }
    if root_seed < 2**32:
        pats["int32-le"] = root_seed.to_bytes(4, "little")
        pats["int32-be"] = root_seed.to_bytes(4, "big")
    # Short decimal seeds (e.g. 7) occur by chance everywhere; such seeds are refused at
    # build time instead (see build config), so only patterns of >= 6 bytes are scanned.
    return {k: v for k, v in pats.items() if len(v) >= 6 or k.startswith("int")}


def find_seed(paths: Iterable[Path], root_seed: int) -> list[tuple[str, str]]:
    """(file, encoding) for every file whose bytes contain a seed pattern."""
    hits = []
    pats = seed_patterns(root_seed)
    for path in sorted(Path(p) for p in paths):
        data = path.read_bytes()
        hits.extend((str(path), name) for name, pat in pats.items() if pat in data)
    return hits


def _parquet_values_hit(path: Path, root_seed: int) -> list[str]:
    """Parquet pages are compressed, so also scan decoded values and file metadata."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    hits = []
    table = pq.read_table(path)
    text_pats = [str(root_seed), f"{root_seed:x}", seeding.id_secret(root_seed).hex()]
    meta = b"".join(k + v for k, v in (table.schema.metadata or {}).items()).decode("utf-8", "replace")
    if any(p in meta for p in text_pats):
        hits.append("metadata")
    for name in table.column_names:
        col = table.column(name)
        if pa.types.is_integer(col.type) and pc.any(pc.equal(col, root_seed)).as_py():
            hits.append(f"column {name} (integer)")
        elif pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            for pat in text_pats:
                if pc.any(pc.match_substring(col, pat)).as_py():
                    hits.append(f"column {name} (text)")
                    break
    return hits


def find_seed_anywhere(paths: Iterable[Path], root_seed: int) -> list[tuple[str, str]]:
    """:func:`find_seed` plus decoded Parquet values and metadata."""
    paths = sorted(Path(p) for p in paths)
    hits = find_seed(paths, root_seed)
    for path in paths:
        if path.suffix == ".parquet":
            hits.extend((str(path), h) for h in _parquet_values_hit(path, root_seed))
    return hits
