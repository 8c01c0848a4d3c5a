"""Leakage check: no public file may contain the root seed or a secret derived from it.

The generator is open source, so anyone holding the seed regenerates every answer. This
scans the bytes of every file for the encodings a seed would take if it slipped through:
decimal text, hex text, 4/8-byte little/big-endian integers, and the id secret.

Decimal and hex text count only as a whole number: not inside a longer run of digits (hex
digits for the hex form). Public ids are keyed hashes written in hex, and a 7-digit hex
seed turns up inside one of a few hundred thousand 16-digit ids by chance (it did: the dev
seed 20260101 is 0x1352505, found in ``ev_1e1352505e064f49``). A seed that slipped into a
file as a value stands alone.

The 4-byte integer forms are not searched in a Parquet file's raw bytes. Its pages are
compressed, and any 4 bytes occur there by chance about once per 4 GiB: a 7 MB P-track shard
of the dev seed held 20260101's little-endian bytes and stopped the build. A seed stored as a
value is found in the decoded columns instead (:func:`_parquet_values_hit`).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

from evoworld_build import seeding

#: Text encodings matched as whole numbers, and the digits that may not touch them.
_NUMBER_DIGITS = {"decimal": "0-9", "hex": "0-9a-fA-F"}


#: Byte forms too short to search in compressed Parquet pages; the decoded values are checked.
_DECODED_IN_PARQUET = frozenset({"int32-le", "int32-be"})


def _whole_number(pattern: str, digits: str) -> str:
    """A regex (Python and Arrow's RE2 alike, so no look-around) for ``pattern`` not touching
    another of ``digits``."""
    return f"(^|[^{digits}]){re.escape(pattern)}([^{digits}]|$)"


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
    numbers = {name: re.compile(_whole_number(pats[name].decode(), d).encode())
               for name, d in _NUMBER_DIGITS.items() if name in pats}
    for path in sorted(Path(p) for p in paths):
        data = path.read_bytes()
        hits.extend((str(path), name) for name, pat in pats.items()
                    if not (path.suffix == ".parquet" and name in _DECODED_IN_PARQUET)
                    and (numbers[name].search(data) if name in numbers else pat in data))
    return hits


def _parquet_values_hit(path: Path, root_seed: int) -> list[str]:
    """Parquet pages are compressed, so also scan decoded values and file metadata."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    hits = []
    table = pq.read_table(path)
    text_pats = [_whole_number(str(root_seed), _NUMBER_DIGITS["decimal"]),
                 _whole_number(f"{root_seed:x}", _NUMBER_DIGITS["hex"]),
                 re.escape(seeding.id_secret(root_seed).hex())]
    meta = b"".join(k + v for k, v in (table.schema.metadata or {}).items()).decode("utf-8", "replace")
    if any(re.search(p, meta) for p in text_pats):
        hits.append("metadata")
    for name in table.column_names:
        col = table.column(name)
        if pa.types.is_integer(col.type) and pc.any(pc.equal(col, root_seed)).as_py():
            hits.append(f"column {name} (integer)")
        elif pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            for pat in text_pats:
                if pc.any(pc.match_substring_regex(col, pat)).as_py():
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
