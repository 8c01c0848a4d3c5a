"""Audit result rows (``schemas/audit_result.schema.json``) and the check registry type."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

FAMILIES = ("validity", "leakage", "statistics")


@dataclass(frozen=True)
class Check:
    """One audit check: ``fn(inputs) -> rows``; a failed blocking check fails the audit."""

    name: str
    family: str
    blocking: bool
    fn: Callable[[Any], list[dict[str, Any]]]
    needs_private: bool = False
    doc: str = ""


def _value(value: Any) -> float | None:
    """A finite number as float, else None (NaN and infinities are not stored)."""
    if value is None:
        return None
    if type(value) is float:  # the common case, without a numpy call per row
        return value if math.isfinite(value) else None
    return None if not np.isfinite(value) else float(value)


def row(family: str, check: str, passed: bool, *, episode_id: str | None = None, value: float | None = None,
        threshold: float | None = None, detail: str | None = None, action: str | None = None) -> dict[str, Any]:
    return {"episode_id": episode_id, "family": family, "check": check, "passed": bool(passed),
            "value": _value(value),
            "threshold": None if threshold is None else float(threshold), "detail": detail, "action": action}


def episode_rows(family: str, check: str, episode_ids: Sequence[str], passed: Iterable[bool], *,
                 details: Sequence[str | None] | None = None, values: Sequence[float | None] | None = None,
                 threshold: float | None = None) -> list[dict[str, Any]]:
    """One row per episode (details only for failures unless given for all)."""
    passed = list(passed)
    n = len(passed)
    if len(episode_ids) != n:
        msg = f"{check}: {len(episode_ids)} episode ids but {n} results"
        raise ValueError(msg)
    thr = None if threshold is None else float(threshold)
    vals = [None] * n if values is None else [_value(v) for v in values]
    dets = [None] * n if details is None else details
    return [{"episode_id": eid, "family": family, "check": check, "passed": bool(ok), "value": v,
             "threshold": thr, "detail": d, "action": None}
            for eid, ok, v, d in zip(episode_ids, passed, vals, dets, strict=True)]


def broadcast(family: str, check: str, episode_ids: Sequence[str], failures: dict[str, str],
              summary: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Per-episode rows for a check computed over files or groups: ``failures`` maps the
    implicated episode ids to what was found; ``summary`` adds release-level rows."""
    rows = [{"episode_id": eid, "family": family, "check": check, "passed": eid not in failures, "value": None,
             "threshold": None, "detail": failures.get(eid), "action": None} for eid in episode_ids]
    return (summary or []) + rows
