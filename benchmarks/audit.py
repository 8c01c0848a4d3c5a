"""Seconds per audit check and per check family for one built scene (or a release).

Usage::

    python benchmarks/audit.py OUT/<scene> [--seed-file F] [--check NAME ...]
                               [--save rows.parquet] [--compare rows.parquet] [--profile N]

Prints the load time, the wall and CPU seconds of every check, the totals per family and
the whole audit. ``--save`` writes every ``audit_result`` row; ``--compare`` checks the rows
of this run equal a saved file's, in order (else in a canonical order) and prints the first
differences (used to show a speed-up keeps every check's result). ``--profile N``
prints the top N functions of a cProfile of the checks. Goal (issue 10): a full-size scene
(~28k episodes) audits in <= 30 s on this 2-core machine.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from collections import defaultdict
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from audits import inputs, runner
from evoworld_build.cli_build import read_seed

SORT_KEYS = [("check", "ascending"), ("episode_id", "ascending"), ("detail", "ascending")]


def sorted_rows(table: pa.Table) -> pa.Table:
    """Rows in a canonical order (check, episode, detail) so runs compare row for row."""
    return table.sort_by(SORT_KEYS)


def compare(got: pa.Table, want: pa.Table, limit: int = 10, *, ordered: bool = True) -> list[str]:
    """Differences between two audit_result tables (empty when identical); ``ordered=False``
    compares them in the canonical order."""
    if not ordered:
        got, want = sorted_rows(got), sorted_rows(want)
    if got.equals(want):
        return []
    if got.num_rows != want.num_rows:
        by = defaultdict(lambda: [0, 0])
        for c in got["check"].to_pylist():
            by[c][0] += 1
        for c in want["check"].to_pylist():
            by[c][1] += 1
        return [f"{got.num_rows} rows vs {want.num_rows} saved"] + [
            f"  {c}: {a} vs {b}" for c, (a, b) in sorted(by.items()) if a != b][:limit]
    out = []
    for name in want.column_names:
        a, b = got[name].to_pylist(), want[name].to_pylist()
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            if x != y:
                out.append(f"row {k} ({want['check'][k]}, {want['episode_id'][k]}): {name} {x!r} != saved {y!r}")
                if len(out) >= limit:
                    return out
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("path", type=Path, help="a build folder OUT/<scene> or a release folder")
    ap.add_argument("--seed-file", type=Path, default=None)
    ap.add_argument("--private", type=Path, default=None)
    ap.add_argument("--check", action="append", default=None, help="only these checks or families")
    ap.add_argument("--save", type=Path, default=None, help="write the sorted audit rows here")
    ap.add_argument("--compare", type=Path, default=None, help="compare the rows with a saved file")
    ap.add_argument("--profile", type=int, default=0, help="print the top N cProfile entries (cumulative)")
    args = ap.parse_args()

    t0, c0 = time.perf_counter(), time.process_time()
    inp = inputs.load(args.path, read_seed(args.seed_file), args.private)
    _ = inp.joined
    load_wall, load_cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"audit of {args.path}: {inp.public.num_rows} episodes, {inp.history.num_rows} history rows")
    print(f"  load inputs + join: {load_wall:7.2f} s wall {load_cpu:7.2f} s CPU")

    cpu: dict[str, float] = {}
    last = [time.process_time()]

    def on_check(s: runner.CheckSummary) -> None:
        now = time.process_time()
        cpu[s.check] = now - last[0]
        last[0] = now

    prof = cProfile.Profile() if args.profile else None
    t1, c1 = time.perf_counter(), time.process_time()
    last[0] = c1
    if prof:
        prof.enable()
    report = runner.run(inp, args.check, on_check=on_check)
    if prof:
        prof.disable()
    wall, cpu_total = time.perf_counter() - t1, time.process_time() - c1

    fam_wall: dict[str, float] = defaultdict(float)
    fam_cpu: dict[str, float] = defaultdict(float)
    for s in report.summary:
        print(f"  {s.family:10s} {s.check:36s} {s.seconds:7.2f} s wall {cpu[s.check]:7.2f} s CPU"
              f"{'' if s.passed else '  FAILED'}")
        fam_wall[s.family] += s.seconds
        fam_cpu[s.family] += cpu[s.check]
    for fam in sorted(fam_wall):
        print(f"  family {fam:10s} {fam_wall[fam]:7.2f} s wall {fam_cpu[fam]:7.2f} s CPU")
    print(f"  checks total       {wall:7.2f} s wall {cpu_total:7.2f} s CPU")
    print(f"  audit total (load + checks) {load_wall + wall:7.2f} s wall {load_cpu + cpu_total:7.2f} s CPU "
          f"(goal <= 30 s for a full-size scene); audit {'PASS' if report.passed else 'FAIL'}")

    if prof:
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("cumulative").print_stats(args.profile)
        print(buf.getvalue())
    table = report.table()
    if args.save:
        args.save.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, args.save)
        print(f"rows saved: {args.save} ({table.num_rows} rows)")
    if args.compare:
        saved = pq.read_table(args.compare)
        diffs = compare(table, saved)
        if not diffs:
            print(f"rows identical (same order) to {args.compare}")
            return 0
        unordered = compare(table, saved, ordered=False)
        print(("same rows in another order as " if not unordered else "ROWS DIFFER from ") + str(args.compare)
              + ":\n  " + "\n  ".join(unordered or diffs))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
