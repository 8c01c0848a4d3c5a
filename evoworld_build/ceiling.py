"""The paired-world ceiling: how far could any belief beat Last Seen in each world?

A maintainer's diagnostic of a build. It reads PRIVATE world events, so its output is private
like the build's ``private/`` tree. The paper's paired-world pattern is that a belief gains
much more over Last Seen in routine worlds than in random ones. That pattern needs the routine
world's changes to be more predictable from the public history than the random world's.
This module measures how much more, from the truth, in seconds, without running an agent.

For every N1-N4 episode of the build (all splits), ``s_last`` is the target's last positive
sighting in the world's public patrol log before the query. Each predictor names one state;
it is scored against the episode's true state:

- ``last_seen``: ``s_last``.
- ``clock_table``: the most frequent true state given (object, ``s_last``, hour bin of the
  sighting, hour bin of the query). It is counted on a time grid of the same world's truth
  over the whole horizon, so it is an in-sample upper bound for calendar-conditioned beliefs
  (the reference belief's rho, relocation and analogue tables condition on these keys).
- ``next_state``: scored on changed episodes only (true state != ``s_last``). It is the most
  frequent next placed state after ``s_last`` in the world's events: what knowing the
  sequence, but not the time, names.
- ``yesterday``: changed episodes only. The true state at the same clock time one day before
  the query: how far the world repeats itself from day to day (a household that uses the
  same mug at the same meal every day). ``yesterday_gap`` is its routine minus random: +2.5
  points on the default house's dev seed (26.9% against 24.4%), so these worlds hardly
  repeat themselves. (The paper's code does not repeat days either: its routine world is a
  cyclic tour, one move a day at fixed hours, which ``next_state`` and the clock table see.)

The clock table is fitted in-sample, so in a random world it also scores by remembering that
world's own days. The held-out section (:func:`held_out_changes`) does not: it fits on the
train days and asks, at test-day grid times when the object is not where it was last seen,
where it went, with and without the hour of the query. That is the question a belief answers
on a changed target, and the one the paired-world pattern needs the routine world to answer
better than the random world.

Summary numbers of a build:

- ``gain = clock_table - last_seen`` per world: what calendar knowledge adds to a Top-1 guess.
- ``sequence_gap``: routine minus random ``next_state`` on changed episodes. When the target has
  moved, this is how much better the routine world's sequence names where it went. N2-N4
  allow several inspections, so a belief's navigation gain also depends on how it ranks
  the alternatives, not only on its Top-1 guess.
- ``held_out_gap``: routine minus random held-out ``with_time`` Top-1. On the default house's
  dev seed it is +4.1 (45.1 vs 41.0). Per regime, routine objects score 58.6 vs 60.2, and
  the clock adds 2 points over (object, last state) in the routine world. So the routine
  chains' destinations are no easier to name from the history than their permuted copies.
  A routine object has few places, and the random control keeps each object's multiset of
  destinations.

Neither number predicts navigation SR on its own. The house matters too: in a small house
the shared planner reaches most candidates within the budget whatever the belief. Measured
with validate-solvability on the default seed, with Reference minus Last Seen SR (both
through the shared planner, routine / random):

- evo-house-003 (default, 4 residents): sequence gap +3, SR gains +3.1 / +2.5; with the
  residents' habitual times (personas): gap +5.9, SR gains +2.5 / +4.3; and with
  episode ends permuted within dwell classes: gap +4.5, SR gains +3.1 / +7.5;
- evo-house-003 drawn with 1 resident: gap +8, gains -0.6 / +5.0;
- evo-house-006 (2 residents, 7 rooms): gap +12.5, gains +6.4 / +5.7;
- evo-house-008 (1 resident, 8 rooms): gap +12, gains +7.7 / +1.5;
- evo-house-017 (2 residents, 8 rooms): gap +4, gains +8.9 / +1.9.

Each of these is one household, with intervals of about +-8 points. Pooled over households
(``benchmarks/paired_worlds.py``): the default house, 4 households, +3.3 / +3.1 (1bc2473); the two
8-room houses, 3 households each, +5.3 / +2.3.
"""

from __future__ import annotations

import bisect
import itertools
from collections import Counter, defaultdict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import evaluator, parquet_io
from . import params as manifest_params
from .belief import DAY_S
from .errors import EvaluationError, describe
from .evaluator import SPLITS
from .observation import CARRIED
from .queries import VARIANTS

PROTOCOLS = ("N1", "N2", "N3", "N4")


@dataclass(frozen=True)
class CeilingParams:
    """Grid and bins of the clock table (``manifests/household/definitions.json``)."""

    grid_s: float
    grid_hours: tuple[float, float]
    hour_bin_h: float

    @classmethod
    def from_manifest(cls) -> CeilingParams:
        d = manifest_params.values("household/definitions")
        return cls(float(d["ceiling_grid_s"]), tuple(float(x) for x in d["ceiling_grid_hours"]),
                   float(d["ceiling_hour_bin_h"]))

    def hour_bins(self, t: np.ndarray) -> np.ndarray:
        return ((np.asarray(t, dtype=float) % DAY_S) / 3600.0 // self.hour_bin_h).astype(int)

    def hour_bin(self, t: float) -> int:
        return int(self.hour_bins(t))


class Timeline:
    """One object's true placed state over time, from its world events (time-sorted)."""

    def __init__(self, t: np.ndarray, first_from: str, to_state: np.ndarray):
        self.t, self.first_from, self.to_state = t, first_from, to_state

    def at(self, t: float) -> str:
        j = bisect.bisect_right(self.t, t) - 1
        return self.first_from if j < 0 else str(self.to_state[j])

    def at_many(self, t: np.ndarray) -> np.ndarray:
        j = np.searchsorted(self.t, t, side="right") - 1
        return np.where(j < 0, self.first_from, self.to_state[np.maximum(j, 0)].astype(str))


def timelines(events: Any) -> dict[str, Timeline]:
    """Object id -> :class:`Timeline` of a world_event table (objects without events are absent)."""
    df = events.select(["t", "object_id", "from_state", "to_state"]).to_pandas().sort_values("t", kind="stable")
    return {o: Timeline(g.t.to_numpy(), str(g.from_state.iloc[0]), g.to_state.to_numpy())
            for o, g in df.groupby("object_id", sort=True)}


def sightings(observations: Any) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Object id -> (times, states) of its positive public sightings, time-sorted."""
    df = observations.select(["t", "object_id", "state_id", "outcome"]).to_pandas()
    df = df[(df.outcome == "seen") & df.state_id.notna()].sort_values("t", kind="stable")
    return {o: (g.t.to_numpy(), g.state_id.to_numpy()) for o, g in df.groupby("object_id", sort=True)}


def last_sighting(sight: tuple[np.ndarray, np.ndarray] | None, t: float) -> tuple[float, str] | None:
    if sight is None:
        return None
    i = bisect.bisect_right(sight[0], t) - 1
    return None if i < 0 else (float(sight[0][i]), str(sight[1][i]))


def grid_cells(tl: Mapping[str, Timeline], sight: Mapping[str, tuple[np.ndarray, np.ndarray]],
               days: range, p: CeilingParams) -> Iterator[tuple[str, str, int, int, str]]:
    """(object, s_last, hour bin of the sighting, hour bin of t, true placed state at t) for
    every grid time t of ``days`` after the object's first sighting (carried times skipped)."""
    lo, hi = p.grid_hours
    day_grid = np.arange(lo * 3600.0, hi * 3600.0, p.grid_s)
    grid = np.concatenate([d * DAY_S + day_grid for d in days]) if len(days) else np.zeros(0)
    grid_bin = p.hour_bins(grid)
    for o, (st, ss) in sight.items():
        if o not in tl:
            continue
        i = np.searchsorted(st, grid, side="right") - 1  # last sighting at or before each grid time
        keep = i >= 0
        truth = tl[o].at_many(grid[keep])
        i = i[keep]
        last_bin = p.hour_bins(st[i])
        for s_last, hs, hq, y in zip(ss[i].astype(str), last_bin, grid_bin[keep], truth, strict=True):
            if y != CARRIED:
                yield o, s_last, int(hs), int(hq), str(y)


def clock_table(tl: Mapping[str, Timeline], sight: Mapping[str, tuple[np.ndarray, np.ndarray]], days: int,
                p: CeilingParams) -> dict[tuple, Counter]:
    """(object, s_last, hour bin of the sighting, hour bin of t) -> counts of the true state at t."""
    table: dict[tuple, Counter] = defaultdict(Counter)
    for o, s_last, hs, hq, y in grid_cells(tl, sight, range(days), p):
        table[(o, s_last, hs, hq)][y] += 1
    return table


def held_out_changes(tl: Mapping[str, Timeline], sight: Mapping[str, tuple[np.ndarray, np.ndarray]],
                     mobility: Mapping[str, str], train: range, test: range, p: CeilingParams) -> dict[str, Counter]:
    """Where did it go? Top-1 hits on held-out days, at grid times when the object is not where
    it was last seen, per stratum ('all' and each mobility regime).

    Two tables are counted on the ``train`` days only, over the same changed grid times:
    ``with_time`` keys (object, s_last, hour bin of t), backing off to ``without_time``'s
    (object, s_last). Unlike the in-sample clock table, a random world cannot score by
    remembering its own days here: the difference ``with_time - without_time`` is what the
    clock teaches about a change, and the routine world should show more of it than the random.
    """
    timed: dict[tuple, Counter] = defaultdict(Counter)
    untimed: dict[tuple, Counter] = defaultdict(Counter)
    for o, s_last, _, hq, y in grid_cells(tl, sight, train, p):
        if y != s_last:
            timed[(o, s_last, hq)][y] += 1
            untimed[(o, s_last)][y] += 1
    out: dict[str, Counter] = defaultdict(Counter)
    for o, s_last, _, hq, y in grid_cells(tl, sight, test, p):
        if y == s_last:
            continue
        plain = _mode(untimed.get((o, s_last)))
        clock = _mode(timed.get((o, s_last, hq))) or plain
        for stratum in ("all", mobility.get(o, "unknown")):
            out[stratum]["n"] += 1
            out[stratum]["with_time"] += clock == y
            out[stratum]["without_time"] += plain == y
    return out


def next_states(tl: Mapping[str, Timeline]) -> dict[tuple[str, str], Counter]:
    """(object, placed state) -> counts of the next different placed state (carried spells skipped)."""
    out: dict[tuple[str, str], Counter] = defaultdict(Counter)
    for o, line in tl.items():
        seq = [line.first_from, *[str(s) for s in line.to_state if s != CARRIED]]
        for a, b in itertools.pairwise(seq):
            if a != b:
                out[(o, a)][b] += 1
    return out


def _mode(c: Counter | None) -> str | None:
    return min(c.items(), key=lambda kv: (-kv[1], kv[0]))[0] if c else None


def score_world(episodes: Sequence[tuple[str, float, str, str]], tl: Mapping[str, Timeline],
                sight: Mapping[str, tuple[np.ndarray, np.ndarray]], days: int,
                p: CeilingParams) -> dict[str, Counter]:
    """Hit counts per stratum ('all', each mobility, 'changed') of one world's episodes.

    ``episodes``: (object id, query time, true state, mobility).
    """
    table = clock_table(tl, sight, days, p)
    nxt = next_states(tl)
    out: dict[str, Counter] = defaultdict(Counter)
    for obj, tq, truth, mobility in episodes:
        last = last_sighting(sight.get(obj), tq)
        if last is None:
            continue
        t_last, s_last = last
        clock = _mode(table.get((obj, s_last, p.hour_bin(t_last), p.hour_bin(tq)))) or s_last
        for stratum in ("all", mobility):
            out[stratum]["n"] += 1
            out[stratum]["last_seen"] += s_last == truth
            out[stratum]["clock_table"] += clock == truth
        if s_last != truth:
            out["changed"]["n"] += 1
            out["changed"]["clock_table"] += clock == truth
            out["changed"]["next_state"] += _mode(nxt.get((obj, s_last))) == truth
            # day-to-day regularity: the truth at the same clock time a day earlier (an
            # object without events is where it always was: the sighting was a false alarm)
            before = tl[obj].at(tq - DAY_S) if obj in tl else truth
            out["changed"]["yesterday"] += tq >= DAY_S and before == truth
    return out


def _episodes_by_world(scene_dir: Path) -> dict[str, list[tuple[str, float, str, str]]]:
    out: dict[str, list[tuple[str, float, str, str]]] = defaultdict(list)
    for split in SPLITS:
        eps = evaluator.load_episodes(scene_dir, split, PROTOCOLS, with_history=False)
        for row in eps.public:
            priv = eps.private[row["episode_id"]]
            out[str(priv["world_variant"])].append((str(row["object_id"]), float(row["query_time"]),
                                                    str(priv["current_state"]), str(priv["mobility"])))
    return out


def _stage_file(path: Path) -> Path:
    if not path.is_file():
        msg = describe("build folder lacks a stage output the ceiling needs", file=path,
                       expected="a complete build (evoworld build-scene)", found="missing", fix="rebuild the scene")
        raise EvaluationError(msg)
    return path


def _stage_table(path: Path, schema: str) -> Any:
    return parquet_io.read_table(_stage_file(path), schema=schema)


def ceiling(build_dir: str | Path, params: CeilingParams | None = None) -> dict[str, Any]:
    """The ceiling report of every scene of a build, pooled: per world, hits per stratum and predictor."""
    p = params or CeilingParams.from_manifest()
    days = int(manifest_params.value("build/default", "days"))
    d = manifest_params.values("household/definitions")
    train = range(int(d["train_days"][0]), min(days, int(d["train_days"][1]) + 1))
    test = range(int(d["test_days"][0]), min(days, int(d["test_days"][1]) + 1))
    pooled: dict[str, dict[str, Counter]] = {v: defaultdict(Counter) for v in VARIANTS}
    held: dict[str, dict[str, Counter]] = {v: defaultdict(Counter) for v in ("routine", "random")}
    scenes = []
    for sd in evaluator.scene_dirs(build_dir):
        scenes.append(sd.name)
        by_world = _episodes_by_world(sd)
        mobility = _mobility(sd / "stages" / "worlds" / "household_profile.json")
        for v in VARIANTS:
            events = _stage_table(sd / "stages" / "worlds" / "worlds" / f"{v}.parquet", "world_event")
            obs = _stage_table(sd / "stages" / "patrol" / "public" / f"{v}.parquet", "observation")
            tl, sight = timelines(events), sightings(obs)
            for stratum, c in score_world(by_world.get(v, []), tl, sight, days, p).items():
                pooled[v][stratum].update(c)
            if v in held:
                for stratum, c in held_out_changes(tl, sight, mobility, train, test, p).items():
                    held[v][stratum].update(c)
    worlds = {v: {s: _rates(c) for s, c in sorted(strata.items())} for v, strata in pooled.items()}
    gains = {v: _gain(w.get("all")) for v, w in worlds.items()}
    seq = [worlds[v].get("changed", {}).get("next_state") for v in ("routine", "random")]
    gap = None if None in seq else round(float(seq[0]) - float(seq[1]), 1)
    yday = [worlds[v].get("changed", {}).get("yesterday") for v in ("routine", "random")]
    held_rates = {v: {s: _rates(c) for s, c in sorted(strata.items())} for v, strata in held.items()}
    timed = [held_rates[v].get("all", {}).get("with_time") for v in ("routine", "random")]
    return {"scenes": scenes, "params": {"grid_s": p.grid_s, "grid_hours": list(p.grid_hours),
                                         "hour_bin_h": p.hour_bin_h, "train_days": [train.start, train.stop - 1],
                                         "test_days": [test.start, test.stop - 1]},
            "worlds": worlds, "gain": gains, "sequence_gap": gap,
            "yesterday_gap": None if None in yday else round(float(yday[0]) - float(yday[1]), 1),
            "held_out": held_rates,
            "held_out_gap": None if None in timed else round(float(timed[0]) - float(timed[1]), 1)}


def _mobility(path: Path) -> dict[str, str]:
    """Object id -> mobility regime, from the build's private household profile."""
    profile = parquet_io.read_json(_stage_file(path), schema="household_profile")
    return {str(o["object_id"]): str(o["mobility"]) for o in profile["objects"]}


def _rates(c: Counter) -> dict[str, Any]:
    n = int(c["n"])
    return {"n": n, **{k: round(100.0 * c[k] / n, 1) if n else None for k in sorted(c) if k != "n"}}


def _gain(row: Mapping[str, Any] | None) -> float | None:
    if not row or row.get("clock_table") is None:
        return None
    return round(float(row["clock_table"]) - float(row["last_seen"]), 1)


def format_ceiling(rep: Mapping[str, Any]) -> str:
    """Plain-text table: one line per world and stratum (Top-1 %, episodes)."""
    lines = [f"paired-world ceiling over {', '.join(rep['scenes'])} (N1-N4, every split; reads private truth)",
             f"{'world':8s} {'stratum':10s} {'n':>6s} {'last_seen':>9s} {'clock_table':>11s} {'next_state':>10s} "
             f"{'yesterday':>9s}"]
    for v, strata in rep["worlds"].items():
        for s, row in strata.items():
            cells = [f"{row.get(k):>{w}}" if row.get(k) is not None else f"{'-':>{w}}"
                     for k, w in (("last_seen", 9), ("clock_table", 11), ("next_state", 10), ("yesterday", 9))]
            lines.append(f"{v:8s} {s:10s} {row['n']:>6d} " + " ".join(cells))
    g = rep["gain"]
    lines.append("gain of the clock table over Last Seen (points): "
                 + ", ".join(f"{v} {g[v]:+.1f}" if g[v] is not None else f"{v} -" for v in VARIANTS))
    gap = rep.get("sequence_gap")
    lines.append("sequence gap (next_state on changed episodes, routine - random): "
                 + (f"{gap:+.1f} points" if gap is not None else "-"))
    yg = rep.get("yesterday_gap")
    lines.append("day-to-day gap (yesterday on changed episodes, routine - random): "
                 + (f"{yg:+.1f} points" if yg is not None else "-"))
    held = rep.get("held_out")
    if held:
        days = rep["params"]
        lines.append(f"held out: where did it go? fitted on days {days['train_days'][0]}-{days['train_days'][1]}, "
                     f"scored on days {days['test_days'][0]}-{days['test_days'][1]}, grid times when the object "
                     "is not where it was last seen (Top-1 %)")
        lines.append(f"{'world':8s} {'stratum':10s} {'n':>6s} {'with_time':>9s} {'without_time':>12s}")
        for v, strata in held.items():
            for s, row in strata.items():
                cells = [f"{row.get(k):>{w}}" if row.get(k) is not None else f"{'-':>{w}}"
                         for k, w in (("with_time", 9), ("without_time", 12))]
                lines.append(f"{v:8s} {s:10s} {row['n']:>6d} " + " ".join(cells))
        hg = rep.get("held_out_gap")
        lines.append("held-out gap (with_time, routine - random): " + (f"{hg:+.1f} points" if hg is not None else "-"))
    return "\n".join(lines)
