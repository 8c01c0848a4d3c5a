"""Household priors fitted from the normalized source events, each with provenance and tag.

The priors document (``schemas/priors.schema.json``) is what the household generator
reads: one entry per parameter in :data:`PARAMETERS`, each with its value, unit, tag
(``measured`` from human data, ``simulated`` from HOMER+, ``derived``, or ``authored``),
status (``fitted`` or ``fallback``) and provenance (source, files, number of records,
method). A parameter whose source is absent, or has too few records, falls back to the
authored value in ``manifests/priors/authored.json`` and says why.

Fitting also records which normalized records each parameter used; the accounting
(:mod:`evoworld_build.accounting`) turns that into N_used (distinct records referenced by
at least one fitted parameter) and N_ref (total references, reuse allowed).

Fit settings (minimum records, the 900 s session gap, ...) are authored values read from
``manifests/priors/authored.json`` (``fit_settings``). Conventions: hours are local clock hours 0-23 of ``t_start``; durations are seconds;
weekday is Monday = 0; floats are rounded to 6 decimals so the document is byte-stable.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from .config import MANIFESTS_DIR
from .errors import ConfigError, describe

SCHEMA = "priors"
SCHEMA_ID = "urn:evoworld:schema:priors"
SCHEMA_VERSION = "1.0.0"
AUTHORED_PATH = MANIFESTS_DIR / "priors" / "authored.json"
#: Where ``evoworld sources accounting`` writes the fitted document by default.
DEFAULT_PRIORS = MANIFESTS_DIR / "priors" / "priors.json"
DIGITS = 6


def _fit_settings(path: Path = AUTHORED_PATH) -> dict[str, float]:
    """The authored fitting settings (``fit_settings`` of ``manifests/priors/authored.json``)."""
    try:
        table = json.loads(path.read_text(encoding="utf-8"))["fit_settings"]
        return {k: v["value"] for k, v in table.items()}
    except (OSError, KeyError, TypeError, json.JSONDecodeError) as exc:
        msg = describe("authored fit settings unreadable", file=path, expected='{"fit_settings": {name: {value}}}',
                       found=f"{type(exc).__name__}: {exc}", fix="restore the file from git")
        raise ConfigError(msg) from exc


_SETTINGS = _fit_settings()
#: Fewest usable records a parameter is fitted from (authored; see authored.json).
MIN_RECORDS = int(_SETTINGS["min_records"])
#: A gap longer than this ends a CASAS session and caps the dwell credited to a room.
SESSION_GAP_S = float(_SETTINGS["session_gap_s"])
#: A night's labelled sleep must reach this to count for the sleep anchors (not a nap).
NIGHT_SLEEP_MIN_S = float(_SETTINGS["night_sleep_min_s"])
#: Longest leave-home -> enter-home gap paired into one away episode.
AWAY_MAX_GAP_S = float(_SETTINGS["away_max_gap_s"])
IGNORED_ACTIVITIES = frozenset({"other", "idle"})


@dataclass
class Fit:
    """A fitted value and the row positions (in the source's event table) it used."""

    value: Any
    rows: np.ndarray
    method: str


@dataclass(frozen=True)
class ParamSpec:
    name: str
    source: str
    tag: str  # tag when fitted: measured (human data) or simulated (HOMER+)
    unit: str
    description: str
    fitter: Callable[[pd.DataFrame], Fit | None]


@dataclass
class PriorsFit:
    """The priors document and the per-parameter record usage behind it."""

    doc: dict
    usage: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # source -> param -> rows


# ------------------------------------------------------------------ statistics helpers

def _r(x: float) -> float:
    return round(float(x), DIGITS)


def rounded(obj: Any) -> Any:
    """Recursively round floats (and numpy scalars) for a byte-stable JSON document."""
    if isinstance(obj, dict):
        return {str(k): rounded(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [rounded(v) for v in obj]
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return _r(obj) if math.isfinite(obj) else None
    return obj


def lognormal(values: np.ndarray) -> dict:
    """MLE lognormal of positive values (s): mu, sigma in log units, median and quantiles."""
    v = np.asarray(values, dtype=float)
    v = v[v > 0]
    logs = np.log(v)
    return {"mu": _r(logs.mean()), "sigma": _r(logs.std()), "median": _r(np.median(v)),
            "p10": _r(np.quantile(v, 0.1)), "p90": _r(np.quantile(v, 0.9)), "n": int(v.size),
            # empirical deciles p10..p90, for CDF / KS checks of generated durations against the source
            "deciles": [_r(q) for q in np.quantile(v, np.linspace(0.1, 0.9, 9))]}


def hour_share(hours: np.ndarray, weights: np.ndarray | None = None) -> list[float]:
    """24-bin histogram of clock hours normalized to sum 1 (length 24)."""
    h = np.bincount(np.asarray(hours, dtype=int), weights=weights, minlength=24)[:24]
    total = h.sum()
    return [_r(x) for x in (h / total if total > 0 else h)]


def circular_hour(hours: np.ndarray) -> dict:
    """Circular mean and sd of clock hours (so 23 h and 1 h average to 0 h)."""
    ang = np.asarray(hours, dtype=float) / 24.0 * 2 * np.pi
    c, s = np.cos(ang).mean(), np.sin(ang).mean()
    r = min(max(math.hypot(c, s), 1e-12), 1.0)
    mean = (math.atan2(s, c) / (2 * np.pi) * 24.0) % 24.0
    sd = math.sqrt(-2 * math.log(r)) / (2 * np.pi) * 24.0
    return {"mean_h": _r(mean), "sd_h": _r(sd), "n": int(len(hours))}


def _hours(df: pd.DataFrame, col: str = "t_start") -> np.ndarray:
    t = df[col]
    return (t.dt.hour + t.dt.minute / 60.0 + t.dt.second / 3600.0).to_numpy()


def _rows(df: pd.DataFrame) -> np.ndarray:
    return df["_row"].to_numpy(dtype=np.int64)


def _normalized(counts: pd.Series) -> dict:
    total = counts.sum()
    return {str(k): _r(v / total) for k, v in sorted(counts.items())} if total else {}


def _transition_table(df: pd.DataFrame, group: list[str], label: str) -> tuple[dict, np.ndarray]:
    """P(next | current) of ``label`` within each group, in time order; self-loops kept out."""
    d = df.sort_values(group + ["t_start", "_row"])
    nxt = d.groupby(group, sort=False)[label].shift(-1)
    pairs = pd.DataFrame({"a": d[label], "b": nxt, "_row": d["_row"]}).dropna()
    pairs = pairs[pairs.a != pairs.b]
    table = {a: _normalized(g["b"].value_counts()) for a, g in pairs.groupby("a")}
    return table, pairs["_row"].to_numpy(dtype=np.int64)


# ------------------------------------------------------------------ fitters: CASAS

def _casas_room_events(df: pd.DataFrame) -> pd.DataFrame:
    """Sensor events with a room, and the dwell credited to that room until the next event."""
    d = df[(df.event_kind == "sensor") & df.room.notna() & (df.room != "other")]
    d = d.sort_values(["household", "t_start", "_row"])
    nxt = d.groupby("household")["t_start"].shift(-1)
    dwell = (nxt - d["t_start"]).dt.total_seconds().clip(upper=SESSION_GAP_S).fillna(0.0)
    return d.assign(_dwell=dwell.to_numpy())


def fit_room_hour_share(df: pd.DataFrame) -> Fit | None:
    d = _casas_room_events(df)
    if len(d) < MIN_RECORDS:
        return None
    hours = d.t_start.dt.hour.to_numpy()
    total = np.bincount(hours, weights=d._dwell.to_numpy(), minlength=24)
    value = {}
    for room, g in d.groupby("room"):
        h = np.bincount(g.t_start.dt.hour.to_numpy(), weights=g._dwell.to_numpy(), minlength=24)
        value[room] = [_r(x) for x in np.divide(h, total, out=np.zeros(24), where=total > 0)]
    return Fit(value, _rows(d), f"share of sensed dwell per room within each clock hour; dwell = time to the next "
                                f"event, capped at {SESSION_GAP_S:.0f} s")


def fit_room_weekday_hour_share(df: pd.DataFrame) -> Fit | None:
    d = _casas_room_events(df)
    d = d[d.weekday.notna()]
    if len(d) < MIN_RECORDS:
        return None
    value = {}
    for wd, gw in d.groupby("weekday"):
        total = np.bincount(gw.t_start.dt.hour.to_numpy(), weights=gw._dwell.to_numpy(), minlength=24)
        value[str(int(wd))] = {
            room: [_r(x) for x in np.divide(np.bincount(g.t_start.dt.hour.to_numpy(), weights=g._dwell.to_numpy(),
                                                        minlength=24), total, out=np.zeros(24), where=total > 0)]
            for room, g in gw.groupby("room")}
    return Fit(value, _rows(d), "as occupancy.room_hour_share, per weekday (Monday=0)")


def _sessions(df: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame] | None:
    """(one row per session with start, end, day, dur; the events used) or None."""
    d = df[df.session.notna() & df.event_kind.isin(["sensor", "occupancy"])]
    if len(d) < MIN_RECORDS:
        return None
    g = d.groupby(["household", "session"])
    return pd.DataFrame({"start": g.t_start.min(), "end": g.t_start.max(), "day": g.day_index.min()}).assign(
        dur=lambda x: (x.end - x.start).dt.total_seconds()), d


def fit_session_duration(df: pd.DataFrame) -> Fit | None:
    got = _sessions(df)
    if got is None:
        return None
    s, d = got
    return Fit(lognormal(s.dur.to_numpy()), _rows(d),
               f"lognormal MLE of session spans; sessions split at inactivity gaps > {SESSION_GAP_S:.0f} s")


def fit_sessions_per_day(df: pd.DataFrame) -> Fit | None:
    got = _sessions(df)
    if got is None or got[0].day.isna().all():
        return None
    s, d = got
    per_day = s.groupby([s.index.get_level_values(0), s.day]).size()
    return Fit({"mean": _r(per_day.mean()), "sd": _r(per_day.std(ddof=0)), "n_days": int(per_day.size)},
               _rows(d), "sessions starting per household-day")


def fit_sleep_anchors(df: pd.DataFrame) -> Fit | None:
    """Per night (split at noon): bedtime = first sleeping onset; wake = last wake-up onset, else last sleep end."""
    seg = df[(df.event_kind == "activity") & df.t_end.notna()]
    d = seg[seg.activity == "sleeping"]
    if len(d) < MIN_RECORDS:
        return None
    night = (d.t_start - pd.Timedelta(hours=12)).dt.floor("D")
    g = d.assign(_night=night).groupby(["household", "_night"])
    nights = pd.DataFrame({"bed": g.t_start.min(), "wake": g.t_end.max(), "asleep": g.duration_s.sum()})
    nights = nights[nights.asleep >= NIGHT_SLEEP_MIN_S]  # a night's sleep, not a nap
    if len(nights) < MIN_RECORDS:
        return None
    ups = seg[seg.activity == "waking_up"]
    up_night = (ups.t_start - pd.Timedelta(hours=12)).dt.floor("D")
    last_up = ups.assign(_night=up_night).groupby(["household", "_night"]).t_start.max()
    wake = last_up.reindex(nights.index).fillna(nights.wake)
    used = pd.concat([d, ups[up_night.isin(nights.index.get_level_values(1))]])
    nights = nights.assign(wake=wake.to_numpy())
    span = (nights.wake - nights.bed).dt.total_seconds().to_numpy()
    return Fit({"bedtime": circular_hour(_hours(nights, "bed")), "wake": circular_hour(_hours(nights, "wake")),
                "duration_s": lognormal(span), "n_nights": int(len(nights))}, _rows(used),
               "per night (split at noon): first sleeping onset; last wake-up onset (else last sleeping end); "
               "nights with enough labelled sleep")


def fit_away(df: pd.DataFrame) -> Fit | None:
    """Out-of-home episodes: leave-home label -> next enter-home label, or labelled away segments."""
    acts = df[(df.event_kind == "activity") & df.t_end.notna()]  # segments, not per-line labels
    durations, rows, onsets = [], [], []
    for hh, leave in acts[acts.activity == "leaving_home"].groupby("household"):
        enter = acts[(acts.household == hh) & (acts.activity == "entering_home")].sort_values("t_start")
        if enter.empty:
            continue
        t_leave = leave.t_end.fillna(leave.t_start).to_numpy()
        t_enter = enter.t_start.to_numpy()
        k = np.searchsorted(t_enter, t_leave)
        for i, j in enumerate(k):
            if j < len(t_enter) and (gap := (t_enter[j] - t_leave[i]) / np.timedelta64(1, "s")) <= AWAY_MAX_GAP_S:
                durations.append(gap)
                onsets.append(leave.t_start.iloc[i])
                rows += [int(leave._row.iloc[i]), int(enter._row.iloc[j])]
    if len(durations) < MIN_RECORDS:  # no leave/enter pairs: labelled away segments (ARAS 'Going Out')
        seg = acts[(acts.activity == "away") & (acts.duration_s > 0)]
        durations, onsets, rows = seg.duration_s.tolist(), seg.t_start.tolist(), seg._row.tolist()
        method = "labelled away segments"
    else:
        method = f"a leave-home label to the next enter-home label (<= {AWAY_MAX_GAP_S:.0f} s)"
    homes = set(df.household.to_numpy()[np.asarray(rows, dtype=np.int64)]) if rows else set()
    days = df[df.day_index.notna() & df.household.isin(homes)].groupby("household").day_index.nunique().sum()
    if len(durations) < MIN_RECORDS or not days:
        return None
    on = pd.Series(pd.to_datetime(onsets))
    return Fit({"episodes_per_day": _r(len(durations) / days), "onset_hour": circular_hour(
                    (on.dt.hour + on.dt.minute / 60.0).to_numpy()), "duration_s": lognormal(np.asarray(durations))},
               np.asarray(rows, dtype=np.int64),
               f"out-of-home episodes: {method}; per household-day of the homes with episodes; lognormal of "
               "time away")


# ------------------------------------------------------------------ fitters: ARAS / OPPORTUNITY

def _activities(df: pd.DataFrame) -> pd.DataFrame:
    """Labelled activity segments (instants, e.g. CASAS per-line labels, are not segments)."""
    return df[(df.event_kind == "activity") & df.activity.notna() & ~df.activity.isin(IGNORED_ACTIVITIES)
              & df.t_end.notna()]


def fit_activity_hour_profile(df: pd.DataFrame) -> Fit | None:
    d = _activities(df)
    if len(d) < MIN_RECORDS:
        return None
    value = {a: hour_share(g.t_start.dt.hour.to_numpy()) for a, g in d.groupby("activity")}
    return Fit(value, _rows(d), "share of each activity's onsets per clock hour")


def fit_activity_duration(df: pd.DataFrame) -> Fit | None:
    d = _activities(df)
    d = d[d.duration_s > 0]
    if len(d) < MIN_RECORDS:
        return None
    value = {a: lognormal(g.duration_s.to_numpy()) for a, g in d.groupby("activity") if len(g) >= 2}
    return Fit(value, _rows(d), "lognormal MLE of segment durations per activity (explicit-duration model)")


def fit_activity_episodes_per_day(df: pd.DataFrame) -> Fit | None:
    d = _activities(df)
    d = d[d.day_index.notna()]
    if len(d) < MIN_RECORDS:
        return None
    actor = d.actor.fillna(d.household)
    resident_days = d.assign(_a=actor).groupby(["household", "_a"]).day_index.nunique().sum()
    value = {a: _r(len(g) / resident_days) for a, g in d.groupby("activity")}
    return Fit(value, _rows(d), "segments per resident-day")


def fit_activity_successor(df: pd.DataFrame) -> Fit | None:
    d = _activities(df)
    if len(d) < MIN_RECORDS:
        return None
    table, rows = _transition_table(d.assign(_a=d.actor.fillna(d.household)), ["household", "_a"], "activity")
    return (Fit(table, rows, "bigram P(next activity | activity) per resident, self-repeats excluded")
            if len(rows) >= MIN_RECORDS else None)


def fit_activity_room_context(df: pd.DataFrame) -> Fit | None:
    """Rooms per activity: the segments' own room labels, else rooms of sensors firing during them."""
    d = _activities(df)
    labelled = d[d.room.notna() & (d.room != "other")]
    if len(labelled) >= MIN_RECORDS:
        w = labelled.duration_s.fillna(1.0)
        value = {a: _normalized(w[g.index].groupby(g.room).sum()) for a, g in labelled.groupby("activity")}
        return Fit(value, _rows(labelled), "duration-weighted share of rooms per activity")
    sensors = df[(df.event_kind.isin(["sensor", "object_state"])) & df.room.notna() & (df.room != "other")]
    seg = d[d.t_end.notna()]
    counts: dict[str, dict[str, int]] = {}
    rows: list[np.ndarray] = []
    for hh, s in sensors.groupby("household"):
        s = s.sort_values(["t_start", "_row"])
        times, room, srow = s.t_start.to_numpy(), s.room.to_numpy(), s._row.to_numpy()
        a = seg[seg.household == hh]
        lo = np.searchsorted(times, a.t_start.to_numpy(), side="left")
        hi = np.searchsorted(times, a.t_end.to_numpy(), side="right")
        for act, i, j, r in zip(a.activity.to_numpy(), lo, hi, a._row.to_numpy(), strict=True):
            if j > i:
                per = counts.setdefault(act, {})
                for rm in room[i:j]:
                    per[rm] = per.get(rm, 0) + 1
                rows.append(np.append(srow[i:j], r))
    if len(rows) < MIN_RECORDS:
        return None
    value = {a: _normalized(pd.Series(c)) for a, c in sorted(counts.items())}
    return Fit(value, np.concatenate(rows), "share of rooms of the sensor events firing during each activity's "
                                            "segments (segments carry no room of their own)")


def _overlap_s(a: np.ndarray, b: np.ndarray) -> float:
    """Total overlap (s) of two sets of [start, end] intervals (int64 us), each set disjoint."""
    a, b = a[np.argsort(a[:, 0])], b[np.argsort(b[:, 0])]
    i = j = 0
    total = 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i, 0], b[j, 0]), min(a[i, 1], b[j, 1])
        total += max(0, hi - lo)
        if a[i, 1] < b[j, 1]:
            i += 1
        else:
            j += 1
    return total / 1e6


def fit_co_activity(df: pd.DataFrame) -> Fit | None:
    """Share of time two residents of a home are in the same (non-idle) activity."""
    d = _activities(df)
    d = d[d.t_end.notna() & d.actor.notna()]
    by_household, by_activity, rows = {}, {}, []
    for hh, g in d.groupby("household"):
        actors = sorted(g.actor.unique())
        if len(actors) != 2:
            continue
        span = (g.t_end.max() - g.t_start.min()).total_seconds()
        same = 0.0
        for act, ga in g.groupby("activity"):
            iv = {a: ga[ga.actor == a][["t_start", "t_end"]].to_numpy().astype("datetime64[us]").astype(np.int64)
                  for a in actors}
            if all(len(v) for v in iv.values()):
                o = _overlap_s(iv[actors[0]], iv[actors[1]])
                same += o
                by_activity.setdefault(act, []).append(o / max(min(
                    ga[ga.actor == a].duration_s.sum() for a in actors), 1e-9))
        by_household[hh] = _r(same / span) if span > 0 else 0.0
        rows.append(_rows(g))
    if not rows:
        return None
    return Fit({"by_household": by_household,
                "by_activity": {a: _r(np.mean(v)) for a, v in sorted(by_activity.items())}},
               np.concatenate(rows), "two-resident homes: time both residents share an activity / recorded span; per "
                                     "activity: shared time / the smaller of the two residents' time in it")


def fit_fixture_openings(df: pd.DataFrame) -> Fit | None:
    d = df[(df.event_kind == "object_state") & (df.to_state.str.lower() == "open") & df.object_category.notna()]
    if len(d) < MIN_RECORDS:
        return None
    runs = df.groupby(["household", "session"], dropna=False).ngroups
    value = {c: _r(len(g) / runs) for c, g in d.groupby("object_category")}
    return Fit({"per_run": value, "n_runs": runs}, _rows(d), "openings (state -> open) per recording run")


# ------------------------------------------------------------------ fitters: HD-EPIC

def _tracks(df: pd.DataFrame) -> pd.DataFrame:
    return df[(df.event_kind == "object_move") & df.duration_s.notna()]


def fit_verb_frequency(df: pd.DataFrame) -> Fit | None:
    d = df[(df.event_kind == "object_interaction") & df.verb.notna() & df.object_category.notna()]
    if len(d) < MIN_RECORDS:
        return None
    value = {c: {"n": len(g), "verbs": _normalized(g.verb.value_counts())} for c, g in d.groupby("object_category")}
    return Fit(value, _rows(d), "share of narrated main-action verbs per object category")


def fit_hold_time(df: pd.DataFrame) -> Fit | None:
    d = _tracks(df)
    if len(d) < MIN_RECORDS:
        return None
    return Fit(lognormal(d.duration_s.to_numpy()), _rows(d), "lognormal MLE of pick-up -> put-down times")


def fit_tracks_per_hour(df: pd.DataFrame) -> Fit | None:
    d = _tracks(df)
    occ = df[(df.event_kind == "occupancy") & df.duration_s.notna()]
    occ = occ[occ.session.isin(set(d.session))]
    if len(d) < MIN_RECORDS or occ.duration_s.sum() <= 0:
        return None
    hours = occ.duration_s.sum() / 3600.0
    per = {p: _r(len(g) / (occ[occ.household == p].duration_s.sum() / 3600.0))
           for p, g in d.groupby("household") if occ[occ.household == p].duration_s.sum() > 0}
    return Fit({"rate": _r(len(d) / hours), "per_household": per, "hours": _r(hours)},
               np.concatenate([_rows(d), _rows(occ)]), "tracks / recorded kitchen hours (videos with tracks)")


def fit_repick_delay(df: pd.DataFrame) -> Fit | None:
    d = _tracks(df)
    d = d[d.object_instance.notna()].sort_values(["object_instance", "t_start", "_row"])
    nxt = d.groupby("object_instance").t_start.shift(-1)
    gap = (nxt - d.t_end).dt.total_seconds()
    ok = gap.notna() & (gap > 0)
    if ok.sum() < MIN_RECORDS:
        return None
    moves = d.groupby("object_instance").size()
    value = lognormal(gap[ok].to_numpy())
    value["tracks_per_object"] = _r(moves.mean())
    value["share_moved_once"] = _r((moves == 1).mean())
    return Fit(value, _rows(d), "put-down -> next pick-up of the same object instance; tracks per object")


def fit_fixture_transition(df: pd.DataFrame) -> Fit | None:
    d = _tracks(df)
    d = d[d.from_state.notna() & d.to_state.notna()]
    if len(d) < MIN_RECORDS:
        return None
    from adapters.hd_epic.adapter import fixture_type

    a, b = d.from_state.map(fixture_type), d.to_state.map(fixture_type)
    matrix = {t: _normalized(b[g.index].value_counts()) for t, g in d.groupby(a)}
    return Fit({"same_fixture_share": _r((d.from_state == d.to_state).mean()),
                "same_type_share": _r((a == b).mean()), "type_transition": matrix, "n": len(d)},
               _rows(d), "pick-up fixture -> put-down fixture of tracks whose masks have fixtures")


def fit_moved_category_share(df: pd.DataFrame) -> Fit | None:
    d = _tracks(df)
    d = d[d.object_category.notna() & (d.object_category != "other")]
    if len(d) < MIN_RECORDS:
        return None
    return Fit(_normalized(d.object_category.value_counts()), _rows(d), "share of pick-up/put-down tracks per category")


# ------------------------------------------------------------------ fitters: ParaHome

def fit_action_duration(df: pd.DataFrame) -> Fit | None:
    d = df[df.verb.notna() & df.duration_s.notna()]
    if len(d) < MIN_RECORDS:
        return None
    value = {}
    for v, g in d.groupby("verb"):
        x = g.duration_s.to_numpy()
        value[v] = {"median": _r(np.median(x)), "p10": _r(np.quantile(x, 0.1)), "p90": _r(np.quantile(x, 0.9)),
                    "n": int(x.size)}
    return Fit(value, _rows(d), "quantiles of annotated interval lengths per action verb (30 fps assumed)")


def fit_displacement(df: pd.DataFrame) -> Fit | None:
    d = df[(df.event_kind == "object_move") & df.displacement_m.notna() & (df.displacement_m > 0)]
    if len(d) < MIN_RECORDS:
        return None
    return Fit(lognormal(d.displacement_m.to_numpy()), _rows(d),
               "lognormal MLE of straight-line displacement of moved objects between interval ends (m)")


# ------------------------------------------------------------------ fitters: HOMER+

def _homer_activities(df: pd.DataFrame) -> pd.DataFrame:
    return df[(df.event_kind == "activity") & df.activity_raw.notna()]


def fit_activity_order(df: pd.DataFrame) -> Fit | None:
    d = _homer_activities(df)
    if len(d) < MIN_RECORDS:
        return None
    table, rows = _transition_table(d, ["dataset", "household", "session"], "activity_raw")
    first = d.sort_values(["t_start", "_row"]).groupby(["dataset", "household", "session"]).activity_raw.first()
    vocab = {raw: term for raw, term in sorted(set(zip(d.activity_raw, d.activity.fillna("other"), strict=True)))}
    return Fit({"successor": table, "first": _normalized(first.value_counts()),
                "n_days": int(first.size), "to_vocabulary": vocab}, np.union1d(rows, _rows(d)),
               "P(next activity | activity) and first-activity shares over simulated days (raw HOMER names)")


def fit_activity_precedence(df: pd.DataFrame) -> Fit | None:
    d = _homer_activities(df)
    if len(d) < MIN_RECORDS:
        return None
    first = d.groupby(["dataset", "household", "session", "activity_raw"]).t_start.min().reset_index()
    before: dict[str, dict[str, list[int]]] = {}
    for _, day in first.groupby(["dataset", "household", "session"]):
        t = dict(zip(day.activity_raw, day.t_start, strict=True))
        for a in t:
            for b in t:
                if a != b:
                    before.setdefault(a, {}).setdefault(b, []).append(int(t[a] < t[b]))
    value = {a: {b: _r(np.mean(v)) for b, v in sorted(bs.items())} for a, bs in sorted(before.items())}
    return Fit(value, _rows(d), "P(first a precedes first b | both occur that day)")


def fit_terminal_state(df: pd.DataFrame) -> Fit | None:
    d = df[(df.verb == "day_terminal") & df.object_raw.notna()]
    if len(d) < MIN_RECORDS:
        return None
    value = {o: {"end": _normalized(g.to_state.value_counts()), "moved_share": _r((g.from_state != g.to_state).mean())}
             for o, g in d.groupby("object_raw")}
    return Fit({"by_object": value, "moved_share": _r((d.from_state != d.to_state).mean()), "n": len(d)},
               _rows(d), "end-of-day parent class per object class, and share ending away from the start parent")


def fit_routine_moves(df: pd.DataFrame) -> Fit | None:
    d = df[(df.event_kind == "object_move") & df.object_raw.notna()]
    exact = d[d.verb != "parent_change"]  # the 10-minute grid hides quick moves: use it only alone
    d = exact if len(exact) >= MIN_RECORDS else d
    if len(d) < MIN_RECORDS:
        return None
    days = d.groupby(["dataset", "household", "session"]).ngroups
    per_obj = d.groupby("object_raw").size() / days
    return Fit({"moves_per_day": _r(len(d) / days), "per_object_class": {k: _r(v) for k, v in per_obj.items()},
                "n_days": days}, _rows(d), "simulated object moves per day (exact script moves when present, "
                                           "else 10-minute parent changes), and per object class")


#: The parameters, in document order. Source = the adapter whose events fit it.
PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("occupancy.room_hour_share", "casas", "measured", "share",
              "For each room, the share of sensed in-home dwell within each clock hour (24 values per room).",
              fit_room_hour_share),
    ParamSpec("occupancy.room_weekday_hour_share", "casas", "measured", "share",
              "occupancy.room_hour_share per weekday (keys '0'..'6', Monday=0).", fit_room_weekday_hour_share),
    ParamSpec("occupancy.session_duration_s", "casas", "measured", "s",
              "Lognormal of activity-session spans (sessions split at inactivity gaps > 900 s).", fit_session_duration),
    ParamSpec("occupancy.sessions_per_day", "casas", "measured", "1/day",
              "Activity sessions per household-day (mean, sd).", fit_sessions_per_day),
    ParamSpec("schedule.sleep_anchors", "casas", "measured", "h",
              "Bedtime and wake clock hours (circular mean/sd) and night-sleep duration lognormal.", fit_sleep_anchors),
    ParamSpec("schedule.away", "casas", "measured", "1/day",
              "Out-of-home episodes per day, onset hour and duration lognormal.", fit_away),
    ParamSpec("activity.hour_profile", "aras", "measured", "share",
              "Per activity, the share of its onsets in each clock hour (start propensity h_a).",
              fit_activity_hour_profile),
    ParamSpec("activity.duration_s", "aras", "measured", "s",
              "Per activity, lognormal of segment durations (mu, sigma in log-seconds).", fit_activity_duration),
    ParamSpec("activity.episodes_per_day", "aras", "measured", "1/day",
              "Per activity, segments per resident-day.", fit_activity_episodes_per_day),
    ParamSpec("activity.successor", "aras", "measured", "probability",
              "Per activity, P(next activity) over resident sequences (self-repeats excluded).",
              fit_activity_successor),
    ParamSpec("activity.room_context", "aras", "measured", "share",
              "Per activity, duration-weighted share of the rooms it happens in.", fit_activity_room_context),
    ParamSpec("activity.co_activity", "aras", "measured", "share",
              "Two-resident coupling: share of time both residents are in the same activity (per home), and per "
              "activity the share of the smaller resident time spent in it together.", fit_co_activity),
    ParamSpec("activity.room_context_opportunity", "opportunity", "measured", "share",
              "Per activity, share of rooms in the OPPORTUNITY recordings (a cross-check of the ARAS context).",
              fit_activity_room_context),
    ParamSpec("activity.duration_s_opportunity", "opportunity", "measured", "s",
              "Per activity, lognormal of OPPORTUNITY segment durations.", fit_activity_duration),
    ParamSpec("fixture.openings_per_run", "opportunity", "measured", "1/run",
              "Per fixture category, openings (state change to open) per recording run.", fit_fixture_openings),
    ParamSpec("object_action.verb_frequency", "hd_epic", "measured", "share",
              "Per object category, the share of narrated verbs acting on it.", fit_verb_frequency),
    ParamSpec("handling.hold_time_s", "hd_epic", "measured", "s",
              "Lognormal of pick-up -> put-down (carried) time.", fit_hold_time),
    ParamSpec("handling.tracks_per_hour", "hd_epic", "measured", "1/h",
              "Pick-up/put-down tracks per recorded kitchen hour (overall and per participant).", fit_tracks_per_hour),
    ParamSpec("handling.repick_delay_s", "hd_epic", "measured", "s",
              "Lognormal of put-down -> next pick-up of the same object; tracks per object.", fit_repick_delay),
    ParamSpec("handling.fixture_transition", "hd_epic", "measured", "share",
              "Same-fixture and same-fixture-type shares of put-downs, and P(put-down type | pick-up type).",
              fit_fixture_transition),
    ParamSpec("handling.moved_category_share", "hd_epic", "measured", "share",
              "Share of pick-up/put-down tracks per object category.", fit_moved_category_share),
    ParamSpec("transition.action_duration_s", "parahome", "measured", "s",
              "Per action verb (open, close, sit, take_out, ...), quantiles of its duration.", fit_action_duration),
    ParamSpec("displacement.move_m", "parahome", "measured", "m",
              "Lognormal of the straight-line displacement of a moved object.", fit_displacement),
    ParamSpec("order.activity_order", "homer", "simulated", "probability",
              "Simulated daily activity order: P(next activity | activity) and first-activity shares.",
              fit_activity_order),
    ParamSpec("order.precedence", "homer", "simulated", "probability",
              "P(activity a first occurs before activity b | both occur that day), simulated days.",
              fit_activity_precedence),
    ParamSpec("terminal.end_state", "homer", "simulated", "share",
              "Per object class, end-of-day parent class shares and the share ending away from its start.",
              fit_terminal_state),
    ParamSpec("routine.moves_per_day", "homer", "simulated", "1/day",
              "Simulated object moves per day, overall and per object class.", fit_routine_moves),
)


def authored_values(path: Path = AUTHORED_PATH) -> dict:
    """The authored fallback values (``manifests/priors/authored.json``), checked for coverage."""
    from .parquet_io import read_json

    doc = read_json(path)
    params = doc.get("parameters", {})
    missing = [p.name for p in PARAMETERS if p.name not in params]
    if missing:
        msg = describe("authored priors lack fallback values", file=path, expected="one entry per parameter",
                       found=f"missing {missing}", fix="add them (each with value, unit, note)")
        raise ConfigError(msg)
    return params


def _frame(table: pa.Table) -> pd.DataFrame:
    df = table.to_pandas(timestamp_as_object=False)
    return df.assign(_row=np.arange(len(df), dtype=np.int64))


def fit_priors(tables: dict[str, pa.Table | None], files: dict[str, list[str]] | None = None,
               authored_path: Path = AUTHORED_PATH) -> PriorsFit:
    """Fit every parameter of :data:`PARAMETERS` from the sources' event tables.

    Parameters
    ----------
    tables
        Source name -> ``source_event`` table (rows in ingest order), or None when absent.
    files
        Source name -> input files read (relative paths), for the document's source list.
    """
    authored = authored_values(authored_path)
    frames = {s: _frame(t) for s, t in tables.items() if t is not None}
    files = files or {}
    params: dict[str, dict] = {}
    usage: dict[str, dict[str, np.ndarray]] = {}
    for spec in PARAMETERS:
        df = frames.get(spec.source)
        fit = spec.fitter(df) if df is not None and len(df) else None
        if fit is None:
            reason = (f"source '{spec.source}' absent" if spec.source not in frames
                      else f"fewer than {MIN_RECORDS} usable records in source '{spec.source}'")
            entry = authored[spec.name]
            params[spec.name] = {
                "description": spec.description, "unit": spec.unit, "tag": "authored", "status": "fallback",
                "source": spec.source, "value": entry["value"],
                "provenance": {"source": "manifests/priors/authored.json", "files": [], "n_records": 0,
                               "method": entry.get("note", "authored"), "fallback_reason": reason}}
            continue
        rows = np.unique(fit.rows)
        used_files = sorted(set(df.prov_file.to_numpy()[rows])) if len(rows) else []
        usage.setdefault(spec.source, {})[spec.name] = rows
        params[spec.name] = {
            "description": spec.description, "unit": spec.unit, "tag": spec.tag, "status": "fitted",
            "source": spec.source, "value": fit.value,
            "provenance": {"source": spec.source, "files": used_files, "n_records": int(len(rows)),
                           "method": fit.method, "fallback_reason": None}}
    doc = {
        "schema": SCHEMA_ID, "schema_version": SCHEMA_VERSION,
        "conventions": {"hour": "clock hour 0-23 of the event start (local, synthetic or simulated clock)",
                        "weekday": "Monday=0", "duration": "seconds", "lognormal": "mu, sigma of log(value)",
                        "rounding_decimals": DIGITS, "min_records": MIN_RECORDS,
                        "session_gap_s": SESSION_GAP_S, "night_sleep_min_s": NIGHT_SLEEP_MIN_S,
                        "away_max_gap_s": AWAY_MAX_GAP_S},
        "sources": {s: {"status": "present" if s in frames else "absent",
                        "n_events": int(len(frames[s])) if s in frames else 0,
                        "files": sorted(files.get(s, []))}
                    for s in sorted({p.source for p in PARAMETERS} | set(tables))},
        "parameters": params,
    }
    return PriorsFit(rounded(doc), usage)


def write_priors(fit: PriorsFit, path: Path) -> Path:
    """Write the priors document atomically as canonical JSON, validated against its schema."""
    from .parquet_io import atomic_write_json

    return atomic_write_json(path, fit.doc, schema=SCHEMA)


def load_priors(path: Path = DEFAULT_PRIORS) -> dict:
    """Read and validate a priors document (what the household generator calls)."""
    from .parquet_io import read_json

    return read_json(path, schema=SCHEMA)


def parameter(doc: dict, name: str) -> Any:
    """The value of one parameter of a priors document, with a clear error when missing."""
    try:
        return doc["parameters"][name]["value"]
    except KeyError as exc:
        msg = describe("priors document lacks a parameter", field=name,
                       expected=[p.name for p in PARAMETERS], fix="refit the priors with this version")
        raise ConfigError(msg) from exc
