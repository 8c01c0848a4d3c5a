"""Seconds per audit check and per check family for one built scene (or a release).

Usage::

    python benchmarks/audit.py OUT/<scene> [--seed-file F] [--check NAME ...]
                               [--save rows.parquet] [--compare rows.parquet [--tol M]] [--profile N]

Prints the load time, the wall and CPU seconds of every check, the totals per family and
the whole audit. ``--save`` writes every ``audit_result`` row; ``--compare`` checks the rows
of this run equal a saved file's, in order (else in a canonical order) and prints the first
differences (used to show a speed-up keeps every check's result). With ``--tol M`` the
comparison is by tolerance instead (:func:`compare_within`): every row's verdict, check,
episode, detail and action equal, and ``value`` / ``threshold`` within M (e.g. 1e-9 m for the
goal-side geodesics, which differ from the start-side ones by summation order). ``--profile N``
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

import numpy as np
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


def _key_order(t: pa.Table) -> np.ndarray:
    """Stable order of rows by (check, episode_id, detail), the canonical order of :func:`sorted_rows`."""
    cols = [np.asarray(["" if v is None else v for v in t[k].to_pylist()], dtype=str)
            for k in ("detail", "episode_id", "check")]
    return np.lexsort([np.arange(t.num_rows)] + cols)


def _numbers(col: pa.ChunkedArray) -> np.ndarray:
    """A nullable float column as float64 with NaN for null."""
    return np.asarray(col.to_pandas(), dtype=np.float64)


def compare_within(got: pa.Table, want: pa.Table, tol: float, limit: int = 10) -> tuple[list[str], dict[str, float]]:
    """Differences beyond tolerance between two audit_result tables, and the largest
    ``|value - saved|`` per check.

    Rows pair up in order, or in the canonical (check, episode_id, detail) order when the
    order differs. Verdicts
    (``passed``) and every non-numeric column must be equal; ``value`` and ``threshold``
    must both be null or differ by at most ``tol`` (same units as the column). Returns
    ``(differences, max_abs_diff_by_check)``; the list is empty when the tables agree.
    """
    if got.num_rows != want.num_rows:
        return compare(got, want, limit), {}
    keys = ("check", "episode_id")
    if not all(got[k].equals(want[k]) for k in keys):
        got, want = got.take(_key_order(got)), want.take(_key_order(want))
        if not all(got[k].equals(want[k]) for k in keys):
            return ["rows do not pair up by (check, episode_id)"] + compare(got, want, limit, ordered=False), {}
    checks = np.asarray(want["check"].to_pylist(), dtype=object)
    bad = np.zeros(got.num_rows, dtype=bool)
    worst: dict[str, float] = {}
    why: dict[int, list[str]] = defaultdict(list)
    for name in want.column_names:
        if name in ("value", "threshold"):
            a, b = _numbers(got[name]), _numbers(want[name])
            null_a, null_b = np.isnan(a), np.isnan(b)
            diff = np.where(null_a | null_b, 0.0, np.abs(a - b))
            off = (null_a != null_b) | (diff > tol)
        else:
            a, b = got[name].to_pylist(), want[name].to_pylist()
            off = np.fromiter((x != y for x, y in zip(a, b, strict=True)), dtype=bool, count=len(a))
        for k in np.flatnonzero(off)[:limit]:
            why[int(k)].append(f"{name} {got[name][k].as_py()!r} != saved {want[name][k].as_py()!r}")
        bad |= off
        if name == "value":
            worst = {c: float(diff[checks == c].max()) for c in np.unique(checks)}
    out = [f"row {k} ({want['check'][k]}, {want['episode_id'][k]}): " + "; ".join(why[k])
           for k in sorted(why)][:limit]
    if bad.any():
        by = defaultdict(int)
        for c in checks[bad]:
            by[c] += 1
        out.insert(0, f"{int(bad.sum())} rows differ beyond tolerance {tol:g}: " +
                   ", ".join(f"{c} {n}" for c, n in sorted(by.items())))
    return out, worst


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("path", type=Path, help="a build folder OUT/<scene> or a release folder")
    ap.add_argument("--seed-file", type=Path, default=None)
    ap.add_argument("--private", type=Path, default=None)
    ap.add_argument("--check", action="append", default=None, help="only these checks or families")
    ap.add_argument("--save", type=Path, default=None, help="write the sorted audit rows here")
    ap.add_argument("--compare", type=Path, default=None, help="compare the rows with a saved file")
    ap.add_argument("--tol", type=float, default=None,
                    help="with --compare: verdicts equal and values within this tolerance (not bit-equal)")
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
        if args.tol is not None:
            diffs, worst = compare_within(table, saved, args.tol)
            moved = {c: w for c, w in worst.items() if w > 0}
            print(f"largest |value - saved| per check (non-zero only): {moved or 'none'}")
            if not diffs:
                print(f"rows equal within {args.tol:g} (verdicts, details identical) to {args.compare}")
                return 0
            print(f"ROWS DIFFER from {args.compare}:\n  " + "\n  ".join(diffs))
            return 1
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
