"""Human spot checks: a stratified sample of episodes, one review sheet per item, a review log.

:func:`write_packet` draws ``n`` episodes stratified by scene, mobility regime, task type and
world variant (round robin over strata in a seeded order, so every stratum is reached
before any gets a second item) and writes, under ``out/``:

- ``items/<k>_<episode_id>/sheet.md``: the episode summary (public fields and the answer),
  the target's history timeline and the causes of its relocations up to the query;
- ``items/<k>_<episode_id>/map.png``: floor map with the start, the candidate states, the
  true state and the valid viewpoints;
- ``review_log.csv``: one line per item to fill in (``decision`` accept / revise / reject,
  ``reviewer``, ``note``).

:func:`read_review_log` parses a filled log (bad lines raise naming file, line, expected and
found) and :func:`review_rows` turns it into ``audit_result`` rows (check ``human_review``).
The sample is stratified by scene rather than by data source: every episode of a build draws
on the same source mixture (see the source accounting), so source is not a per-episode stratum.
"""

from __future__ import annotations

import csv
import io
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from evoworld_build import parquet_io, seeding
from evoworld_build.errors import AuditError, describe
from evoworld_build.observation import receptacle_state_id

from .inputs import AuditInputs
from .results import row

DECISIONS = ("accept", "revise", "reject")
LOG_COLUMNS = ("item", "episode_id", "strata", "decision", "reviewer", "note")
STRATA = ("scene_id", "mobility", "task_type", "world_variant")


def sample(inp: AuditInputs, n: int) -> list[int]:
    """Row numbers of ``inp.joined`` for a stratified sample of ``n`` episodes."""
    j = inp.joined
    g = seeding.rng(inp.root_seed, "review-sample")
    groups: dict[tuple, list[int]] = defaultdict(list)
    for i, key in zip(j.index, j[list(STRATA)].fillna("none").itertuples(index=False, name=None), strict=True):
        groups[key].append(int(i))
    keys = sorted(groups)
    order = [keys[k] for k in g.permutation(len(keys))]
    pools = {k: [groups[k][x] for x in g.permutation(len(groups[k]))] for k in order}
    picked: list[int] = []
    while len(picked) < n and any(pools.values()):
        for k in order:
            if pools[k] and len(picked) < n:
                picked.append(pools[k].pop())
    return picked


def _state_xy(inp: AuditInputs, scene: str) -> dict[str, np.ndarray]:
    """Public state id -> mean xy of its receptacle's slots."""
    sd = inp.scenes[scene]
    s = sd.index.slots
    out = {}
    for rec, grp in s.groupby("receptacle_id"):
        out[receptacle_state_id(inp.root_seed, scene, rec)] = grp[["x", "y"]].to_numpy(float).mean(axis=0)
    return out


def _map_png(inp: AuditInputs, r, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sd = inp.scenes[r.scene_id]
    nav = sd.index.nav
    meta = nav.meta()
    ny, nx = meta["shape"]
    ox, oy, cell = meta["origin"][0], meta["origin"][1], meta["cell"]
    floor = np.asarray(nav.labels) > 0
    fig, ax = plt.subplots(figsize=(6, 6), dpi=90)
    ax.imshow(floor, origin="lower", cmap="Greys", alpha=0.35, extent=(ox, ox + nx * cell, oy, oy + ny * cell))
    xy = _state_xy(inp, r.scene_id)
    cands = [c for c in (r.candidate_states if r.candidate_states is not None else []) if c in xy]
    if cands:
        pts = np.stack([xy[c] for c in cands])
        ax.scatter(pts[:, 0], pts[:, 1], marker="s", c="tab:gray", label="candidate states")
    v = np.asarray(r.valid_viewpoints if r.valid_viewpoints is not None else [], float).reshape(-1, 5)
    if len(v):
        ax.scatter(v[:, 0], v[:, 1], s=6, c="tab:green", label="valid viewpoints")
    if r.current_state in xy:
        ax.scatter(*xy[r.current_state], marker="*", s=250, c="tab:red", label="true state")
    sp = np.asarray(r.start_pose, float)
    ax.scatter(sp[0], sp[1], marker="^", s=120, c="tab:blue", label="start")
    ax.arrow(sp[0], sp[1], 0.5 * np.cos(sp[3]), 0.5 * np.sin(sp[3]), color="tab:blue", width=0.02)
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(f"{r.episode_id} ({r.task_type}, {r.world_variant})", fontsize=9)
    with parquet_io.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def _sheet(inp: AuditInputs, r) -> str:
    hist = inp.history.to_pandas().set_index("evidence_id")
    # a row the episodes of several splits reference sits in each split's history file
    hist = hist[~hist.index.duplicated()]
    lines = [f"# Review item {r.episode_id}", "", "## Episode", ""]
    for c in ("task_type", "split", "scene_id", "target_category", "query_time", "target_description",
              "language_goal", "question", "world_variant", "mobility", "current_state", "transition_class",
              "oracle_path_m", "budget_path_m", "budget_time_s", "eqa_answer"):
        lines.append(f"- {c}: {r[c]}")
    lines += ["", "## History timeline (public evidence the agent gets)", "",
              "| t (h) | outcome | state | confidence | coverage |", "|---|---|---|---|---|"]
    for e in r.history_evidence_ids if r.history_evidence_ids is not None else []:
        if e in hist.index:
            h = hist.loc[e]
            lines.append(f"| {h.t / 3600:.2f} | {h.outcome} | {h.state_id} | {h.confidence:.2f} | {h.coverage:.2f} |")
    lines += ["", "## Relocations of the target up to the query (private causes)", "",
              "| t (h) | from | to | cause | activity | actor |", "|---|---|---|---|---|---|"]
    ev = inp.scenes[r.scene_id].events[r.world_variant].to_pandas()
    ev = ev[(ev.object_id == r.object_id) & (ev.t <= r.query_time)].tail(20)
    for _, e in ev.iterrows():
        lines.append(f"| {e.t / 3600:.2f} | {e.from_state} | {e.to_state} | {e.cause} | {e.activity} | {e.actor} |")
    lines += ["", "## Checklist", "", "- Are the relocation reasons and household routine plausible?",
              "- Is the negative evidence semantically consistent?", "- Is the language goal or question clear?",
              "", "Record accept / revise / reject with a note in review_log.csv.", ""]
    return "\n".join(lines)


def write_packet(inp: AuditInputs, n: int, out: Path) -> Path:
    """Write the review packet for a stratified sample of ``n`` episodes; returns the log path."""
    if not inp.scenes or inp.private.num_rows == 0:
        msg = describe("review needs the private bundle", file=inp.root, fix="pass --private")
        raise AuditError(msg)
    j = inp.joined
    out = Path(out)
    log = io.StringIO()
    w = csv.writer(log, lineterminator="\n")
    w.writerow(LOG_COLUMNS)
    for k, i in enumerate(sample(inp, n)):
        r = j.loc[i]
        item = f"{k:03d}_{r.episode_id}"
        folder = out / "items" / item
        parquet_io.atomic_write_text(folder / "sheet.md", _sheet(inp, r))
        _map_png(inp, r, folder / "map.png")
        strata = ";".join(f"{s}={r[s]}" for s in STRATA)
        w.writerow([item, r.episode_id, strata, "", "", ""])
    return parquet_io.atomic_write_text(out / "review_log.csv", log.getvalue())


def read_review_log(path: Path) -> list[dict[str, str]]:
    """Filled review log rows (blank decisions are kept as 'pending')."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    reader = csv.DictReader(io.StringIO(text))
    if tuple(reader.fieldnames or ()) != LOG_COLUMNS:
        msg = describe("review log header", file=path, line=1, expected=",".join(LOG_COLUMNS),
                       found=",".join(reader.fieldnames or []))
        raise AuditError(msg)
    rows = []
    for line, rec in enumerate(reader, start=2):
        d = (rec["decision"] or "").strip().lower()
        if d and d not in DECISIONS:
            msg = describe("unknown review decision", file=path, line=line, field="decision",
                           expected=" / ".join(DECISIONS), found=rec["decision"])
            raise AuditError(msg)
        rows.append({**rec, "decision": d or "pending"})
    return rows


def review_rows(logs: list[Path]) -> list[dict[str, Any]]:
    """``human_review`` audit rows: a reject fails its episode; counts per decision."""
    out, counts = [], defaultdict(int)
    for path in logs:
        for rec in read_review_log(path):
            counts[rec["decision"]] += 1
            out.append(row("statistics", "human_review", rec["decision"] != "reject", episode_id=rec["episode_id"],
                           detail=f"{rec['decision']} by {rec['reviewer'] or '?'}: {rec['note']}"))
    summary = row("statistics", "human_review", counts.get("reject", 0) == 0, value=counts.get("reject", 0),
                  detail=", ".join(f"{k}={v}" for k, v in sorted(counts.items())) or "no reviews")
    return [summary, *out]
