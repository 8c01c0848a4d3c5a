"""ARAS ingest speed against a plain pyarrow CSV read of the same 60 day files.

Prints, for one run on this machine:

* ``raw read``: ``pyarrow.csv.read_csv`` of every day file (space-delimited, no header,
  types inferred), nothing else: the floor any parser of these files pays;
* ``adapter (columnar)``: ``ArasAdapter.file_table`` over every file: parse, validate,
  diff rows into sensor events, segment activities, build the ``source_event`` table;
* ``ingest_source``: the generic path (``evoworld_build.sources.ingest_source``: one
  ``SourceEvent`` object per event, plus SHA-256 of every input file).

Each round times them back to back (``--repeat`` rounds); the best time of each is reported
as seconds, raw rows/s and the ratio to the best raw read, with the per-round ratios. Goal from issue 4: within 2x of the raw read.

Usage: ``python benchmarks/ingest.py [--repeat 3] [--skip-generic]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv

from adapters.aras.adapter import ArasAdapter
from adapters.base import Quarantine, Unmapped
from evoworld_build import config
from evoworld_build.sources import ingest_source


def raw_read(files: list[Path]) -> int:
    names = [f"c{i}" for i in range(22)]
    rows = 0
    for p in files:
        t = pacsv.read_csv(p, read_options=pacsv.ReadOptions(column_names=names),
                           parse_options=pacsv.ParseOptions(delimiter=" "))
        rows += t.num_rows
    return rows


def adapter_columnar(root: Path) -> tuple[int, int]:
    adapter = ArasAdapter()
    q, u = Quarantine("aras"), Unmapped()
    tables = [adapter.file_table(p, root, q, u) for p in adapter.discover(root)]
    table = pa.concat_tables(tables)
    return sum(adapter.raw_rows.values()), table.num_rows


def generic(root: Path) -> tuple[int, int]:
    res = ingest_source("aras", root)
    return 5_184_000, res.n_events


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-generic", action="store_true", help="do not time ingest_source")
    args = ap.parse_args()
    root = config.sources_root() / "aras"
    files = ArasAdapter().discover(root)
    print(f"ARAS: {len(files)} day files under {root}")
    # raw read and adapter timed back to back in each round, so a busy machine slows both
    raws, cols, gens = [], [], []
    for _ in range(args.repeat):
        t, rows = timed(lambda: raw_read(files))
        raws.append(t)
        t, (raw_rows, events) = timed(lambda: adapter_columnar(root))
        cols.append(t)
        if not args.skip_generic:
            t, (_, gen_events) = timed(lambda: generic(root))
            gens.append(t)
    t_raw = min(raws)
    pair = sorted(c / r for c, r in zip(cols, raws, strict=True))
    print(f"raw read (pyarrow.csv)  {t_raw:7.3f} s  {rows / t_raw:12,.0f} rows/s  ratio 1.00  ({rows:,} rows)")
    print(f"adapter (columnar)      {min(cols):7.3f} s  {raw_rows / min(cols):12,.0f} rows/s  ratio {min(cols) / t_raw:4.2f}"
          f"  ({raw_rows:,} raw rows -> {events:,} events; per-round ratios {', '.join(f'{x:.2f}' for x in pair)})")
    if gens:
        print(f"ingest_source (generic) {min(gens):7.3f} s  {raw_rows / min(gens):12,.0f} rows/s  ratio {min(gens) / t_raw:4.2f}"
              f"  ({gen_events:,} events, includes SHA-256 of inputs)")


if __name__ == "__main__":
    main()
