"""Source accounting: N_raw, N_std, N_used, N_ref per source, with checksums and quarantine.

Definitions (the paper, appendix B.1 "Source alignment and accounting"):

- **N_raw**: raw source records read, in the source's own unit: a sensor row for CASAS,
  ARAS and OPPORTUNITY, an annotation row for HD-EPIC, a sequence for ParaHome and
  HOMER+. Adapters report it per file while parsing (``Adapter.raw_rows``); where one does
  not, its ``count_raw(path, root)`` or else every non-empty line of the file counts.
- **N_std**: normalized records (``source_event`` rows) produced by the adapter.
- **N_used**: distinct normalized records referenced by at least one retained generation
  rule, i.e. by a prior parameter that was fitted (not a fallback).
- **N_ref**: total references by those parameters, reuse allowed (a record used by three
  parameters counts three times).

The manifest of each source (``schemas/source_manifest.schema.json``) also lists every
input file read with its size and SHA-256, the quarantine by reason with first locations,
and unmapped vocabulary terms with counts. Manifests carry no timestamps, so the same
inputs give byte-identical files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

import adapters

from . import config
from .errors import AdapterError, EvoWorldError
from .priors import PARAMETERS, PriorsFit
from .sources import IngestResult, ingest_source

MANIFEST_SCHEMA = "source_manifest"
MANIFEST_ID = "urn:evoworld:schema:source_manifest"
#: Display names and raw units of the paper's source table, in its row order.
DISPLAY = {"casas": "CASAS", "aras": "ARAS", "hd_epic": "HD-EPIC", "parahome": "ParaHome",
           "opportunity": "OPPORTUNITY", "homer": "HOMER+ (sim.)"}
RAW_UNITS = {"casas": "sensor rows", "aras": "sensor rows", "opportunity": "sensor rows",
             "hd_epic": "annotation rows", "parahome": "sequences", "homer": "sequences"}
ORDER = ("casas", "aras", "hd_epic", "parahome", "opportunity", "homer")


@dataclass
class SourceRun:
    """One source's ingest outcome: a result, or why there is none."""

    name: str
    status: str  # present | absent | unavailable
    result: IngestResult | None = None
    reason: str | None = None
    folder: str = ""
    role: str = ""


def source_folder(name: str, sources_root: Path | None = None) -> Path:
    """Where source ``name``'s raw files live (``shared/sources/<adapter.folder>``)."""
    root = sources_root if sources_root is not None else config.sources_root()
    return root / adapters.get(name).folder


def run_source(name: str, sources_root: Path | None = None, *, strict: bool = False) -> SourceRun:
    """Ingest one source if its adapter imports and its folder has files it reads."""
    try:
        adapter = adapters.get(name)
    except ImportError as exc:  # adapter module not written / broken: say so, do not crash the table
        return SourceRun(name, "unavailable", reason=f"adapter cannot be imported: {exc}")
    root = (sources_root if sources_root is not None else config.sources_root()) / adapter.folder
    base = SourceRun(name, "absent", folder=adapter.folder, role=adapter.role)
    shown = f"sources/{adapter.folder}"  # relative, so manifests do not depend on the machine
    if not root.is_dir():
        base.reason = f"no folder {shown}"
        return base
    if not adapter.discover(root):
        base.reason = f"no readable input under {shown}"
        return base
    base.status, base.result = "present", ingest_source(name, root, strict=strict)
    return base


def run_sources(names: list[str] | None = None, sources_root: Path | None = None, *,
                strict: bool = False) -> dict[str, SourceRun]:
    """:func:`run_source` for ``names`` (default: every registered adapter)."""
    return {n: run_source(n, sources_root, strict=strict) for n in (names or adapters.names())}


def count_raw(name: str, result: IngestResult) -> dict[str, int]:
    """Raw records per input file: what the adapter reported while parsing (``raw_rows``),
    else its ``count_raw(path, root)``, else the file's non-empty lines."""
    adapter = adapters.get(name)
    out = {}
    for rel, info in result.files.items():
        path = result.root / rel
        if info.get("raw_rows") is not None:
            out[rel] = int(info["raw_rows"])
        elif hasattr(adapter, "count_raw"):
            out[rel] = int(adapter.count_raw(path, result.root))
        else:
            with open(path, "rb") as fh:
                out[rel] = sum(1 for line in fh if line.strip())
    return out


def source_manifest(run: SourceRun, fit: PriorsFit | None) -> dict:
    """The accounting manifest of one source (``schemas/source_manifest.schema.json``)."""
    usage = (fit.usage.get(run.name, {}) if fit else {})
    doc = {"schema": MANIFEST_ID, "source": run.name, "display_name": DISPLAY.get(run.name, run.name),
           "folder": run.folder, "role": run.role, "status": run.status, "reason": run.reason,
           "raw_unit": RAW_UNITS.get(run.name, "rows"), "n_raw": 0, "n_std": 0, "n_used": 0, "n_ref": 0,
           "files": {}, "events_by_kind": {}, "quarantine": {"total": 0, "dropped": 0, "repaired": 0, "by_reason": {}}, "unmapped": {},
           "parameters": {}}
    if run.result is None:
        return doc
    res = run.result
    raw = count_raw(run.name, res)
    rows = [r for r in usage.values() if len(r)]
    kinds = res.table.column("event_kind").to_pylist()
    doc.update({
        "n_raw": int(sum(raw.values())), "n_std": int(res.n_events),
        "n_used": int(np.unique(np.concatenate(rows)).size) if rows else 0,
        "n_ref": int(sum(len(r) for r in rows)),
        "files": {rel: {"bytes": info["bytes"], "sha256": info["sha256"], "events": info["events"],
                        "raw_records": raw[rel]} for rel, info in sorted(res.files.items())},
        "events_by_kind": {k: kinds.count(k) for k in sorted(set(kinds))},
        "quarantine": res.quarantine.to_dict(), "unmapped": res.unmapped.to_dict(),
        "parameters": {p: {"n_used": int(len(r)), "n_ref": int(len(r))} for p, r in sorted(usage.items())},
    })
    return doc


def build_manifests(runs: dict[str, SourceRun], fit: PriorsFit | None) -> dict[str, dict]:
    return {name: source_manifest(run, fit) for name, run in runs.items()}


def summary(manifests: dict[str, dict]) -> dict:
    """The source table as data (``manifests/sources/accounting.json``)."""
    rows = [{k: m[k] for k in ("source", "display_name", "status", "raw_unit", "n_raw", "n_std", "n_used", "n_ref")}
            for m in _ordered(manifests)]
    retained = sorted(p.name for p in PARAMETERS if any(p.name in m["parameters"] for m in manifests.values()))
    return {"schema": "urn:evoworld:schema:source_accounting", "rows": rows, "retained_parameters": retained}


def _ordered(manifests: dict[str, dict]) -> list[dict]:
    return sorted(manifests.values(), key=lambda m: (ORDER.index(m["source"]) if m["source"] in ORDER else 99,
                                                     m["source"]))


def format_table(manifests: dict[str, dict]) -> str:
    """The paper's source table (Source, N_raw, N_std, N_used, N_ref) for what is present."""
    lines = [f"{'Source':<16}{'N_raw':>14}{'N_std':>11}{'N_used':>9}{'N_ref':>9}  status"]
    for m in _ordered(manifests):
        unit = " seq." if m["raw_unit"] == "sequences" else ""
        if m["status"] != "present":
            lines.append(f"{m['display_name']:<16}{'-':>14}{'-':>11}{'-':>9}{'-':>9}  {m['status']}: {m['reason']}")
            continue
        lines.append(f"{m['display_name']:<16}{m['n_raw']:>9,}{unit:<5}{m['n_std']:>11,}{m['n_used']:>9,}"
                     f"{m['n_ref']:>9,}  present, quarantined {m['quarantine']['total']:,}"
                     f" (dropped {m['quarantine']['dropped']:,})")
    return "\n".join(lines)


def format_quarantine(manifest: dict) -> str:
    """Quarantine of one source for the screen: reason, count, first locations."""
    q = manifest["quarantine"]
    if not q["total"]:
        return f"{manifest['source']}: nothing quarantined"
    out = [f"{manifest['source']}: {q['total']:,} quarantined"]
    for reason, info in q["by_reason"].items():
        out.append(f"  {info['count']:>8,}  {reason}  (first: {', '.join(info['first'])})")
    return "\n".join(out)


def write_manifests(manifests: dict[str, dict], out_dir: Path) -> list[Path]:
    """Write ``<out_dir>/<source>.json`` per source and ``accounting.json``, atomically, validated."""
    from .parquet_io import atomic_write_json

    out_dir.mkdir(parents=True, exist_ok=True)
    written = [atomic_write_json(out_dir / f"{name}.json", m, schema=MANIFEST_SCHEMA)
               for name, m in sorted(manifests.items())]
    written.append(atomic_write_json(out_dir / "accounting.json", summary(manifests)))
    return written


def accounting(names: list[str] | None = None, sources_root: Path | None = None, *,
               strict: bool = False) -> tuple[dict[str, SourceRun], PriorsFit, dict[str, dict]]:
    """Ingest, fit the priors, and build the accounting manifests in one call."""
    from .priors import fit_priors

    runs = run_sources(names, sources_root, strict=strict)
    tables = {n: r.result.table for n, r in runs.items() if r.result is not None}
    files = {n: sorted(r.result.files) for n, r in runs.items() if r.result is not None}
    try:
        fit = fit_priors(tables, files)
    except EvoWorldError:
        raise
    except (KeyError, ValueError, TypeError) as exc:  # a fitter met events it cannot use
        msg = f"fitting the priors failed on the ingested events: {type(exc).__name__}: {exc}"
        raise AdapterError(msg) from exc
    return runs, fit, build_manifests(runs, fit)
