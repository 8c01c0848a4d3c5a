"""Statistics audits: are the strata the paper reports on covered?

Per episode the strata are: mobility regime of the target, hidden transition class,
staleness (hours from the last positive sighting in the public history to the query) and
spatial difficulty (oracle path length). Release-level rows count each stratum; a stratum
with no episode fails (non-blocking: a one-scene development build may miss some).
Bins: ``manifests/release/release.json`` (authored).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from evoworld_build import params as manifest_params

from .inputs import AuditInputs
from .results import Check, episode_rows, row
from .validity import _history_rows, _needs_private

FAMILY = "statistics"


def _bin(value: float, edges: list[float], unit: str) -> str:
    if value is None or not np.isfinite(value):
        return "none"
    k = int(np.searchsorted(edges, value, side="right"))
    lo = "0" if k == 0 else f"{edges[k - 1]:g}"
    return f"{lo}-{edges[k]:g}{unit}" if k < len(edges) else f">={edges[-1]:g}{unit}"


def strata(inp: AuditInputs) -> dict[str, list[str]]:
    """Stratum label per episode for each of the four stratifications."""
    j = inp.joined
    p = manifest_params.values("release/release")
    outcome = inp.history["outcome"].to_pylist()
    t = inp.history["t"].to_numpy(zero_copy_only=False)
    stale = []
    for _, r in j.iterrows():
        seen = [t[x] for x in _history_rows(inp, r) if x >= 0 and outcome[x] == "seen" and t[x] <= r.query_time]
        stale.append(_bin((r.query_time - max(seen)) / 3600.0 if seen else np.inf, p["staleness_bins_h"], "h"))
    return {
        "mobility": j.mobility.fillna("none").tolist(),
        "transition_class": j.transition_class.fillna("none").tolist(),
        "staleness": stale,
        "spatial_difficulty": [_bin(v, p["spatial_bins_m"], "m") for v in j.oracle_path_m.astype(float)],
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
        got = labels[name]
        for s in want:
            n = sum(1 for g in got if g == s)
            rows.append(row(FAMILY, "strata_covered", n > 0, value=n, threshold=1,
                            detail=f"{name}={s}: {n} episodes"))
    ids = inp.joined.episode_id.tolist()
    known = [all(labels[k][i] != "none" for k in ("mobility", "transition_class")) for i in range(len(ids))]
    details = [", ".join(f"{k}={labels[k][i]}" for k in labels) for i in range(len(ids))]
    return rows + episode_rows(FAMILY, "strata_covered", ids, known, details=details)


CHECKS = (Check("strata_covered", FAMILY, False, strata_covered, True),)
