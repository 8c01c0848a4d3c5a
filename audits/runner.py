"""The one audit runner: every check of every family over one build or release.

:func:`run` returns an :class:`AuditReport` holding every ``audit_result`` row (one per
episode and check, plus release-level rows with ``episode_id`` null) and a per-check
summary. A blocking check that fails makes :attr:`AuditReport.passed` false (the CLI exits
non-zero). :func:`write_manifest` writes ``audit_manifest.parquet`` (schema
``audit_result``, analysis tree) and ``audit_summary.json``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa

from evoworld_build import parquet_io, schemas, seeding
from evoworld_build.errors import AuditError, describe

from . import leakage, statistics, validity
from .inputs import AuditInputs
from .results import Check, row

ALL_CHECKS: tuple[Check, ...] = (*validity.CHECKS, *leakage.CHECKS, *statistics.CHECKS)


def checks_for(inp: AuditInputs, names: Iterable[str] | None = None) -> list[Check]:
    checks = list(ALL_CHECKS) + (list(leakage.RELEASE_ONLY) if inp.layout == "release" else [])
    if names:
        wanted = set(names)
        unknown = wanted - {c.name for c in checks} - {c.family for c in checks}
        if unknown:
            msg = describe("unknown audit check", field="--check", expected=sorted(c.name for c in checks),
                           found=sorted(unknown))
            raise AuditError(msg)
        checks = [c for c in checks if c.name in wanted or c.family in wanted]
    return checks


@dataclass
class CheckSummary:
    family: str
    check: str
    blocking: bool
    episodes_checked: int
    episodes_failed: int
    release_rows_failed: int
    seconds: float
    first_failure: str | None

    @property
    def passed(self) -> bool:
        return self.episodes_failed == 0 and self.release_rows_failed == 0

    def to_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "passed": self.passed}


@dataclass
class AuditReport:
    root: str
    layout: str
    rows: list[dict[str, Any]]
    summary: list[CheckSummary]
    notes: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.blocking_failures

    @property
    def blocking_failures(self) -> list[CheckSummary]:
        return [s for s in self.summary if s.blocking and not s.passed]

    def failed_episodes(self, *, blocking_only: bool = True) -> dict[str, list[str]]:
        """Episode id -> names of the (blocking) checks it failed."""
        blocking = {s.check for s in self.summary if s.blocking or not blocking_only}
        out: dict[str, list[str]] = {}
        for r in self.rows:
            if r["episode_id"] is not None and not r["passed"] and r["check"] in blocking:
                out.setdefault(r["episode_id"], []).append(r["check"])
        return out

    def failures_named(self) -> set[str]:
        """Names of every check with any failed row (what a test asserts on)."""
        return {s.check for s in self.summary if not s.passed}

    def table(self) -> pa.Table:
        return schemas.table_from_rows("audit_result", self.rows)

    def summary_doc(self) -> dict[str, Any]:
        return {"root": self.root, "layout": self.layout, "passed": self.passed,
                "episodes": len({r["episode_id"] for r in self.rows if r["episode_id"]}),
                "checks": [s.to_dict() for s in self.summary], "notes": self.notes}


def verify_seed(inp: AuditInputs) -> None:
    """A release records a salted commitment to its seed: refuse to audit with another seed."""
    doc = inp.release_manifest or {}
    want = doc.get("seed_commitment")
    if not want:
        return
    got = seeding.public_seed_commitment(inp.root_seed)
    if got != want:
        msg = describe("the root seed given does not match the release's seed commitment",
                       file=inp.root / "release_manifest.json", field="seed_commitment",
                       expected=want, found=got, fix="pass the release's --seed-file")
        raise AuditError(msg)


def run(inp: AuditInputs, names: Sequence[str] | None = None, *, on_check=None) -> AuditReport:
    """Run the checks (all, or those named / of the named families) over ``inp``."""
    verify_seed(inp)
    rows: list[dict[str, Any]] = []
    summary: list[CheckSummary] = []
    for check in checks_for(inp, names):
        start = time.perf_counter()
        try:
            got = check.fn(inp)
        except Exception as exc:  # noqa: BLE001 - a crashing check is a failed check, reported
            got = [row(check.family, check.name, False, detail=f"check crashed: {type(exc).__name__}: {exc}")]
        for r in got:
            r["check"], r["family"] = check.name, check.family
        ep = [r for r in got if r["episode_id"] is not None]
        rel = [r for r in got if r["episode_id"] is None]
        failed = [r for r in got if not r["passed"]]
        summary.append(CheckSummary(check.family, check.name, check.blocking, len(ep),
                                    sum(1 for r in ep if not r["passed"]), sum(1 for r in rel if not r["passed"]),
                                    round(time.perf_counter() - start, 3),
                                    failed[0]["detail"] if failed else None))
        rows.extend(got)
        if on_check is not None:
            on_check(summary[-1])
    return AuditReport(str(inp.root), inp.layout, rows, summary, list(inp.notes))


def add_rows(report: AuditReport, rows: list[dict[str, Any]], *, blocking: bool = False) -> None:
    """Append rows of an external check (e.g. the human review log) with their summary line."""
    if not rows:
        return
    ep = [r for r in rows if r["episode_id"] is not None]
    rel = [r for r in rows if r["episode_id"] is None]
    failed = [r for r in rows if not r["passed"]]
    report.summary.append(CheckSummary(rows[0]["family"], rows[0]["check"], blocking, len(ep),
                                       sum(1 for r in ep if not r["passed"]), sum(1 for r in rel if not r["passed"]),
                                       0.0, failed[0]["detail"] if failed else None))
    report.rows.extend(rows)


def record_exclusions(report: AuditReport, excluded: dict[str, str]) -> None:
    """Mark the rows of excluded episodes (``episode_id -> reason``) with their action."""
    for r in report.rows:
        if r["episode_id"] in excluded and not r["passed"]:
            r["action"] = f"excluded: {excluded[r['episode_id']]}"


def write_manifest(report: AuditReport, out_dir: Path) -> dict[str, Path]:
    """``audit_manifest.parquet`` (every row) and ``audit_summary.json`` under ``out_dir``."""
    out_dir = Path(out_dir)
    m = parquet_io.write_table(report.table(), out_dir / "audit_manifest.parquet", schema="audit_result",
                               tree="analysis")
    s = parquet_io.atomic_write_json(out_dir / "audit_summary.json", report.summary_doc())
    return {"manifest": m, "summary": s}


def format_table(report: AuditReport) -> str:
    """The summary table ``evoworld audit`` prints."""
    lines = [f"audit of {report.root} ({report.layout}): {'PASS' if report.passed else 'FAIL'}",
             f"  {'family':10s} {'check':36s} {'block':5s} {'episodes':>8s} {'failed':>7s} {'rel.fail':>8s}  first failure"]
    for s in report.summary:
        flag = "yes" if s.blocking else "no"
        first = (s.first_failure or "")[:110]
        lines.append(f"  {s.family:10s} {s.check:36s} {flag:5s} {s.episodes_checked:8d} {s.episodes_failed:7d} "
                     f"{s.release_rows_failed:8d}  {first}")
    lines.extend(f"  note: {n}" for n in report.notes)
    return "\n".join(lines)
