"""Statistics audits: are the strata the paper reports on covered?

Per episode the strata are: mobility regime of the target, hidden transition class,
staleness (hours from the last positive sighting in the public history to the query) and
spatial difficulty (oracle path length). Release-level rows count each stratum; a stratum
with no episode fails (non-blocking: a one-scene development build may miss some).
Bins: ``manifests/release/release.json`` (authored).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from evoworld_build import params as manifest_params

from .inputs import AuditInputs
from .results import Check, episode_rows, row
from .validity import _needs_private

FAMILY = "statistics"


def _bin(value: float, edges: list[float], unit: str) -> str:
    if value is None or not np.isfinite(value):
        return "none"
    return _bin_label(int(np.searchsorted(edges, value, side="right")), edges, unit)


def _bin_label(k: int, edges: list[float], unit: str) -> str:
    lo = "0" if k == 0 else f"{edges[k - 1]:g}"
    return f"{lo}-{edges[k]:g}{unit}" if k < len(edges) else f">={edges[-1]:g}{unit}"


def _bins(values: np.ndarray, edges: list[float], unit: str) -> list[str]:
    """:func:`_bin` of every value (one ``searchsorted`` for all)."""
    values = np.asarray(values, dtype=np.float64)
    labels = [_bin_label(k, edges, unit) for k in range(len(edges) + 1)]
    k = np.searchsorted(edges, values, side="right")
    finite = np.isfinite(values)
    return [labels[b] if ok else "none" for b, ok in zip(k.tolist(), finite.tolist(), strict=True)]


def last_sighting(inp: AuditInputs) -> np.ndarray:
    """(n,) time of each episode's last positive pre-query sighting in its public history
    (-inf when there is none)."""
    eh = inp.episode_history
    outcome = np.asarray(inp.history["outcome"].to_pylist(), dtype=object)
    t = inp.history["t"].to_numpy(zero_copy_only=False).astype(np.float64)
    qt = inp.joined.query_time.to_numpy(dtype=np.float64)
    out = np.full(len(qt), -np.inf)
    found = eh.rows >= 0
    r = np.maximum(eh.rows, 0)
    if len(t):
        seen = found & (outcome[r] == "seen") & (t[r] <= qt[eh.episode])
        np.maximum.at(out, eh.episode[seen], t[r[seen]])
    return out


def strata(inp: AuditInputs) -> dict[str, list[str]]:
    """Stratum label per episode for each of the four stratifications."""
    j = inp.joined
    p = manifest_params.values("release/release")
    last = last_sighting(inp)
    qt = j.query_time.to_numpy(dtype=np.float64)
    hours = np.where(np.isfinite(last), (qt - last) / 3600.0, np.inf)
    return {
        "mobility": j.mobility.fillna("none").tolist(),
        "transition_class": j.transition_class.fillna("none").tolist(),
        "staleness": _bins(hours, p["staleness_bins_h"], "h"),
        "spatial_difficulty": _bins(j.oracle_path_m.astype(float).to_numpy(), p["spatial_bins_m"], "m"),
    }


def _expected(inp: AuditInputs) -> dict[str, list[str]]:
    p = manifest_params.values("release/release")
    mob = sorted({o["mobility"] for sd in inp.scenes.values() for o in sd.profile["objects"]})
    st = p["staleness_bins_h"]
    sp = p["spatial_bins_m"]
    return {"mobility": mob, "transition_class": list(p["transition_classes"]),
            "staleness": [_bin(v, st, "h") for v in [0.0, *st]],
            "spatial_difficulty": [_bin(v, sp, "m") for v in [0.0, *sp]]}


def strata_covered(inp: AuditInputs) -> list[dict[str, Any]]:
    if (r := _needs_private(inp, "strata_covered")) is not None:
        return r
    labels = strata(inp)
    rows = []
    for name, want in _expected(inp).items():
        got = Counter(labels[name])
        for s in want:
            n = got.get(s, 0)
            rows.append(row(FAMILY, "strata_covered", n > 0, value=n, threshold=1,
                            detail=f"{name}={s}: {n} episodes"))
    ids = inp.joined.episode_id.tolist()
    known = [all(labels[k][i] != "none" for k in ("mobility", "transition_class")) for i in range(len(ids))]
    details = [", ".join(f"{k}={labels[k][i]}" for k in labels) for i in range(len(ids))]
    return rows + episode_rows(FAMILY, "strata_covered", ids, known, details=details)


CHECKS = (Check("strata_covered", FAMILY, False, strata_covered, True),)
