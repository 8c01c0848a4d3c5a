"""Audit result rows (``schemas/audit_result.schema.json``) and the check registry type."""

from __future__ import annotations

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


def row(family: str, check: str, passed: bool, *, episode_id: str | None = None, value: float | None = None,
        threshold: float | None = None, detail: str | None = None, action: str | None = None) -> dict[str, Any]:
    return {"episode_id": episode_id, "family": family, "check": check, "passed": bool(passed),
            "value": None if value is None or not np.isfinite(value) else float(value),
            "threshold": None if threshold is None else float(threshold), "detail": detail, "action": action}


def episode_rows(family: str, check: str, episode_ids: Sequence[str], passed: Iterable[bool], *,
                 details: Sequence[str | None] | None = None, values: Sequence[float | None] | None = None,
                 threshold: float | None = None) -> list[dict[str, Any]]:
    """One row per episode (details only for failures unless given for all)."""
    passed = list(passed)
    out = []
    for i, (eid, ok) in enumerate(zip(episode_ids, passed, strict=True)):
        out.append(row(family, check, ok, episode_id=eid,
                       value=None if values is None else values[i], threshold=threshold,
                       detail=None if details is None else details[i]))
    return out


def broadcast(family: str, check: str, episode_ids: Sequence[str], failures: dict[str, str],
              summary: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Per-episode rows for a check computed over files or groups: ``failures`` maps the
    implicated episode ids to what was found; ``summary`` adds release-level rows."""
    rows = [row(family, check, eid not in failures, episode_id=eid, detail=failures.get(eid))
            for eid in episode_ids]
    return (summary or []) + rows
