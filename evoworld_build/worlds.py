"""Chronological joint generation of a household's 90 days and its paired worlds.

One pass per household, in time order, no daily reset:

1. **Residents** (:func:`simulate_residents`): per resident-day an explicit-duration,
   time-inhomogeneous activity schedule - sleep/wake anchors, meals (prep, eat, wash) around
   the resident's habitual times with joint meals across residents, work or outings,
   hygiene, toileting, medication, chores, free time from a router that mixes the measured
   successor statistics P(next | previous) (ARAS) with the hour-dependent weights and
   favours each activity near the resident's habitual hour for it, night toilet trips - then
   region stays with micro-excursions. Shared by all three worlds.
2. **Routine world objects** (:func:`simulate_objects`): routine objects follow activity
   chains with chain-specific locations and waits (dishes wait in the sink for washing up);
   personal objects alternate placed / carried by their owner with drops and delayed
   returns; irregular objects move at a constant rate to affordance-legal receptacles with
   an independent actor; stable objects move rarely and return; tidying returns misplaced
   objects; exceptions skip or divert chain steps. Every move names cause and actor and is
   resolved to a free, non-conflicting slot (an infeasible destination is redrawn from the
   same distribution; the count of redraws and of cancelled moves is reported).
3. **Random world** (:func:`randomize`): each object's events grouped into episodes (gap <=
   1 h, same day, carried spells unbroken) and moved as blocks to uniform times; the
   object's relocation destinations permuted over the horizon and repaired (no move onto the
   current receptacle, within-region count kept by a constrained swap chain); causes detached.
   Each object's destination multiset is kept exactly: a full destination waits and the
   object's remaining destinations are reordered (never substituted); the last destination is
   the routine world's last one, in an end slot fixed in advance, so the end state fits; moves
   still waiting at the end are repaired (swapped with an earlier destination of the same
   object that was free then) or the stuck objects re-drawn; what cannot be placed at all is
   counted and reported, never an exception.
4. **Static world**: the same initial placements, no object events.

Randomness: ``rng(root_seed, scene, variant, day, stage, ...)`` only (variant ``shared`` for
what all worlds share).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import params as manifest_params
from .errors import ConfigError, describe
from .household import (
    MEALS,
    HouseholdPriors,
    HouseholdProfile,
    PlacementSpace,
    behaviour,
    meal_habit_split,
)
from .seeding import rng as seeded_rng

DAY = 86400.0
HOUR = 3600.0
OUTSIDE = -1  # region index of "outside the home"
CARRIED = -1  # receptacle index of the carried state
VARIANTS = ("static", "routine", "random")
CAUSES = ("activity", "resident_transition", "object_lifecycle", "tidying", "exception", "random_control")
SHIFT_KINDS = ("none", "phase", "return_delay", "destination", "combined")

#: Prior parameters each generation rule reads (written to ``prior_refs`` of its events).
RULE_PRIORS: dict[str, tuple[str, ...]] = {
    "routine_chain": ("hold.duration", "exception.step_prob"),
    "routine_exception": ("exception.step_prob",),
    "personal_pickup": ("personal.use_scale", "personal.fetch_factor"),
    "personal_putdown": ("personal.primary_prob", "personal.carry_duration"),
    "personal_return": ("personal.return_delay", "personal.return_prob"),
    "personal_local": ("personal.local_move_rate",),
    "irregular": ("irregular.rate_per_day", "putback.same_prob"),
    "stable_move": ("stable.rate_per_day",),
    "stable_return": ("stable.return_half_life_days",),
    "tidy": ("tidy.evening_prob", "tidy.housekeeping_rate", "orderliness.beta"),
    "random_control": (),
}
RULES = tuple(RULE_PRIORS)


def definitions() -> dict[str, Any]:
    """Counting rules, targets and tolerances (``manifests/household/definitions.json``)."""
    return manifest_params.values("household/definitions")


@dataclass(frozen=True)
class ShiftSpec:
    """Behaviour-shift variant for evaluation days (paper's robustness diagnostic)."""

    kind: str = "none"
    from_day: int = 85
    phase_h: float = 2.0
    return_factor: float = 4.0

    def __post_init__(self) -> None:
        if self.kind not in SHIFT_KINDS:
            msg = describe("unknown behaviour shift", field="kind", expected=" | ".join(SHIFT_KINDS), found=self.kind)
            raise ConfigError(msg)

    @property
    def phase(self) -> bool:
        return self.kind in ("phase", "combined")

    @property
    def delay(self) -> bool:
        return self.kind in ("return_delay", "combined")

    @property
    def destination(self) -> bool:
        return self.kind in ("destination", "combined")

    @classmethod
    def from_definitions(cls, kind: str) -> ShiftSpec:
        d = definitions()
        return cls(kind, int(d["shift_from_day"]), float(d["shift_phase_h"]), float(d["shift_return_factor"]))


# ----------------------------------------------------------------------------------------
# Residents
# ----------------------------------------------------------------------------------------


@dataclass
class Activities:
    """All activity instances of a household, sorted by (start, resident).

    Columns (length A): ``resident`` int, ``activity`` str, ``start``/``end`` float s since
    the world start, ``region`` int (region index, -1 outside), ``meal`` str ('' if none),
    ``kind`` ('activity' or an exception label).
    """

    resident: np.ndarray
    activity: np.ndarray
    start: np.ndarray
    end: np.ndarray
    region: np.ndarray
    meal: np.ndarray
    kind: np.ndarray

    def __len__(self) -> int:
        return len(self.start)


@dataclass
class Stays:
    """Region stays per resident (length S): ``resident, start, end, region, activity, kind``.

    ``kind``: activity | excursion. Sorted by (resident, start); stays of one resident tile
    the horizon.
    """

    resident: np.ndarray
    start: np.ndarray
    end: np.ndarray
    region: np.ndarray
    activity: np.ndarray
    kind: np.ndarray

    def of(self, r: int) -> slice:
        idx = np.flatnonzero(self.resident == r)
        return slice(int(idx[0]), int(idx[-1]) + 1) if len(idx) else slice(0, 0)


def _lognormal(g: np.random.Generator, median_sigma: tuple[float, float] | list[float]) -> float:
    median, sigma = median_sigma
    return float(median * math.exp(sigma * g.standard_normal()))


class _DayPlan:
    """Non-overlapping blocks of one resident's awake day, inserted by priority."""

    def __init__(self, t0: float, t1: float):
        self.t0, self.t1 = t0, t1
        self.blocks: list[tuple[float, float, str, str]] = []  # (start, end, activity, meal)

    def insert(self, start: float, dur: float, act: str, meal: str = "", max_delay: float = 3600.0) -> float | None:
        """Place a block at the first free time >= start (within ``max_delay``); return its start."""
        start = max(start, self.t0)
        t = start
        for b0, b1, _, _ in self.blocks:
            if b1 <= t:
                continue
            if b0 >= t + dur:
                break
            t = b1
        if t - start > max_delay or t + dur > self.t1:
            return None
        self.blocks.append((t, t + dur, act, meal))
        self.blocks.sort()
        return t

    def gaps(self, min_len: float = 60.0) -> list[tuple[float, float]]:
        out, t = [], self.t0
        for b0, b1, _, _ in self.blocks:
            if b0 - t >= min_len:
                out.append((t, b0))
            t = max(t, b1)
        if self.t1 - t >= min_len:
            out.append((t, self.t1))
        return out


def _room_region(space: PlacementSpace, res: Any, act: str, rooms: Mapping[str, list[str]],
                 g: np.random.Generator) -> int:
    for t in rooms.get(act, ["living_room"]):
        if t == "outside":
            return OUTSIDE
        if t == "@bedroom":
            return res.bedroom
        if t == "@pref":
            return res.pref_region
        if t == "@any":
            return int(g.integers(len(space.regions)))
        idx = space.regions_of_type(t)
        if idx:
            return idx[0] if len(idx) == 1 else int(idx[int(g.integers(len(idx)))])
    return res.pref_region


def simulate_residents(profile: HouseholdProfile, space: PlacementSpace, priors: HouseholdPriors, *,
                       root_seed: int, days: int, shift: ShiftSpec | None = None) -> tuple[Activities, Stays, list]:
    """Activities and region stays of every resident over ``days`` days.

    Returns ``(activities, stays, exceptions)``; exceptions are ``(day, resident, label)``.
    """
    beh = behaviour()
    rooms = beh["activity_rooms"]
    worker_days = set(beh["worker_days"])
    shift = shift or ShiftSpec()
    scene = profile.scene_id
    n_res = len(profile.residents)
    rows: list[tuple[int, str, float, float, int, str, str]] = []
    exceptions: list[tuple[int, int, str]] = []
    wake_mu, wake_sd = priors["sleep.wake_hour"]
    bed_mu, bed_sd = priors["sleep.bed_hour"]
    meal_day_sd = {m: meal_habit_split(priors, m)[1] for m in MEALS}
    band_sd = float(priors["persona.free_time_band_sd_h"])
    band_floor = float(priors["persona.free_time_floor"])
    leis_w = priors["leisure.weights"]
    leis_d = priors["leisure.duration"]
    tv_boost = float(priors["leisure.evening_tv_boost"])
    away_prof = np.asarray(priors["away.hour_profile"], dtype=float)
    leis_names = sorted(leis_w)
    leis_base = np.array([leis_w[a] for a in leis_names], dtype=float)
    tv_i = leis_names.index("watching_tv") if "watching_tv" in leis_names else -1
    habit_h = {res.index: np.array([dict(res.free_time_hours).get(a, np.nan) for a in leis_names])
               for res in profile.residents}
    meal_h = {res.index: dict(res.meal_hours) for res in profile.residents}
    successor = priors["activity.successor"]
    succ_w = float(priors["activity.successor_weight"])
    prev_bed = [0.0] * n_res
    joint_eat: dict[tuple[int, str], float] = {}
    for day in range(days):
        base = day * DAY
        hh = seeded_rng(root_seed, scene, "shared", day, "household-day")
        guest_day = bool(hh.random() < priors["exception.guest_day_prob"])
        if guest_day:
            exceptions.append((day, -1, "guest_day"))
        phase = shift.phase_h * HOUR if (shift.phase and day >= shift.from_day) else 0.0
        for res in profile.residents:
            r = res.index
            g = seeded_rng(root_seed, scene, "shared", day, "activities", r)
            day_shift = 0.0
            if g.random() < priors["exception.shift_day_prob"]:
                day_shift = float(g.normal(0.0, priors["exception.shift_hours"])) * HOUR
                exceptions.append((day, r, "shifted_day"))
            off = res.chronotype_h * HOUR + day_shift + phase
            wake = base + float(g.normal(wake_mu, wake_sd)) * HOUR + off
            bed = base + float(g.normal(bed_mu, bed_sd)) * HOUR + off
            wake = max(wake, prev_bed[r] + 4 * HOUR)
            bed = max(bed, wake + 12 * HOUR)
            # night: sleep from last bedtime to wake, with bed-to-toilet trips
            night_start = prev_bed[r]
            n_trips = int(g.poisson(priors["sleep.night_toilet_rate"])) if day > 0 else 0
            trips = np.sort(g.uniform(night_start + 1800, wake - 1800, n_trips)) if wake - night_start > 7200 else []
            t = night_start
            for tt in trips:
                d = min(_lognormal(g, priors["sleep.night_toilet_duration"]), 900.0)
                if tt <= t + 60:
                    continue
                rows.append((r, "sleeping", t, tt, res.bedroom, "", "activity"))
                rows.append((r, "bed_to_toilet", tt, tt + d, _room_region(space, res, "bed_to_toilet", rooms, g), "", "activity"))
                t = tt + d
            rows.append((r, "sleeping", t, wake, res.bedroom, "", "activity"))
            plan = _DayPlan(wake, bed)
            away_day = bool(g.random() < priors["exception.away_day_prob"])
            hyg = _lognormal(g, priors["hygiene.duration"])
            plan.insert(wake, hyg, "personal_hygiene", max_delay=0)
            if g.random() < priors["bathing.prob_per_day"]:
                plan.insert(wake + hyg, _lognormal(g, priors["bathing.duration"]), "bathing", max_delay=1800)
            plan.insert(wake + hyg, _lognormal(g, leis_d["dressing"]), "dressing", max_delay=3600)
            plan.insert(bed - hyg, hyg, "personal_hygiene", max_delay=0)
            # away: a whole-day exception, work, or outings
            if away_day:
                exceptions.append((day, r, "away_day"))
                s = wake + 2 * HOUR
                _away(plan, s, max(bed - 2 * HOUR - s, 3600.0), g)
            elif res.worker and (day % 7) in worker_days:
                ws_mu, ws_sd = priors["work.start_hour"]
                s = base + float(g.normal(ws_mu, ws_sd)) * HOUR + off
                _away(plan, max(s, wake + 1800), _lognormal(g, priors["work.duration"]), g)
            n_out = int(g.poisson(priors["away.rate_per_day"] * (0.4 if res.worker else 1.0)))
            for _ in range(n_out):
                h = int(g.choice(24, p=away_prof / away_prof.sum()))
                s = base + (h + g.random()) * HOUR + off
                _away(plan, s, _lognormal(g, priors["away.duration"]), g, max_delay=2 * HOUR)
            # meals: onset anchors, joint with the first resident at home with joint_prob
            for m in MEALS:
                if g.random() < priors["meal.skip_prob"]:
                    exceptions.append((day, r, f"skipped_{m}"))
                    continue
                onset = base + float(g.normal(meal_h[r][m], meal_day_sd[m])) * HOUR + off
                eat_d = _lognormal(g, priors["meal.eat_duration"])
                key = (day, m)
                if r > 0 and key in joint_eat and g.random() < priors["meal.joint_prob"]:
                    t_eat = plan.insert(joint_eat[key], eat_d, "eating", m, max_delay=900)
                    if t_eat is not None:
                        continue
                prep = _lognormal(g, priors["meal.prep_duration"])
                t_prep = plan.insert(onset, prep, "meal_preparation", m, max_delay=5400)
                if t_prep is None:
                    continue
                t_eat = plan.insert(t_prep + prep, eat_d, "eating", m, max_delay=600)
                if t_eat is None:
                    continue
                joint_eat.setdefault(key, t_eat)
                if m == "breakfast" and res.takes_medication:
                    plan.insert(t_eat + eat_d, _lognormal(g, leis_d["medication"]), "medication", max_delay=1800)
                if g.random() < priors["meal.wash_prob"]:
                    plan.insert(t_eat + eat_d, _lognormal(g, priors["meal.wash_duration"]), "washing_dishes", m,
                                max_delay=3600)
            if res.takes_medication:
                plan.insert(bed - hyg - 900, _lognormal(g, leis_d["medication"]), "medication", max_delay=600)
            for act, rate in (("cleaning", priors["cleaning.activity_rate"]), ("laundry", priors["laundry.activity_rate"])):
                for _ in range(int(g.poisson(rate))):
                    plan.insert(float(g.uniform(wake + HOUR, bed - 2 * HOUR)), _lognormal(g, leis_d[act]), act,
                                max_delay=3 * HOUR)
            if guest_day:
                plan.insert(base + float(g.uniform(16, 20)) * HOUR, _lognormal(g, leis_d["socializing"]) * 2,
                            "socializing", max_delay=2 * HOUR)
            n_toilet = int(g.poisson(priors["toilet.rate_per_day"]))
            for tt in np.sort(g.uniform(wake, bed, n_toilet)):
                plan.insert(float(tt), _lognormal(g, priors["toilet.duration"]), "toileting", max_delay=1800)
            # free time fills the gaps: a router over free-time activities, P(a | previous, hour)
            # = measured successor preference (ARAS bigram) mixed with the hourly propensity
            ends = {round(b1, 6): act for _, b1, act, _ in plan.blocks}
            for a, b in plan.gaps(60.0):
                t = a
                prev = ends.get(round(a, 6), "sleeping" if a == wake else "")
                while b - t >= 60.0:
                    hour = ((t - base) / HOUR) % 24
                    w = leis_base.copy()
                    if tv_i >= 0 and hour >= 18:
                        w[tv_i] *= tv_boost
                    band = habit_band(hour - off / HOUR, habit_h[r], band_sd, band_floor)
                    if not res.worker and 9 <= hour < 17:
                        w = np.append(w, leis_w.get("using_computer", 0.2))
                        band = np.append(band, 1.0)
                        names = [*leis_names, "working"]
                    else:
                        names = leis_names
                    # the persona's habit multiplies the router (measured successor order mixed
                    # with the hourly propensity): the research note's product of the two
                    p = _route(w, names, successor.get(prev), succ_w) * band
                    p = p / p.sum()
                    act = names[int(g.choice(len(names), p=p))]
                    d = min(_lognormal(g, leis_d[act]), b - t)
                    if b - (t + d) < 300.0:
                        d = b - t
                    plan.blocks.append((t, t + d, act, ""))
                    t += d
                    prev = act
            plan.blocks.sort()
            for b0, b1, act, meal in plan.blocks:
                reg = _room_region(space, res, act, rooms, g)
                rows.append((r, act, b0, b1, reg, meal, "activity"))
            prev_bed[r] = bed
    # last night runs to the horizon
    for res in profile.residents:
        rows.append((res.index, "sleeping", prev_bed[res.index], days * DAY, res.bedroom, "", "activity"))
    rows = [row for row in rows if row[3] > row[2]]
    rows.sort(key=lambda x: (x[2], x[0], x[1]))
    acts = Activities(
        resident=np.array([x[0] for x in rows], dtype=np.int64),
        activity=np.array([x[1] for x in rows], dtype=object),
        start=np.array([x[2] for x in rows], dtype=np.float64),
        end=np.array([min(x[3], days * DAY) for x in rows], dtype=np.float64),
        region=np.array([x[4] for x in rows], dtype=np.int64),
        meal=np.array([x[5] for x in rows], dtype=object),
        kind=np.array([x[6] for x in rows], dtype=object))
    stays = _stays(acts, profile, space, priors, root_seed=root_seed, days=days)
    return acts, stays, exceptions


def habit_band(hour: float, habits: np.ndarray, sd_h: float, floor: float) -> np.ndarray:
    """Router factor of each free-time activity at ``hour``: ``floor`` plus the rest of
    a circular Gaussian (sd ``sd_h``) around the resident's habitual hour; 1 where the
    activity has no habit (NaN)."""
    d = np.abs((hour - habits + 12.0) % 24.0 - 12.0)
    f = floor + (1.0 - floor) * np.exp(-0.5 * (d / sd_h) ** 2)
    return np.where(np.isnan(habits), 1.0, f)


def _route(propensity: np.ndarray, names: list[str], successor: Mapping[str, float] | None,
           weight: float) -> np.ndarray:
    """(len(names),) probabilities of the next free-time activity.

    ``propensity`` are the hour's weights of ``names``; ``successor`` the measured
    P(next | previous activity) (None or empty: no measurement for the previous activity).
    Both are restricted to ``names`` and renormalised, then mixed with ``weight`` on the
    successor: the measured order shapes the sequence while the hourly profile keeps every
    activity reachable.
    """
    pi = propensity / propensity.sum()
    if not successor:
        return pi
    s = np.array([float(successor.get(n, 0.0)) for n in names])
    if s.sum() <= 0:
        return pi
    p = weight * s / s.sum() + (1.0 - weight) * pi
    return p / p.sum()


def _away(plan: _DayPlan, start: float, dur: float, g: np.random.Generator, max_delay: float = 1800.0) -> None:
    """leaving_home (entrance) -> away (outside) -> entering_home (entrance), as one unit."""
    leave = float(60 + 60 * g.random())
    enter = float(60 + 60 * g.random())
    total = leave + dur + enter
    t = plan.insert(start, total, "__away__", max_delay=max_delay)
    if t is None:
        return
    plan.blocks.remove((t, t + total, "__away__", ""))
    plan.blocks.extend([(t, t + leave, "leaving_home", ""), (t + leave, t + leave + dur, "away", ""),
                        (t + leave + dur, t + total, "entering_home", "")])
    plan.blocks.sort()


#: Activities during which an owner does not handle personal objects in place.
_NO_LOCAL = frozenset({"sleeping", "bed_to_toilet", "away", "leaving_home", "entering_home", "toileting", "bathing"})

_EXCURSION_ACTS = frozenset({"watching_tv", "reading", "using_computer", "relaxing", "working", "phone_call",
                             "socializing", "exercise", "cleaning", "laundry"})


def _stays(acts: Activities, profile: HouseholdProfile, space: PlacementSpace, priors: HouseholdPriors, *,
           root_seed: int, days: int) -> Stays:
    """Region stays from activities plus micro-excursions during awake at-home free time."""
    beh = behaviour()
    targets = beh["excursion_targets"]
    t_regions = [(space.regions_of_type(t), w) for t, w in sorted(targets.items())]
    t_regions = [(idx, w) for idx, w in t_regions if idx]
    rate = float(priors["excursion.rate_per_hour"])
    rows: list[tuple[int, float, float, int, str, str]] = []
    for res in profile.residents:
        r = res.index
        sel = np.flatnonzero(acts.resident == r)
        for day in range(days):
            g = seeded_rng(root_seed, profile.scene_id, "shared", day, "excursions", r)
            lo, hi = day * DAY, (day + 1) * DAY
            for i in sel[(acts.start[sel] >= lo) & (acts.start[sel] < hi)]:
                a0, a1, reg, act = float(acts.start[i]), float(acts.end[i]), int(acts.region[i]), acts.activity[i]
                if act not in _EXCURSION_ACTS or reg == OUTSIDE:
                    rows.append((r, a0, a1, reg, act, "activity"))
                    continue
                n = int(g.poisson(rate * (a1 - a0) / HOUR))
                times = np.sort(g.uniform(a0, a1, n))
                t = a0
                for te in times:
                    d = _lognormal(g, priors["excursion.duration"])
                    if te < t or te + d > a1:
                        continue
                    cand = [(idx, w) for idx, w in t_regions if any(x != reg for x in idx)]
                    if not cand:
                        continue
                    p = np.array([w for _, w in cand], dtype=float)
                    idx = cand[int(g.choice(len(cand), p=p / p.sum()))][0]
                    idx = [x for x in idx if x != reg]
                    dest = idx[int(g.integers(len(idx)))]
                    rows.append((r, t, te, reg, act, "activity"))
                    rows.append((r, te, te + d, dest, act, "excursion"))
                    t = te + d
                rows.append((r, t, a1, reg, act, "activity"))
    rows = [x for x in rows if x[2] > x[1]]
    rows.sort(key=lambda x: (x[0], x[1]))
    return Stays(resident=np.array([x[0] for x in rows], dtype=np.int64),
                 start=np.array([x[1] for x in rows], dtype=np.float64),
                 end=np.array([x[2] for x in rows], dtype=np.float64),
                 region=np.array([x[3] for x in rows], dtype=np.int64),
                 activity=np.array([x[4] for x in rows], dtype=object),
                 kind=np.array([x[5] for x in rows], dtype=object))


def region_transitions(stays: Stays, min_stay_s: float) -> np.ndarray:
    """(n_residents,) region transitions per resident under the minimum-stay rule.

    Stays shorter than ``min_stay_s`` are removed, equal neighbours merge, and each change
    of region label (outside counts as a region) is one transition.
    """
    n = int(stays.resident.max()) + 1 if len(stays.resident) else 0
    out = np.zeros(n, dtype=np.int64)
    keep = (stays.end - stays.start) >= min_stay_s
    for r in range(n):
        reg = stays.region[(stays.resident == r) & keep]
        out[r] = int(np.count_nonzero(reg[1:] != reg[:-1]))
    return out


class _Locator:
    """Where a resident is at time t (region, activity, awake & at home) via searchsorted."""

    def __init__(self, stays: Stays, n_res: int):
        self.parts = []
        for r in range(n_res):
            m = stays.resident == r
            self.parts.append((stays.start[m], stays.end[m], stays.region[m], stays.activity[m]))

    def at(self, r: int, t: float) -> tuple[int, str]:
        s, _, reg, act = self.parts[r]
        i = int(np.searchsorted(s, t, side="right")) - 1
        i = min(max(i, 0), len(s) - 1)
        return int(reg[i]), str(act[i])

    def available(self, r: int, t: float) -> bool:
        reg, act = self.at(r, t)
        return reg != OUTSIDE and act not in ("sleeping", "bed_to_toilet", "away")


# ----------------------------------------------------------------------------------------
# Objects
# ----------------------------------------------------------------------------------------


@dataclass
class EventLog:
    """Object state changes of one world, chronological (length E).

    ``to_rec`` is -1 for the carried state; ``slot`` -1 while carried; ``actor`` -1 for
    none; ``rule`` index into :data:`RULES`; ``cause`` index into :data:`CAUSES`.
    """

    t: np.ndarray
    obj: np.ndarray
    to_rec: np.ndarray
    slot: np.ndarray
    cause: np.ndarray
    actor: np.ndarray
    activity: np.ndarray
    rule: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def empty(cls) -> EventLog:
        z = np.zeros(0, dtype=np.int64)
        return cls(np.zeros(0), z, z, z, z, z, np.zeros(0, dtype=object), z)

    @classmethod
    def from_rows(cls, rows: list[tuple], presorted: bool = False) -> EventLog:
        """Rows ``(t, obj, to_rec, slot, cause, actor, activity, rule)``; with ``presorted`` the
        emission order (non-decreasing t) is kept, so simultaneous events keep their causal order."""
        if not rows:
            return cls.empty()
        if not presorted:
            rows.sort(key=lambda x: (x[0], x[1]))
        cols = list(zip(*rows, strict=True))
        return cls(np.array(cols[0], dtype=np.float64), np.array(cols[1], dtype=np.int64),
                   np.array(cols[2], dtype=np.int64), np.array(cols[3], dtype=np.int64),
                   np.array(cols[4], dtype=np.int64), np.array(cols[5], dtype=np.int64),
                   np.array(cols[6], dtype=object), np.array(cols[7], dtype=np.int64))


@dataclass
class World:
    variant: str
    events: EventLog
    stats: dict[str, int] = field(default_factory=dict)


@dataclass
class PairedWorlds:
    """Everything one household generation produced (all three worlds share the profile)."""

    profile: HouseholdProfile
    space: PlacementSpace
    priors: HouseholdPriors
    days: int
    activities: Activities
    stays: Stays
    exceptions: list
    worlds: dict[str, World]
    root_seed: int
    shift: ShiftSpec = field(default_factory=ShiftSpec)


class _Occupancy:
    """Slot occupancy with conflict sets: a slot is free iff it and its conflicts are empty.

    Plain Python lists: the checks are tiny and run tens of thousands of times, where numpy
    call overhead would dominate.
    """

    def __init__(self, space: PlacementSpace):
        self.space = space
        self.occ = [-1] * len(space.slots)
        self.conf = [c.tolist() for c in space.conflicts]
        self.rec_slots = {k: v.tolist() for k, v in space.rec_slots.items()}

    def free_slot(self, rec: int, size: int) -> int:
        slots = self.rec_slots.get((rec, size))
        if slots is None:
            return -1
        occ = self.occ
        for s in slots:
            if occ[s] < 0 and all(occ[c] < 0 for c in self.conf[s]):
                return s
        return -1

    def free_slot_avoiding(self, rec: int, size: int, reserved: set[int]) -> int:
        """Like :meth:`free_slot`, preferring slots outside ``reserved`` (others' end slots)."""
        slots = self.rec_slots.get((rec, size))
        if slots is None:
            return -1
        occ = self.occ
        fallback = -1
        for s in slots:
            if occ[s] < 0 and all(occ[c] < 0 for c in self.conf[s]):
                if s not in reserved:
                    return s
                if fallback < 0:
                    fallback = s
        return fallback

    def slot_free(self, s: int) -> bool:
        occ = self.occ
        return occ[s] < 0 and all(occ[c] < 0 for c in self.conf[s])

    def take(self, s: int, o: int) -> None:
        self.occ[s] = o

    def release(self, s: int) -> None:
        if s >= 0:
            self.occ[s] = -1


class _Sim:
    """The routine world's object process (see :func:`simulate_objects`)."""

    def __init__(self, profile: HouseholdProfile, space: PlacementSpace, priors: HouseholdPriors,
                 acts: Activities, stays: Stays, root_seed: int, days: int, shift: ShiftSpec):
        self.p, self.space, self.pr, self.acts, self.days = profile, space, priors, acts, days
        self.shift = shift
        self.scene = profile.scene_id
        self.o = profile.orderliness
        n = len(profile.objects)
        self.n_res = len(profile.residents)
        self.loc = _Locator(stays, self.n_res)
        self.occ = _Occupancy(space)
        self.rec = np.array([ob.home_rec for ob in profile.objects], dtype=np.int64)
        self.slot = np.array([ob.home_slot for ob in profile.objects], dtype=np.int64)
        for ob in profile.objects:
            self.occ.take(ob.home_slot, ob.index)
        self.last_placed = self.rec.copy()  # receptacle before a carried spell
        self.carrier = np.full(n, -1, dtype=np.int64)
        self.carry_until = np.full(n, -1, dtype=np.int64)  # activity instance whose end puts it down
        self.chain = [None] * n  # (role, step index, actor, instance, deadline)
        self.gen = [seeded_rng(root_seed, self.scene, "routine", d, "objects") for d in range(days + 1)]
        self.rows: list[tuple] = []
        self.stats = {"redraws": 0, "overflow": 0, "cancelled_moves": 0, "irregular_no_actor": 0, "exceptions": 0}
        self.heap: list[tuple] = []
        self.seq = 0
        self.now = 0.0
        self.mu_hold, self.sd_hold = priors.lognormal("hold.duration")
        self.step_exc = float(priors["exception.step_prob"])
        pa, pb = priors["personal.primary_prob"]
        self.p_primary = min(1.0, pa + pb * self.o)
        ra, rb = priors["personal.return_prob"]
        self.p_return = min(1.0, ra + rb * self.o)
        self.ret_mu, self.ret_sd = priors.lognormal("personal.return_delay")
        self.fetch = float(priors["personal.fetch_factor"])
        self.use_mu, self.use_sd = priors.lognormal("personal.carry_duration")
        self.local_rate = float(priors["personal.local_move_rate"])
        self.owned: dict[int, list[int]] = {}
        for ob in profile.objects:
            if ob.regime == "personal" and ob.owner is not None:
                self.owned.setdefault(ob.owner, []).append(ob.index)
        self.tidy_factor = float(behaviour()["personal_tidy_factor"])
        # role index by trigger activity, personal objects by (owner, activity)
        self.by_trigger: dict[str, list[tuple[int, int]]] = {}
        self.personal: dict[tuple[int, str], list[tuple[int, float]]] = {}
        for ob in profile.objects:
            for k, role in enumerate(ob.roles):
                self.by_trigger.setdefault(role.trigger, []).append((ob.index, k))
            if ob.regime == "personal" and ob.owner is not None:
                for a, pu in ob.triggers:
                    self.personal.setdefault((ob.owner, a), []).append((ob.index, pu))
        self.waiting: dict[str, list[int]] = {}  # activity -> objects waiting for next_start/next_end
        self.shifted_roles: dict[int, tuple] = {}
        if shift.destination:
            gs = seeded_rng(root_seed, self.scene, "routine", shift.from_day, "shift-destination")
            for ob in profile.objects:
                if ob.roles:
                    self.shifted_roles[ob.index] = tuple(_shift_role(ro, ob, gs) for ro in ob.roles)

    # --- helpers ---------------------------------------------------------------------
    def g(self, t: float) -> np.random.Generator:
        return self.gen[min(int(t // DAY), self.days)]

    def hold(self, g: np.random.Generator) -> float:
        return float(min(math.exp(self.mu_hold + self.sd_hold * g.standard_normal()), 120.0))

    def push(self, t: float, kind: str, payload: tuple) -> None:
        self.seq += 1
        heapq.heappush(self.heap, (t, 1, self.seq, kind, payload))

    def role(self, o: int, k: int, t: float):
        if self.shifted_roles and t >= self.shift.from_day * DAY and o in self.shifted_roles:
            return self.shifted_roles[o][k]
        return self.p.objects[o].roles[k]

    def emit(self, t: float, o: int, to_rec: int, slot: int, cause: str, actor: int, act: str, rule: str) -> None:
        # The occupancy changes when the event is processed, so the event is stamped with the
        # processing time (never a later one): the time-ordered event list then replays to
        # exactly the occupancy the simulation saw. Hand-hold times act through the queue
        # (carried spells), not as offsets here.
        del t
        self.rows.append((self.now, o, to_rec, slot, CAUSES.index(cause), actor, act, RULES.index(rule)))

    def move(self, t: float, o: int, rec: int, cause: str, actor: int, act: str, rule: str,
             alternatives: list[tuple[int, float]] | None = None) -> bool:
        """Move object o to receptacle rec (a free slot), redrawing from ``alternatives``."""
        ob = self.p.objects[o]
        if self.carrier[o] < 0 and rec == self.rec[o]:
            return False
        s = self.occ.free_slot(int(rec), ob.size)
        if s < 0 and alternatives:
            g = self.g(t)
            cand = [(r, w) for r, w in alternatives if r != rec and r != self.rec[o]]
            for _ in range(4):
                if not cand:
                    break
                self.stats["redraws"] += 1
                w = np.array([c[1] for c in cand], dtype=float)
                j = int(g.choice(len(cand), p=w / w.sum()))
                rec = cand[j][0]
                s = self.occ.free_slot(rec, ob.size)
                if s >= 0:
                    break
                cand.pop(j)
        if s < 0:
            # overflow: the intended places are full, so the object goes next to them (a legal
            # receptacle in the same region), else to any legal receptacle; counted as redraws
            want_region = int(self.space.rec_region[rec])
            legal = sorted(ob.legal, key=lambda r: (int(self.space.rec_region[r]) != want_region, r))
            for r in legal:
                if r == self.rec[o]:
                    continue
                s = self.occ.free_slot(r, ob.size)
                if s >= 0:
                    self.stats["overflow"] += 1
                    rec = r
                    break
        if s < 0:
            self.stats["cancelled_moves"] += 1
            return False
        self.occ.release(int(self.slot[o]))
        self.occ.take(s, o)
        self.rec[o], self.slot[o] = rec, s
        self.last_placed[o] = rec
        self.carrier[o] = -1
        self.emit(t, o, rec, s, cause, actor, act, rule)
        return True

    def pickup(self, t: float, o: int, actor: int, act: str, cause: str, until: int) -> None:
        self.occ.release(int(self.slot[o]))
        self.last_placed[o] = self.rec[o]
        self.rec[o], self.slot[o] = CARRIED, -1
        self.carrier[o] = actor
        self.carry_until[o] = until
        self.emit(t, o, CARRIED, -1, cause, actor, act, "personal_pickup")

    def at_home(self, o: int) -> bool:
        return self.carrier[o] < 0 and self.rec[o] == self.p.objects[o].home_rec and self.chain[o] is None

    # --- chain steps -------------------------------------------------------------------
    def step_target(self, o: int, step, t: float, g: np.random.Generator) -> tuple[int, list]:
        ob = self.p.objects[o]
        if not step.targets:
            return ob.home_rec, []
        w = np.asarray(step.weights)
        j = int(g.choice(len(w), p=w / w.sum())) if len(w) > 1 else 0
        alts = [(r, wt) for r, wt in zip(step.targets, step.weights, strict=True)]
        return step.targets[j], alts

    def do_step(self, t: float, o: int, actor: int, act: str) -> None:
        """Execute the current step of o's chain, then arm the next one."""
        role_k, si, chain_actor, inst, _ = self.chain[o]
        role = self.role(o, role_k, t)
        step = role.steps[si]
        g = self.g(t)
        th = t + self.hold(g)
        if g.random() < self.step_exc:
            self.stats["exceptions"] += 1
            if g.random() < 0.5:  # skip: the object stays, the chain ends (tidying fetches it)
                self.chain[o] = None
                return
            ob = self.p.objects[o]
            j = int(g.choice(len(ob.legal), p=np.asarray(ob.legal_weights) / sum(ob.legal_weights)))
            self.move(th, o, ob.legal[j], "exception", actor, act, "routine_exception")
            self.chain[o] = None
            return
        rec, alts = self.step_target(o, step, t, g)
        self.move(th, o, rec, "activity", actor, act, "routine_chain", alts)
        self.arm(o, role_k, si + 1, chain_actor, inst, t)

    def arm(self, o: int, role_k: int, si: int, actor: int, inst: int, t: float) -> None:
        role = self.role(o, role_k, t)
        if si >= len(role.steps):
            self.chain[o] = None
            return
        step = role.steps[si]
        self.chain[o] = (role_k, si, actor, inst, t + step.max_wait_s)
        if step.at.startswith("next_"):
            self.waiting.setdefault(step.at, []).append(o)
        elif step.at == "end":
            self.push(float(self.acts.end[inst]), "step_end", (o, inst))
        # a 'start' step can only be a chain's first step (executed when the instance starts)

    def fire_waiting(self, key: str, t: float, r: int, act: str) -> None:
        objs = self.waiting.pop(key, None)
        if not objs:
            return
        keep, seen = [], set()
        for o in objs:
            if o in seen:
                continue
            seen.add(o)
            ch = self.chain[o]
            if ch is None:
                continue
            role = self.role(o, ch[0], t)
            if ch[1] >= len(role.steps) or role.steps[ch[1]].at != key:
                continue
            if t > ch[4]:  # waited too long: the chain ends where it is
                self.chain[o] = None
                continue
            if role.steps[ch[1]].scope == "actor" and ch[2] != r:
                keep.append(o)
                continue
            self.do_step(t, o, r, act)
        if keep:
            self.waiting.setdefault(key, []).extend(keep)

    # --- activity triggers -------------------------------------------------------------
    def on_start(self, i: int) -> None:
        a = self.acts
        t, r, act, meal = float(a.start[i]), int(a.resident[i]), str(a.activity[i]), str(a.meal[i])
        if t <= 0.0:  # the world opens in the middle of the first night: nothing starts then
            return
        g = self.g(t)
        self.fire_waiting("next_start:" + act, t, r, act)
        for o, k in self.by_trigger.get(act, ()):
            role = self.role(o, k, t)
            if role.meals and meal not in role.meals:
                continue
            # an object can be taken into a chain wherever it rests (a mug left on the counter
            # is used for breakfast), but not while carried or already in a chain
            if self.carrier[o] >= 0 or self.chain[o] is not None or g.random() >= role.use_prob:
                continue
            self.chain[o] = (k, 0, r, i, t + DAY)
            if role.steps[0].at == "start":
                self.do_step(t, o, r, act)
            else:
                self.arm(o, k, 0, r, i, t)
        if act == "leaving_home":
            cause = "resident_transition"
        else:
            cause = "object_lifecycle"
        if self.local_rate > 0 and act not in _NO_LOCAL:
            dur_h = (float(a.end[i]) - t) / HOUR
            for o in self.owned.get(r, ()):
                if self.carrier[o] >= 0 or int(self.space.rec_region[self.rec[o]]) != int(a.region[i]):
                    continue
                n = int(g.poisson(self.local_rate * dur_h))
                for tt in np.sort(g.uniform(t, float(a.end[i]), n)):
                    self.push(float(tt), "local", (o, r, int(a.region[i])))
        for o, pu in self.personal.get((r, act), ()):
            if self.carrier[o] >= 0:
                continue
            if act != "leaving_home" and int(self.space.rec_region[self.rec[o]]) != int(a.region[i]):
                pu *= self.fetch  # fetching it from another room is less likely than using it where it is
            if g.random() >= pu:
                continue
            self.chain[o] = None
            if act == "leaving_home":
                until = self._next_instance(i, r, "entering_home")
                self.pickup(t + self.hold(g), o, r, act, cause, until)
                if until >= 0:
                    self.push(float(a.start[until]) + 30.0, "putdown", (o, r, until))
            elif act == "sleeping":
                self.pickup(t, o, r, act, cause, i)
                self.push(t + 20.0 + self.hold(g), "putdown", (o, r, i))
            else:
                # used for a while, then set down (in the room the owner is in by then)
                self.pickup(t + self.hold(g), o, r, act, cause, i)
                use = math.exp(self.use_mu + self.use_sd * g.standard_normal())
                self.push(min(float(a.end[i]), t + use), "putdown", (o, r, i))

    def _next_instance(self, i: int, r: int, act: str) -> int:
        a = self.acts
        for j in range(i + 1, min(i + 400, len(a))):
            if a.resident[j] == r and a.activity[j] == act:
                return j
        return -1

    def on_end(self, i: int) -> None:
        a = self.acts
        t, r, act = float(a.end[i]), int(a.resident[i]), str(a.activity[i])
        self.fire_waiting("next_end:" + act, t, r, act)

    def step_end(self, t: float, o: int, inst: int) -> None:
        ch = self.chain[o]
        if ch is None or ch[3] != inst:
            return
        role = self.role(o, ch[0], t)
        if ch[1] < len(role.steps) and role.steps[ch[1]].at == "end":
            self.do_step(t, o, ch[2], str(self.acts.activity[inst]))

    def putdown(self, t: float, o: int, r: int, inst: int) -> None:
        if self.carrier[o] != r or self.carry_until[o] != inst:
            return
        ob = self.p.objects[o]
        g = self.g(t)
        reg, act = self.loc.at(r, t)
        cause = "resident_transition" if act == "entering_home" else "object_lifecycle"
        habit = list(zip(ob.habit, ob.habit_weights, strict=True))
        if g.random() < self.p_primary or reg == OUTSIDE:
            dest, alts = ob.habit[0], habit
        else:
            local = [(rr, w) for rr, w in zip(ob.legal, ob.legal_weights, strict=True)
                     if int(self.space.rec_region[rr]) == reg]
            boost = dict(habit)
            local = [(rr, w * (1.0 + 4.0 * boost.get(rr, 0.0))) for rr, w in local]
            pool = local or habit
            w = np.array([x[1] for x in pool], dtype=float)
            dest = pool[int(g.choice(len(pool), p=w / w.sum()))][0]
            alts = pool + habit
        ok = self.move(t + self.hold(g), o, dest, cause, r, act, "personal_putdown", alts)
        if not ok:  # nowhere free: put it back where it was taken from (or its primary spot)
            for back in (int(self.last_placed[o]), ob.habit[0], *ob.legal):
                s = self.occ.free_slot(back, ob.size)
                if s >= 0:
                    self.stats["cancelled_moves"] -= 1
                    self.occ.take(s, o)
                    self.rec[o], self.slot[o], self.carrier[o] = back, s, -1
                    self.emit(t + 1.0, o, back, s, cause, r, act, "personal_putdown")
                    break
            else:
                msg = describe("no free slot anywhere for a carried object", record=ob.object_id,
                               expected="a free legal slot", found="all legal receptacles full")
                raise ConfigError(msg)
        if self.rec[o] != ob.habit[0] and g.random() < self.p_return:
            delay = math.exp(self.ret_mu + self.ret_sd * g.standard_normal()) * HOUR
            if self.shift.delay and t >= self.shift.from_day * DAY:
                delay *= self.shift.return_factor
            self.push(t + delay, "return", (o, int(self.rec[o])))

    def personal_local(self, t: float, o: int, r: int, region: int) -> None:
        """The owner uses the object where it is and sets it down elsewhere in the same room."""
        ob = self.p.objects[o]
        if self.carrier[o] >= 0 or int(self.space.rec_region[self.rec[o]]) != region:
            return
        reg, act = self.loc.at(r, t)
        if reg != region:
            return
        boost = dict(zip(ob.habit, ob.habit_weights, strict=True))
        pool = [(rr, w * (1.0 + 4.0 * boost.get(rr, 0.0))) for rr, w in zip(ob.legal, ob.legal_weights, strict=True)
                if int(self.space.rec_region[rr]) == region and rr != self.rec[o]]
        if not pool:
            return
        g = self.g(t)
        w = np.array([x[1] for x in pool], dtype=float)
        dest = pool[int(g.choice(len(pool), p=w / w.sum()))][0]
        self.move(t + self.hold(g), o, dest, "object_lifecycle", r, act, "personal_local", pool)

    def personal_return(self, t: float, o: int, from_rec: int) -> None:
        ob = self.p.objects[o]
        if self.carrier[o] >= 0 or self.rec[o] != from_rec or from_rec == ob.habit[0]:
            return
        r = ob.owner if ob.owner is not None else 0
        if not self.loc.available(r, t):
            if t + HOUR < self.days * DAY:
                self.push(t + HOUR, "return", (o, from_rec))
            return
        _, act = self.loc.at(r, t)
        self.move(t, o, ob.habit[0], "object_lifecycle", r, act, "personal_return",
                  list(zip(ob.habit, ob.habit_weights, strict=True)))

    # --- regime processes independent of activities -------------------------------------
    def schedule_background(self) -> None:
        pr = self.pr
        irr = float(pr["irregular.rate_per_day"]) / max(1e-9, 1.0 - float(pr["putback.same_prob"]))
        p_same = float(pr["putback.same_prob"])
        st_rate = float(pr["stable.rate_per_day"])
        hk = float(pr["tidy.housekeeping_rate"])
        ta, tb = pr["tidy.evening_prob"]
        p_eve = min(1.0, ta + tb * self.o)
        for day in range(self.days):
            g = self.gen[day]
            base = day * DAY
            for ob in self.p.objects:
                if ob.regime == "irregular":
                    n = int(g.poisson(irr))
                    for t in np.sort(g.uniform(base + 6 * HOUR, base + DAY, n)):
                        if g.random() >= p_same:  # else an in-place handling: no relocation
                            self.push(float(t), "irregular", (ob.index,))
                elif ob.regime == "stable":
                    for t in np.sort(g.uniform(base + 6 * HOUR, base + DAY, int(g.poisson(st_rate)))):
                        self.push(float(t), "stable", (ob.index,))
            if g.random() < p_eve:
                self.push(base + float(g.uniform(20.5, 23.0)) * HOUR, "tidy", ("evening",))
            if g.random() < hk:
                self.push(base + float(g.uniform(9.0, 18.0)) * HOUR, "tidy", ("house",))

    def actor_at(self, t: float, g: np.random.Generator) -> int:
        cands = [r for r in range(self.n_res) if self.loc.available(r, t)]
        return int(cands[int(g.integers(len(cands)))]) if cands else -1

    def irregular(self, t: float, o: int, tries: int = 0) -> None:
        ob = self.p.objects[o]
        if self.carrier[o] >= 0:
            return
        g = self.g(t)
        r = self.actor_at(t, g)
        if r < 0:
            if tries < 3 and t + HOUR < self.days * DAY:
                self.push(t + float(g.uniform(0.5, 2.0)) * HOUR, "irregular_retry", (o, tries + 1))
            else:
                self.stats["irregular_no_actor"] += 1
            return
        cand = [(rr, w) for rr, w in zip(ob.legal, ob.legal_weights, strict=True) if rr != self.rec[o]]
        # affordance only: destination drawn from the allowlist weights, independent of actor
        w = np.array([c[1] for c in cand], dtype=float)
        dest = cand[int(g.choice(len(cand), p=w / w.sum()))][0]
        _, act = self.loc.at(r, t)
        self.move(t, o, dest, "activity", r, act, "irregular", cand)

    def stable(self, t: float, o: int) -> None:
        ob = self.p.objects[o]
        if self.carrier[o] >= 0 or self.rec[o] != ob.home_rec:
            return
        g = self.g(t)
        r = self.actor_at(t, g)
        if r < 0:
            return
        cand = [(rr, w) for rr, w in zip(ob.legal, ob.legal_weights, strict=True) if rr != ob.home_rec]
        w = np.array([c[1] for c in cand], dtype=float)
        dest = cand[int(g.choice(len(cand), p=w / w.sum()))][0]
        _, act = self.loc.at(r, t)
        if self.move(t, o, dest, "activity", r, act, "stable_move", cand):
            half = float(self.pr["stable.return_half_life_days"]) * DAY
            self.push(t + float(g.exponential(half / math.log(2))), "stable_return", (o,))

    def stable_return(self, t: float, o: int) -> None:
        ob = self.p.objects[o]
        if self.carrier[o] >= 0 or self.rec[o] == ob.home_rec:
            return
        g = self.g(t)
        r = self.actor_at(t, g)
        if r < 0:
            if t + HOUR < self.days * DAY:
                self.push(t + HOUR, "stable_return", (o,))
            return
        _, act = self.loc.at(r, t)
        self.move(t, o, ob.home_rec, "object_lifecycle", r, act, "stable_return")

    def tidy(self, t: float, scope: str) -> None:
        g = self.g(t)
        r = self.actor_at(t, g)
        if r < 0:
            return
        _, act = self.loc.at(r, t)
        common = {i for i, reg in enumerate(self.space.regions)
                  if reg.room_type in ("kitchen", "dining_room", "living_room", "hallway", "entrance")}
        for ob in self.p.objects:
            o = ob.index
            if self.carrier[o] >= 0 or ob.regime == "irregular":
                continue
            target = ob.habit[0] if ob.regime == "personal" else ob.home_rec
            if self.rec[o] == target:
                continue
            if scope == "evening" and int(self.space.rec_region[self.rec[o]]) not in common:
                continue
            p = self.o * (self.tidy_factor if ob.regime == "personal" else 1.0)
            if g.random() < p:
                if self.chain[o] is not None:
                    self.chain[o] = None
                self.move(t + self.hold(g), o, target, "tidying", r, act, "tidy")

    # --- the loop ------------------------------------------------------------------------
    def run(self) -> EventLog:
        a = self.acts
        for i in range(len(a)):
            heapq.heappush(self.heap, (float(a.start[i]), 2, i, "start", (i,)))
            heapq.heappush(self.heap, (float(a.end[i]), 0, i, "end", (i,)))
        self.schedule_background()
        horizon = self.days * DAY
        while self.heap:
            t, _, _, kind, pl = heapq.heappop(self.heap)
            if t >= horizon:
                break
            self.now = t
            if kind == "start":
                self.on_start(pl[0])
            elif kind == "end":
                self.on_end(pl[0])
            elif kind == "step_end":
                self.step_end(t, *pl)
            elif kind == "putdown":
                self.putdown(t, *pl)
            elif kind == "return":
                self.personal_return(t, *pl)
            elif kind == "local":
                self.personal_local(t, *pl)
            elif kind == "irregular":
                self.irregular(t, pl[0])
            elif kind == "irregular_retry":
                self.irregular(t, pl[0], pl[1])
            elif kind == "stable":
                self.stable(t, pl[0])
            elif kind == "stable_return":
                self.stable_return(t, pl[0])
            elif kind == "tidy":
                self.tidy(t, pl[0])
        rows = [row for row in self.rows if row[0] < horizon]
        return EventLog.from_rows(rows, presorted=True)


def _shift_role(role, ob, g: np.random.Generator):
    """Destination-shift variant: every step with concrete targets moves to another legal receptacle."""
    from dataclasses import replace

    steps = []
    for st in role.steps:
        if not st.targets:
            steps.append(st)
            continue
        pool = [r for r in ob.legal if r not in st.targets and r != ob.home_rec]
        if not pool:
            steps.append(st)
            continue
        new = tuple(int(x) for x in g.choice(pool, size=min(len(st.targets), len(pool)), replace=False))
        steps.append(replace(st, targets=new, weights=st.weights[:len(new)]))
    return replace(role, steps=tuple(steps))


def simulate_objects(profile: HouseholdProfile, space: PlacementSpace, priors: HouseholdPriors,
                     acts: Activities, stays: Stays, *, root_seed: int, days: int,
                     shift: ShiftSpec | None = None) -> World:
    """The routine world: every object's state changes, chronological, with cause and actor."""
    sim = _Sim(profile, space, priors, acts, stays, root_seed, days, shift or ShiftSpec())
    events = sim.run()
    return World("routine", events, sim.stats)


# ----------------------------------------------------------------------------------------
# Random control
# ----------------------------------------------------------------------------------------


def relocation_mask(events: EventLog, home: np.ndarray) -> np.ndarray:
    """(E,) bool: event is a relocation (placed receptacle differs from the last placed one)."""
    last = home.copy()
    out = np.zeros(len(events), dtype=bool)
    for e in range(len(events)):
        o, rec = int(events.obj[e]), int(events.to_rec[e])
        if rec >= 0:
            out[e] = rec != last[o]
            last[o] = rec
    return out


def _episodes(t: np.ndarray, carried_after: np.ndarray, gap: float) -> np.ndarray:
    """Episode id per event of one object (sorted times): new episode when the gap exceeds
    ``gap`` or the day changes, never inside a carried spell."""
    ep = np.zeros(len(t), dtype=np.int64)
    for k in range(1, len(t)):
        same_day = int(t[k] // DAY) == int(t[k - 1] // DAY)
        joined = carried_after[k - 1] or (t[k] - t[k - 1] <= gap and same_day)
        ep[k] = ep[k - 1] + (0 if joined else 1)
    return ep


def randomize(routine: World, profile: HouseholdProfile, space: PlacementSpace, *, root_seed: int,
              days: int) -> World:
    """The random control: per object the same moves and exactly the same destination
    multiset as the routine world, episodes moved as blocks, temporal/actor structure removed.

    Destinations are never substituted: an event whose destination is full waits, and the
    object's remaining destinations are reordered (a swap, else a minimal reorder of the
    rest) so that a free one comes first. Only if an object still has events waiting when
    the world ends are that object's episode blocks re-timed (a fresh draw, at most
    ``random_retime_attempts`` times); what still cannot be placed then is counted in
    ``stats['dropped_at_horizon']`` and the per-object list ``stats['unplaced_objects']``
    (reported by the fairness report), never an exception that aborts a build.
    """
    d = definitions()
    best: World | None = None
    totals = {"placements": 0, "slot_swaps_total": 0, "reorders_total": 0}

    def place(plan: dict[str, Any], rec: np.ndarray) -> tuple[World, dict[str, Any]]:
        world, info = _place_random(plan, rec, profile, space, days=days)
        totals["placements"] += 1
        totals["slot_swaps_total"] += world.stats["slot_swaps"]
        totals["reorders_total"] += world.stats["reorders"]
        return world, info

    def construct(n_cls: int) -> World:
        """The construction with the fewest unplaced moves over the re-timing attempts."""
        retime: dict[int, int] = {}
        repairs = 0
        out: World | None = None
        for attempt in range(int(d["random_retime_attempts"]) + 1):
            plan = _random_plan(routine, profile, space, root_seed=root_seed, days=days, retime=retime,
                                dwell_classes=n_cls)
            rec = plan["rec"].copy()
            world, info = place(plan, rec)
            for _ in range(int(d["random_repair_rounds"])):
                if not info["free_end"] or not _repair_pending(plan, rec, world, info, profile, space):
                    break
                repairs += 1
                # place again from the repaired arrangement (it keeps the swaps and reorders of
                # the last placement, so the same conflicts are not met again)
                world, info = place(plan, rec)
            if out is None or world.stats["dropped_at_horizon"] < out.stats["dropped_at_horizon"]:
                out = world
                out.stats.update(end_repairs=repairs, retimed_objects=len(retime), dwell_classes=n_cls)
            if not info["free_end"]:
                break
            for o in info["free_end"]:  # a fresh draw of these objects' blocks and order
                retime[int(o)] = attempt + 1
        assert out is not None
        return out

    # dwell classes constrain the destination order; when no construction with them places
    # every move, the construction without them (inside / end groups only) is tried as well
    for n_cls in dict.fromkeys((int(d["random_dwell_classes"]), 1)):
        world = construct(n_cls)
        if best is None or world.stats["dropped_at_horizon"] < best.stats["dropped_at_horizon"]:
            best = world
        if best.stats["dropped_at_horizon"] == 0:
            break
    assert best is not None
    best.stats.update(totals)
    return best


def _random_plan(routine: World, profile: HouseholdProfile, space: PlacementSpace, *, root_seed: int,
                 days: int, retime: Mapping[int, int] | None = None, dwell_classes: int = 1) -> dict[str, Any]:
    """Phases 1-2 of the random control: episode blocks at uniform times, then each object's
    relocation destinations permuted (groups kept) and the within-region count matched.
    Returns the events in their new time order (``t``, ``obj``, ``rec``, ``rel``) plus what
    the placement phase needs. Objects in ``retime`` (object -> attempt) get a fresh draw of
    their block times and destination order."""
    retime = retime or {}
    d = definitions()
    gap = float(d["episode_gap_s"])
    w0, w1 = (float(x) * HOUR for x in d["random_window_h"])
    rounds = int(d["random_swap_rounds"])
    ev = routine.events
    home = np.array([ob.home_rec for ob in profile.objects], dtype=np.int64)
    reloc = relocation_mask(ev, home)
    scene = profile.scene_id
    new_t = ev.t.copy()
    ep_end = np.zeros(len(ev), dtype=bool)  # last relocation of its episode (long dwell follows)
    kept_days = 0
    # --- 1. times: episodes as blocks, uniform within their day's window -----------------
    for o in range(len(profile.objects)):
        idx = np.flatnonzero(ev.obj == o)
        if not len(idx):
            continue
        t = ev.t[idx]
        carried_after = ev.to_rec[idx] < 0
        ep = _episodes(t, carried_after, gap)
        eps = [idx[ep == k] for k in range(int(ep.max()) + 1)]
        for e in eps:
            rel_e = e[reloc[e]]
            if len(rel_e):
                ep_end[rel_e[-1]] = True
        by_day: dict[int, list[np.ndarray]] = {}
        fixed_days: set[int] = set()
        for e in eps:
            d0, d1 = int(ev.t[e[0]] // DAY), int(ev.t[e[-1]] // DAY)
            if d0 != d1:  # an overnight carried spell keeps its clock times, and so do its days
                fixed_days.update(range(d0, d1 + 1))
                continue
            by_day.setdefault(d0, []).append(e)
        kept_days += len(fixed_days)
        g_obj = seeded_rng(root_seed, scene, "random", 0, "blocks", o, *(() if o not in retime else (int(retime[o]),)))
        for day, blocks in sorted(by_day.items()):
            if day in fixed_days:
                continue
            g = g_obj
            spans = np.array([ev.t[b[-1]] - ev.t[b[0]] for b in blocks])
            # blocks stay more than one episode gap apart (else they would be one episode),
            # which keeps the dwell between episodes comparable; shrink the gap if the day is full
            sep = gap
            free = (w1 - w0) - spans.sum() - sep * len(blocks)
            if free <= 0:
                sep = max(1.0, ((w1 - w0) - spans.sum()) / (2 * len(blocks)))
                free = (w1 - w0) - spans.sum() - sep * len(blocks)
            if free <= 0:
                continue  # cannot reshuffle this day's blocks without overlap; keep times
            order = g.permutation(len(blocks))
            points = np.sort(g.uniform(0.0, free, len(blocks)))
            cursor = day * DAY + w0
            acc = 0.0
            for k, bi in enumerate(order):
                b = blocks[bi]
                start = cursor + points[k] + acc
                new_t[b] = start + (ev.t[b] - ev.t[b[0]])
                acc += spans[bi] + sep
    # --- 2. destinations: permute each object's relocation destinations, repair ---------
    order = np.lexsort((np.arange(len(ev)), new_t))
    t_sorted = new_t[order]
    obj_sorted = ev.obj[order]
    rec_sorted = ev.to_rec[order].copy()
    rel_sorted = reloc[order]
    g = seeded_rng(root_seed, scene, "random", 0, "destinations")
    region = space.rec_region
    target_within = 0
    seqs: dict[int, np.ndarray] = {}
    for o in range(len(profile.objects)):
        pos = np.flatnonzero((ev.obj == o) & reloc)
        if not len(pos):
            continue
        prev = np.concatenate([[home[o]], ev.to_rec[pos][:-1]])
        target_within += int(np.count_nonzero(region[prev] == region[ev.to_rec[pos]]))
    within = 0
    end_sorted = ep_end[order]
    groups: dict[int, np.ndarray] = {}
    mixed = 0
    # episode ends split further into dwell classes: a destination followed by one of the
    # longest dwells in the routine world goes to a position followed by one of the longest in
    # the new timeline, so each receptacle keeps its share of the object's time
    n_cls = int(dwell_classes)
    if n_cls > 1:
        dwell_r = _following_dwell(ev.t, ev.obj, days * DAY)[order]
        dwell_x = _following_dwell(t_sorted, obj_sorted, days * DAY)
    for o in range(len(profile.objects)):
        pos = np.flatnonzero((obj_sorted == o) & rel_sorted)
        if not len(pos):
            continue
        grp = end_sorted[pos].astype(np.int64)
        grp_dest, grp_pos = grp.copy(), grp.copy()
        ends = np.flatnonzero(grp == 1)
        if n_cls > 1 and len(ends) >= n_cls:
            grp_dest[ends] = 1 + _rank_classes(dwell_r[pos[ends]], n_cls)
            grp_pos[ends] = 1 + _rank_classes(dwell_x[pos[ends]], n_cls)
        g_o = g if o not in retime else seeded_rng(root_seed, scene, "random", 0, "destinations", o, int(retime[o]))
        dest, borrowed = _arrange_grouped(rec_sorted[pos], grp_dest, int(home[o]), g_o, grp_pos)
        # the last destination is the routine world's last one: the end state of the horizon is
        # then the routine world's, which is known to fit, so no object is left waiting at the end
        routine_pos = np.flatnonzero((ev.obj == o) & reloc)
        dest = _pin_last(dest, int(ev.to_rec[routine_pos[-1]]), int(home[o]))
        mixed += borrowed
        seqs[o] = pos
        groups[o] = grp_pos  # the within-region swaps keep each position's class
        rec_sorted[pos] = dest
        prev = np.concatenate([[home[o]], dest[:-1]])
        within += int(np.count_nonzero(region[prev] == region[dest]))
    within = _match_within(seqs, rec_sorted, home, region, target_within, within, g, rounds, groups)
    # put-backs (placed, not a relocation) return to wherever the object is now
    last = home.copy()
    for e in range(len(order)):
        o, rec = int(obj_sorted[e]), int(rec_sorted[e])
        if rec < 0:
            continue
        if not rel_sorted[e]:
            rec_sorted[e] = last[o]
        last[o] = rec_sorted[e]
    rel_pos = {o: np.flatnonzero((obj_sorted == o) & rel_sorted) for o in range(len(profile.objects))}
    final_slot = _end_slots(ev, rec_sorted, rel_pos, profile, space)
    return {"t": t_sorted, "final_slot": final_slot, "obj": obj_sorted, "rec": rec_sorted, "rel": rel_sorted, "home": home, "rel_pos": rel_pos,
            "stats": {"within_target": target_within, "within_achieved": within, "object_days_kept_in_time": kept_days,
                      "group_borrows": mixed}}


def _following_dwell(t: np.ndarray, obj: np.ndarray, horizon: float) -> np.ndarray:
    """Per event, the time until the same object's next event (the horizon for its last)."""
    idx = np.lexsort((np.arange(len(t)), t, obj))  # by object, then time
    nxt = np.append(t[idx][1:], horizon)
    last = np.append(obj[idx][1:] != obj[idx][:-1], True)
    out = np.empty(len(t))
    out[idx] = np.where(last, horizon, nxt) - t[idx]
    return out


def _rank_classes(x: np.ndarray, k: int) -> np.ndarray:
    """Class 0..k-1 of each value by its rank (equal-count classes, ties by position)."""
    rank = np.empty(len(x), dtype=np.int64)
    rank[np.argsort(x, kind="stable")] = np.arange(len(x))
    return rank * k // len(x)


def _end_slots(ev: EventLog, rec: np.ndarray, rel_pos: dict[int, np.ndarray], profile: HouseholdProfile,
               space: PlacementSpace) -> np.ndarray:
    """(objects,) the slot each object holds at the end of the random world, -1 if it ends
    carried or has no pinned end slot.

    Objects without a relocation keep their home slot (their put-backs reuse it). Every other
    object ends on its last planned destination (the routine world's last one, see
    :func:`_pin_last`), in the routine world's final slot when that does not conflict with
    the slots fixed so far, else in the first free non-conflicting slot of that receptacle.
    A mutually conflict-free end state known in advance means no object waits at the end."""
    n = len(profile.objects)
    ends_carried = np.zeros(n, dtype=bool)
    routine_slot = np.array([ob.home_slot for ob in profile.objects], dtype=np.int64)
    for e in range(len(ev)):
        o = int(ev.obj[e])
        ends_carried[o] = ev.to_rec[e] < 0
        if ev.to_rec[e] >= 0:
            routine_slot[o] = int(ev.slot[e])
    occ = _Occupancy(space)
    out = np.full(n, -1, dtype=np.int64)
    movers = []
    for ob in profile.objects:
        if ends_carried[ob.index]:
            continue
        if not len(rel_pos[ob.index]):
            out[ob.index] = ob.home_slot
            occ.take(ob.home_slot, ob.index)
        else:
            movers.append(ob.index)
    later = []
    for o in movers:  # first every object that can keep the routine world's final slot
        s = int(routine_slot[o])
        if int(space.slot_rec[s]) == int(rec[rel_pos[o][-1]]) and occ.slot_free(s):
            out[o] = s
            occ.take(s, o)
        else:
            later.append(o)
    for o in later:
        s = occ.free_slot(int(rec[rel_pos[o][-1]]), profile.objects[o].size)
        if s >= 0:
            out[o] = s
            occ.take(s, o)
    return out


def _place_random(plan: dict[str, Any], rec_sorted: np.ndarray, profile: HouseholdProfile, space: PlacementSpace, *,
                  days: int) -> tuple[World, dict[str, Any]]:
    """Phase 3 of the random control: slots, chronologically, with the same conflict rules.

    ``rec_sorted`` (the planned destinations, modified in place by swaps and reorders).
    Returns the world and, per object whose events still wait when the world ends, the
    receptacles that are free for it in the end state (for :func:`_repair_final`).
    """
    d = definitions()
    t_sorted, obj_sorted, rel_sorted, home = plan["t"], plan["obj"], plan["rel"], plan["home"]
    n_all = len(t_sorted)
    # --- 3. slots, chronologically, with the same conflict rules --------------------------
    occ = _Occupancy(space)
    cur_slot = np.array([ob.home_slot for ob in profile.objects], dtype=np.int64)
    for ob in profile.objects:
        occ.take(ob.home_slot, ob.index)
    slots = np.full(n_all, -1, dtype=np.int64)
    stats = {"slot_swaps": 0, **plan["stats"]}
    # a put-back's receptacle slot stays reserved while the object is carried
    next_is_putback = np.zeros(n_all, dtype=bool)
    nxt: dict[int, int] = {}
    for e in range(n_all - 1, -1, -1):
        o = int(obj_sorted[e])
        if o in nxt:
            k = nxt[o]
            next_is_putback[e] = rec_sorted[k] >= 0 and not rel_sorted[k]
        nxt[o] = e
    size = np.array([ob.size for ob in profile.objects], dtype=np.int64)
    # per object a queue of its events; a heap holds each object's next event, so an event
    # whose destination is full can wait (postponed) without reordering that object's events
    queues: dict[int, list[int]] = {}
    for e in range(n_all):
        queues.setdefault(int(obj_sorted[e]), []).append(e)
    heads = {o: 0 for o in queues}
    heap = [(float(t_sorted[q[0]]), int(q[0]), o) for o, q in queues.items()]
    heapq.heapify(heap)
    final_t = t_sorted.copy()
    horizon = days * DAY
    step = float(d["random_postpone_step_s"])
    max_wait = float(d["random_postpone_max_s"])
    stats["postponed_events"] = 0
    stats["postponed_seconds"] = 0.0
    stats["reorders"] = 0
    stats["dropped_at_horizon"] = 0
    stats["long_waits"] = 0
    dropped = np.zeros(n_all, dtype=bool)
    unplaced: set[int] = set()
    last_rec = home.copy()
    full_at: dict[str, int] = {}
    stats["postponed_by_class"] = full_at
    reorder_every = float(d["random_reorder_every_s"])
    retry_every = max(1, int(round(reorder_every / step)))
    rel_pos = plan["rel_pos"]
    final_slot = plan["final_slot"]
    last_rel = {o: int(p[-1]) for o, p in rel_pos.items() if len(p) and final_slot[o] >= 0}
    reserved: set[int] = set()
    for o in last_rel:
        reserved.add(int(final_slot[o]))
        reserved.update(occ.conf[int(final_slot[o])])
    while heap:
        t, e, o = heapq.heappop(heap)
        rec = int(rec_sorted[e])
        placed = True
        if rec < 0:
            if not next_is_putback[e]:
                occ.release(int(cur_slot[o]))
                cur_slot[o] = -1
        elif cur_slot[o] >= 0 and not rel_sorted[e]:  # put back into its reserved slot
            slots[e] = cur_slot[o]
            rec_sorted[e] = last_rec[o]
        else:
            if e == last_rel.get(o, -1) and int(space.slot_rec[final_slot[o]]) == rec and rel_sorted[e]:
                # the pinned last move goes to the routine world's final slot: the end state is
                # then the routine world's, whose slots are known not to conflict
                s = int(final_slot[o]) if occ.slot_free(int(final_slot[o])) else -1
            else:
                # keep clear of the end slots when possible (two objects each resting in the
                # other's end slot would wait for each other until the end)
                s = occ.free_slot_avoiding(rec, int(size[o]), reserved)
            waited = t - t_sorted[e]
            # first retry on the step grid; after a long wait at every (sparser) poll
            retry = waited >= reorder_every or int(round(waited / step)) % retry_every == 0
            if s < 0 and rel_sorted[e] and retry:
                # the destination is full: bring a free destination of the same object forward
                # (the multiset stays exact), by one swap or else a minimal reorder of the rest
                s = _swap_for_free_slot(e, rel_pos[o], rec_sorted, occ, int(size[o]), int(home[o]))
                if s >= 0:
                    stats["slot_swaps"] += 1
                else:
                    s = _reorder_for_free_slot(e, rel_pos[o], rec_sorted, occ, int(size[o]), int(last_rec[o]))
                    stats["reorders"] += int(s >= 0)
            if s < 0:
                # poll less often the longer it waits (a slot held for hours rarely frees within
                # minutes): step, growing to an eighth of the wait, at most an hour
                poll = max(step, min(waited / 8.0, HOUR))
                if t + poll >= horizon:
                    # the world ends while it waits: the object's remaining changes cannot be
                    # placed; randomize() re-times this object's blocks (counted if it stays so)
                    rest = queues[o][heads[o]:]
                    dropped[rest] = True
                    stats["dropped_at_horizon"] += len(rest)
                    unplaced.add(o)
                    heads[o] = len(queues[o])
                    continue
                if t == t_sorted[e]:
                    cls = space.receptacles[int(rec_sorted[e])].rclass
                    full_at[cls] = full_at.get(cls, 0) + 1
                elif waited <= max_wait < waited + poll:
                    stats["long_waits"] += 1
                heapq.heappush(heap, (t + poll, e, o))
                placed = False
            else:
                occ.release(int(cur_slot[o]))
                occ.take(s, o)
                cur_slot[o] = s
                slots[e] = s
                last_rec[o] = int(rec_sorted[e])
        if not placed:
            continue
        if t > t_sorted[e]:
            stats["postponed_events"] += 1
            stats["postponed_seconds"] += float(t - t_sorted[e])
        final_t[e] = t
        heads[o] += 1
        q = queues[o]
        if heads[o] < len(q):
            nxt_e = q[heads[o]]
            heapq.heappush(heap, (max(float(t_sorted[nxt_e]), t + 1.0), int(nxt_e), o))
    resort = np.lexsort((np.arange(n_all), final_t))
    resort = resort[~dropped[resort]]
    t_sorted, obj_sorted, rec_sorted, slots = final_t[resort], obj_sorted[resort], rec_sorted[resort], slots[resort]
    stats["postponed_seconds"] = round(stats["postponed_seconds"], 3)
    stats["unplaced_objects"] = sorted(unplaced)
    # for a repair: receptacles with a free slot for each stuck object in the end state
    stuck = {o: [r for r in profile.objects[o].legal if occ.free_slot(r, int(size[o])) >= 0] for o in sorted(unplaced)}
    n_ev = len(t_sorted)
    events = EventLog(
        t=t_sorted, obj=obj_sorted, to_rec=rec_sorted, slot=slots,
        cause=np.full(n_ev, CAUSES.index("random_control"), dtype=np.int64),
        actor=np.full(n_ev, -1, dtype=np.int64),
        activity=np.full(n_ev, None, dtype=object),
        rule=np.full(n_ev, RULES.index("random_control"), dtype=np.int64))
    return World("random", events, stats), {"free_end": stuck, "dropped": dropped, "resort": resort}


def _repair_pending(plan: dict[str, Any], rec: np.ndarray, world: World, info: dict[str, Any],
                    profile: HouseholdProfile, space: PlacementSpace) -> bool:
    """Some objects still wait when the world ends: their pending destinations were held for
    the rest of the horizon (by objects resting there, or by a stable object at home in a
    conflicting slot). For each pending destination ``v`` of such an object, swap it with an
    earlier destination ``w`` of the same object, at the latest earlier move at which ``v``
    had a free slot in the last placement, where ``w`` is free in the end state and the swap
    keeps no move onto the current receptacle. The multiset is unchanged; the next placement
    then visits ``v`` when it is free. ``rec`` is the last placement's realized arrangement,
    repaired in place. Returns whether anything changed."""
    dropped, resort, free_end = info["dropped"], info["resort"], info["free_end"]
    home = plan["home"]
    size = {o: profile.objects[o].size for o in free_end}
    pending: dict[int, list[int]] = {}
    done: dict[int, list[int]] = {}
    for o in free_end:
        pos = plan["rel_pos"][o]
        done[o] = [int(p) for p in pos if not dropped[p]]
        pending[o] = [int(p) for p in pos[:-1] if dropped[p]]  # the pinned last one is not swapped
    want = {o: {int(rec[p]) for p in pending[o]} for o in free_end}
    # replay the last placement: before each executed move of a stuck object, which of its
    # pending destinations had a free slot then
    occ = _Occupancy(space)
    cur = [ob.home_slot for ob in profile.objects]
    for ob in profile.objects:
        occ.take(ob.home_slot, ob.index)
    ev = world.events
    free_at: dict[int, dict[int, set[int]]] = {o: {} for o in free_end}
    done_set = {o: set(v) for o, v in done.items()}
    for i in range(len(ev)):
        o, p = int(ev.obj[i]), int(resort[i])
        if o in free_end and p in done_set[o]:
            free_at[o][p] = {v for v in want[o] if occ.free_slot(v, size[o]) >= 0}
        if cur[o] >= 0:
            occ.release(cur[o])
        s = int(ev.slot[i])
        if s >= 0:
            occ.take(s, o)
        cur[o] = s
    changed = False
    for o in free_end:
        pos = [int(p) for p in plan["rel_pos"][o]]
        index = {p: k for k, p in enumerate(pos)}
        ok_end = set(free_end[o])

        def val(k: int, pos: list[int] = pos, o: int = o) -> int:
            return int(home[o]) if k < 0 else (int(rec[pos[k]]) if k < len(pos) else -2)

        for q in pending[o]:
            v, kq = int(rec[q]), index[q]
            for p in reversed(done[o]):
                kj = index[p]
                w = int(rec[p])
                if w == v or w not in ok_end or v not in free_at[o].get(p, ()):
                    continue
                if v in (val(kj - 1), val(kj + 1)) or w in (val(kq - 1), val(kq + 1)):
                    continue
                rec[p], rec[q] = v, w
                changed = True
                break
    return changed


def _pin_last(dest: np.ndarray, final: int, home: int) -> np.ndarray:
    """``dest`` reordered minimally so that it ends with ``final`` (one of its values): the
    latest occurrence of ``final`` that can move to the end, or else swap with the last
    element, without creating a move onto the current receptacle; unchanged if none can."""
    n = len(dest)
    if n == 0 or int(dest[-1]) == final:
        return dest
    seq = [int(x) for x in dest]

    def at(k: int) -> int:
        return home if k < 0 else seq[k]

    for j in range(n - 2, -1, -1):
        if seq[j] != final:
            continue
        # move j to the end: j-1 and j+1 become neighbours (the old last is not final)
        if at(j - 1) != seq[j + 1]:
            return np.asarray(seq[:j] + seq[j + 1:] + [final], dtype=dest.dtype)
        # swap j with the last: the old last lands between j-1 and j+1, final after n-2
        last = seq[-1]
        if at(j - 1) != last and (j + 1 == n - 1 or seq[j + 1] != last) and (j == n - 2 or seq[-2] != final):
            out = list(seq)
            out[j], out[-1] = last, final
            return np.asarray(out, dtype=dest.dtype)
    return dest


def _legal_seq(dest: np.ndarray, home: int) -> np.ndarray:
    prev = np.concatenate([[home], dest[:-1]])
    return dest != prev


def _arrangeable(counts: dict[int, int], prev: int) -> bool:
    """Can this multiset (value -> count) be ordered with no two equal neighbours and first != prev?"""
    m = sum(counts.values())
    if m == 0:
        return True
    c = max(counts.values())
    if 2 * c > m + 1:
        return False
    # with m odd and c = (m + 1) / 2 that value (the only one with c) must come first
    return not (m % 2 == 1 and 2 * c == m + 1 and counts.get(prev, 0) == c)


def _weighted_pick(cands: list[int], counts: dict[int, int], g: np.random.Generator) -> int:
    """One of ``cands`` with probability proportional to its count (one uniform draw)."""
    if len(cands) == 1:
        return cands[0]
    total = sum(counts[v] for v in cands)
    u = g.random() * total
    acc = 0.0
    for v in cands:
        acc += counts[v]
        if u < acc:
            return v
    return cands[-1]


def _repair(dest: np.ndarray, home: int, g: np.random.Generator, rounds: int = 0) -> np.ndarray:
    """A random order of the destination multiset in which no move goes onto the receptacle
    the object is already on (first != home): sequential draws proportional to the remaining
    counts, restricted to choices after which the rest can still be ordered."""
    del rounds
    counts: dict[int, int] = {}
    for v in dest.tolist():
        counts[v] = counts.get(v, 0) + 1
    if not _arrangeable(counts, home):
        msg = describe("random control cannot order a destination multiset", expected="no move onto the current receptacle",
                       found=f"{max(counts.values())} of {len(dest)} moves go to one receptacle")
        raise ConfigError(msg)
    out = np.empty(len(dest), dtype=np.int64)
    prev = home
    for k in range(len(out)):
        ok = []
        for v in sorted(counts):
            if counts[v] == 0 or v == prev:
                continue
            counts[v] -= 1
            if _arrangeable(counts, v):
                ok.append(v)
            counts[v] += 1
        v = _weighted_pick(ok, counts, g)
        out[k] = v
        counts[v] -= 1
        prev = v
    return out


def _arrange_grouped(dest: np.ndarray, grp: np.ndarray, home: int, g: np.random.Generator,
                     pos_grp: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Random order of an object's destinations that keeps, per position, the group of the
    destination (0 = inside an episode, short dwell; 1.. = last of an episode, long dwell,
    possibly split into classes by dwell length).

    Permuting over all positions would move transient destinations (sink, table) onto the
    long dwells between episodes and overfill them; permuting within groups keeps the
    multiset of long-dwell locations, hence receptacle occupancy, while removing order.
    ``grp`` labels the destinations, ``pos_grp`` (default ``grp``) the positions; each label
    must count as many of both. No move goes onto the current receptacle; a choice must
    leave the remaining multiset orderable; when the position's group offers no such choice
    one destination is borrowed from the nearest other group (counted). Returns (dest, borrows).
    """
    pos_grp = grp if pos_grp is None else pos_grp
    n_grp = int(max(grp.max(initial=0), pos_grp.max(initial=0))) + 1
    rem: list[dict[int, int]] = [{} for _ in range(n_grp)]
    tot: dict[int, int] = {}
    for v, k in zip(dest.tolist(), grp.tolist(), strict=True):
        rem[k][v] = rem[k].get(v, 0) + 1
        tot[v] = tot.get(v, 0) + 1
    out = np.empty(len(dest), dtype=np.int64)
    prev, borrows = home, 0
    m = len(dest)
    for k in range(len(dest)):
        gk = int(pos_grp[k])
        pick = None
        # the rest stays orderable after any choice v != prev, except when m is odd and one
        # value holds (m + 1) / 2 of the rest: then that value is forced (it is never prev)
        c = max(tot.values())
        forced = None
        if m % 2 == 1 and 2 * c == m + 1:
            forced = next(v for v in sorted(tot) if tot[v] == c)
        for src in sorted(range(n_grp), key=lambda x: (abs(x - gk), x)):
            if forced is not None:
                cands = [forced] if rem[src].get(forced, 0) > 0 else []
            else:
                cands = [v for v in sorted(rem[src]) if rem[src][v] > 0 and v != prev]
            if cands:
                pick = (src, _weighted_pick(cands, rem[src], g))
                break
        if pick is None:  # cannot happen while the whole multiset stays orderable; be safe
            return _repair(dest, home, g), borrows + 1
        src, v = pick
        borrows += int(src != gk)
        rem[src][v] -= 1
        tot[v] -= 1
        m -= 1
        out[k] = v
        prev = v
    return out, borrows


def _match_within(seqs: dict[int, np.ndarray], rec: np.ndarray, home: np.ndarray, region: np.ndarray,
                  target: int, within: int, g: np.random.Generator, rounds: int,
                  groups: dict[int, np.ndarray] | None = None) -> int:
    """Constrained swap chain: swaps inside one object's sequence (same group) that keep it
    legal and move the household's within-region count toward the routine world's."""
    objs = [o for o in sorted(seqs) if len(seqs[o]) >= 3]
    if not objs:
        return within
    seq = {o: [int(home[o]), *rec[seqs[o]].tolist()] for o in objs}  # position 0 = home
    reg = region.tolist()
    grp = {o: [-1, *(groups[o].tolist() if groups is not None else [0] * len(seqs[o]))] for o in objs}
    n_prop = rounds * len(objs) * 8
    picks_o = g.integers(len(objs), size=n_prop)
    uni = g.random((n_prop, 2))
    for k in range(n_prop):
        if within == target:
            break
        o = objs[int(picks_o[k])]
        sq, gr = seq[o], grp[o]
        n = len(sq) - 1
        # positions 1 .. n-1: the last destination stays pinned (see _pin_last)
        i, j = 1 + int(uni[k, 0] * (n - 1)), 1 + int(uni[k, 1] * (n - 1))
        if i == j or sq[i] == sq[j] or gr[i] != gr[j]:
            continue
        if i > j:
            i, j = j, i
        touched = sorted({i, i + 1, j, j + 1} & set(range(1, n + 1)))
        before = sum(reg[sq[p - 1]] == reg[sq[p]] for p in touched)
        sq[i], sq[j] = sq[j], sq[i]
        legal = all(sq[p - 1] != sq[p] for p in touched)
        after = sum(reg[sq[p - 1]] == reg[sq[p]] for p in touched) if legal else 0
        if legal and abs(within + after - before - target) < abs(within - target):
            within += after - before
        else:
            sq[i], sq[j] = sq[j], sq[i]
    for o in objs:
        rec[seqs[o]] = seq[o][1:]
    return within


def _reorder_for_free_slot(e: int, pos: np.ndarray, rec: np.ndarray, occ: _Occupancy, size: int,
                           prev: int) -> int:
    """The destination of event e is full now and no single swap helps: reorder the object's
    remaining relocation destinations (``pos``: its relocation events in order; e is one of
    them) so that the first one is free now, keeping the multiset exactly.

    The first destination ``v`` is the earliest later destination that is free now, differs
    from the current receptacle ``prev`` and leaves a remainder that can still be ordered
    without a move onto the current receptacle; the remainder keeps its original order
    wherever that is legal (greedy: at each position the earliest remaining destination
    that differs from the one before and keeps the rest orderable). Returns the slot or -1.
    """
    ke = int(np.searchsorted(pos, e))
    # the object's last destination stays last (it is pinned to the routine world's end state)
    suffix = [int(x) for x in rec[pos[ke:-1]]]
    final = int(rec[pos[-1]])
    if len(suffix) < 2:
        return -1
    cur = suffix[0]
    counts: dict[int, int] = {}
    for v in suffix:
        counts[v] = counts.get(v, 0) + 1
    # cheap test first: is any other destination of the rest free now?
    if not any(v != cur and v != prev and occ.free_slot(v, size) >= 0 for v in counts):
        return -1
    tried: set[int] = set()
    for k in range(1, len(suffix)):
        v = suffix[k]
        if v in tried or v == cur or v == prev:
            continue
        tried.add(v)
        s = occ.free_slot(v, size)
        if s < 0:
            continue
        counts[v] -= 1
        if not _arrangeable(counts, v):
            counts[v] += 1
            continue
        rest = suffix[:k] + suffix[k + 1:]
        out, last = [v], v
        while rest:
            for i in range(len(rest)):
                x = rest[i]
                if x == last:
                    continue
                counts[x] -= 1
                if _arrangeable(counts, x):
                    break
                counts[x] += 1
            else:  # cannot happen: the remainder was checked orderable
                return -1
            out.append(rest.pop(i))
            last = x
        counts = {x: 0 for x in counts}
        if out[-1] == final:  # would end with a move onto the current receptacle
            for x in suffix:
                counts[x] += 1
            continue
        rec[pos[ke:-1]] = out
        return s
    return -1


def _swap_for_free_slot(e: int, pos: np.ndarray, rec: np.ndarray, occ: _Occupancy, size: int, home: int) -> int:
    """The destination of event e is full now: swap it with a later destination of the same
    object (``pos``: that object's relocation events, in order) that is free now and keeps
    the sequence legal (no move onto the current receptacle). Returns the slot or -1."""
    ke = int(np.searchsorted(pos, e))
    n = len(pos)

    def val(k: int) -> int:
        return home if k < 0 else int(rec[pos[k]])

    cur = int(rec[e])
    for kk in range(ke + 1, n - 1):  # the last destination stays pinned
        cand = int(rec[pos[kk]])
        if cand == cur:
            continue
        # after the swap: position ke holds cand, position kk holds cur
        before_e = val(ke - 1)
        after_e = cand if kk == ke + 1 else val(ke + 1)
        if cand == before_e or (ke + 1 < n and kk != ke + 1 and cand == after_e):
            continue
        if kk == ke + 1:
            if cur == cand:
                continue
        elif cur == val(kk - 1):
            continue
        if kk + 1 < n and cur == val(kk + 1):
            continue
        s = occ.free_slot(cand, size)
        if s < 0:
            continue
        rec[pos[ke]], rec[pos[kk]] = cand, cur
        return s
    return -1


# ----------------------------------------------------------------------------------------
# Entry point
# ----------------------------------------------------------------------------------------


def generate(profile: HouseholdProfile, space: PlacementSpace, priors: HouseholdPriors, *,
             root_seed: int, days: int = 90, shift: ShiftSpec | None = None) -> PairedWorlds:
    """Generate the paired static / routine / random worlds of one household."""
    if days < 1:
        msg = describe("days must be positive", field="days", expected=">= 1", found=days)
        raise ConfigError(msg)
    shift = shift or ShiftSpec()
    acts, stays, exc = simulate_residents(profile, space, priors, root_seed=root_seed, days=days, shift=shift)
    routine = simulate_objects(profile, space, priors, acts, stays, root_seed=root_seed, days=days, shift=shift)
    random = randomize(routine, profile, space, root_seed=root_seed, days=days)
    static = World("static", EventLog.empty(), {})
    return PairedWorlds(profile, space, priors, days, acts, stays, exc,
                        {"static": static, "routine": routine, "random": random}, root_seed, shift)


# ----------------------------------------------------------------------------------------
# Tables and files
# ----------------------------------------------------------------------------------------


def _ids(pw: PairedWorlds) -> tuple[bytes, str]:
    from .seeding import id_secret

    return id_secret(pw.root_seed, "household-ids"), pw.profile.scene_id


def state_ids(pw: PairedWorlds) -> list[str]:
    """Opaque state id per receptacle index (a state = the receptacle an object rests on)."""
    from .seeding import opaque_id

    secret, scene = _ids(pw)
    return [opaque_id(secret, scene, "state", r.receptacle_id, prefix="st_") for r in pw.space.receptacles]


def world_id(pw: PairedWorlds, variant: str) -> str:
    from .seeding import opaque_id

    secret, scene = _ids(pw)
    return opaque_id(secret, scene, pw.profile.household_id, "world", variant, pw.shift.kind, prefix="w_")


def world_event_table(pw: PairedWorlds, variant: str) -> Any:
    """The ``world_event`` table of one world, rows in chronological order (event_index)."""
    import pyarrow as pa

    from . import schemas

    ev = pw.worlds[variant].events
    space, prof = pw.space, pw.profile
    sids = state_ids(pw)
    reg_ids = [r.region_id for r in space.regions]
    home = np.array([o.home_rec for o in prof.objects], dtype=np.int64)
    last = home.copy()
    from_rec = np.empty(len(ev), dtype=np.int64)
    prev_carried = np.zeros(len(ev), dtype=bool)
    cur = home.copy()
    for e in range(len(ev)):
        o = int(ev.obj[e])
        from_rec[e] = cur[o]
        prev_carried[e] = cur[o] < 0
        cur[o] = int(ev.to_rec[e])
        if ev.to_rec[e] >= 0:
            last[o] = ev.to_rec[e]
    obj_ids = [o.object_id for o in prof.objects]
    cats = [o.category for o in prof.objects]
    regs = [o.regime for o in prof.objects]
    res_ids = [r.resident_id for r in prof.residents]

    def state(r: int) -> str:
        return "carried" if r < 0 else sids[r]

    def region(r: int) -> str | None:
        return None if r < 0 else reg_ids[int(space.rec_region[r])]

    n = len(ev)
    cols = {
        "world_id": [world_id(pw, variant)] * n,
        "variant": [variant] * n,
        "event_index": list(range(n)),
        "t": ev.t.tolist(),
        "day": (ev.t // DAY).astype(np.int64).tolist(),
        "object_id": [obj_ids[int(o)] for o in ev.obj],
        "category": [cats[int(o)] for o in ev.obj],
        "from_state": [state(int(r)) for r in from_rec],
        "to_state": [state(int(r)) for r in ev.to_rec],
        "from_region": [region(int(r)) for r in from_rec],
        "to_region": [region(int(r)) for r in ev.to_rec],
        "cause": [CAUSES[int(c)] for c in ev.cause],
        "actor": [res_ids[int(a)] if a >= 0 else None for a in ev.actor],
        "activity": [None if a is None else str(a) for a in ev.activity],
        "mobility": [regs[int(o)] for o in ev.obj],
        "slot_id": [space.slots[int(s)].slot_id if s >= 0 else None for s in ev.slot],
        "prior_refs": [list(RULE_PRIORS[RULES[int(r)]]) for r in ev.rule],
    }
    return pa.Table.from_pydict(cols, schema=schemas.arrow_schema("world_event"))


def resident_event_table(pw: PairedWorlds) -> Any:
    """The ``resident_event`` table (stays of every resident), sorted by (resident, start)."""
    import pyarrow as pa

    from . import schemas

    st = pw.stays
    space, prof = pw.space, pw.profile
    min_stay = float(definitions()["min_stay_s"])
    # the meal label of each stay: from the activity instance that contains it
    meal_of: dict[tuple[int, float], str] = {}
    a = pw.activities
    for i in np.flatnonzero(a.meal != ""):
        meal_of[(int(a.resident[i]), float(a.start[i]))] = str(a.meal[i])
    starts = {r: (a.start[a.resident == r], a.meal[a.resident == r]) for r in range(len(prof.residents))}
    meals = []
    for k in range(len(st.start)):
        s_arr, m_arr = starts[int(st.resident[k])]
        j = int(np.searchsorted(s_arr, st.start[k], side="right")) - 1
        m = str(m_arr[j]) if j >= 0 else ""
        meals.append(m or None)
    order_in = np.zeros(len(st.start), dtype=np.int64)
    for r in range(len(prof.residents)):
        idx = np.flatnonzero(st.resident == r)
        order_in[idx] = np.arange(len(idx))
    cols = {
        "household_id": [prof.household_id] * len(st.start),
        "resident_id": [prof.residents[int(r)].resident_id for r in st.resident],
        "stay_index": order_in.tolist(),
        "day": (st.start // DAY).astype(np.int64).tolist(),
        "t_start": st.start.tolist(),
        "t_end": st.end.tolist(),
        "region_id": ["outside" if r < 0 else space.regions[int(r)].region_id for r in st.region],
        "room_type": ["outside" if r < 0 else space.regions[int(r)].room_type for r in st.region],
        "activity": [str(x) for x in st.activity],
        "meal": meals,
        "kind": [str(x) for x in st.kind],
        "counted": ((st.end - st.start) >= min_stay).tolist(),
    }
    return pa.Table.from_pydict(cols, schema=schemas.arrow_schema("resident_event"))


def config_hash(pw: PairedWorlds) -> str:
    """sha256 of the generation inputs: parameters, authored manifests, space, days, shift."""
    import hashlib
    import json

    from .parquet_io import canonical_json

    payload = {
        "priors": pw.priors.rows(),
        "manifests": {n: manifest_params.values(f"household/{n}") for n in
                      ("behaviour", "object_categories", "definitions")},
        "space": {"scene": pw.space.scene_id, "hash": pw.space.content_hash, "slots": len(pw.space.slots)},
        "days": pw.days, "shift": [pw.shift.kind, pw.shift.from_day, pw.shift.phase_h, pw.shift.return_factor],
    }
    return "sha256:" + hashlib.sha256(canonical_json(json.loads(json.dumps(payload, default=str))).encode()).hexdigest()


def write_worlds(pw: PairedWorlds, out_dir: Any) -> dict[str, Any]:
    """Write the household profile (JSON), resident stays and the three worlds (Parquet).

    Files (all private tree, atomic, stamped with the config hash):
    ``household_profile.json``, ``residents.parquet``, ``worlds/<variant>.parquet``.
    Returns ``{name: path}``.
    """
    from pathlib import Path

    from .household import profile_document
    from .parquet_io import atomic_write_json, write_table

    out = Path(out_dir)
    h = config_hash(pw)
    paths: dict[str, Any] = {}
    doc = profile_document(pw.profile, pw.space, pw.priors)
    paths["household_profile"] = atomic_write_json(out / "household_profile.json", doc, schema="household_profile")
    paths["residents"] = write_table(resident_event_table(pw), out / "residents.parquet", schema="resident_event",
                                     tree="private", config_hash=h)
    for v in VARIANTS:
        paths[v] = write_table(world_event_table(pw, v), out / "worlds" / f"{v}.parquet", schema="world_event",
                               tree="private", config_hash=h, extra={"variant": v, "shift": pw.shift.kind})
    return paths
