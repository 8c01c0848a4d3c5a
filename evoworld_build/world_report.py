"""The world report: realized statistics, fairness of the paired worlds, learnability,
change-density heatmaps, trace grounding and behaviour-shift diagnostics.

Every number is recomputed from the generated event lists and stays (not taken from the
generator's own counters), with the counting rules of ``manifests/household/definitions.json``:

- region transition: change of region between consecutive stays of at least ``min_stay_s``;
- relocation: placed receptacle differs from the last placed one (carried is not one);
- within-region: source and destination receptacle in the same region;
- collision: an object placed into a slot that is occupied or conflicts with an occupied slot.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .household import REGIMES
from .worlds import DAY, HOUR, PairedWorlds, ShiftSpec, definitions, generate, region_transitions

# ----------------------------------------------------------------------------------------
# Per-world event geometry
# ----------------------------------------------------------------------------------------


def event_sources(pw: PairedWorlds, variant: str) -> tuple[np.ndarray, np.ndarray]:
    """(source receptacle per event (last placed, -1 never), relocation mask), both (E,)."""
    ev = pw.worlds[variant].events
    last = np.array([o.home_rec for o in pw.profile.objects], dtype=np.int64)
    src = np.empty(len(ev), dtype=np.int64)
    rel = np.zeros(len(ev), dtype=bool)
    for e in range(len(ev)):
        o, r = int(ev.obj[e]), int(ev.to_rec[e])
        src[e] = last[o]
        if r >= 0:
            rel[e] = r != last[o]
            last[o] = r
    return src, rel


def collisions(pw: PairedWorlds, variant: str) -> dict[str, int]:
    """Replay slot occupancy: placements into an occupied/conflicting slot, and at the end."""
    space = pw.space
    ev = pw.worlds[variant].events
    occ = np.full(len(space.slots), -1, dtype=np.int64)
    cur = np.array([o.home_slot for o in pw.profile.objects], dtype=np.int64)
    bad_initial = 0
    for o, s in enumerate(cur):
        if occ[s] >= 0 or (occ[space.conflicts[s]] >= 0).any():
            bad_initial += 1
        occ[s] = o
    bad = 0
    wrong_receptacle = 0
    for e in range(len(ev)):
        o, s, r = int(ev.obj[e]), int(ev.slot[e]), int(ev.to_rec[e])
        if cur[o] >= 0:
            occ[cur[o]] = -1
        if r < 0:
            cur[o] = -1
            continue
        if s < 0 or int(space.slot_rec[s]) != r or int(space.slot_size[s]) != pw.profile.objects[o].size:
            wrong_receptacle += 1
        if occ[s] >= 0 or (occ[space.conflicts[s]] >= 0).any():
            bad += 1
        occ[s] = o
        cur[o] = s
    terminal = 0
    placed = [int(s) for s in cur if s >= 0]
    for s in placed:
        others = occ[space.conflicts[s]]
        terminal += int((others >= 0).sum())
    return {"initial": bad_initial, "during": bad, "terminal": terminal // 2 + 0, "wrong_slot": wrong_receptacle}


def realized_stats(pw: PairedWorlds, variant: str = "routine") -> dict[str, Any]:
    """The paper's realized statistics plus moves per regime and per hour of day."""
    d = definitions()
    prof, space = pw.profile, pw.space
    ev = pw.worlds[variant].events
    src, rel = event_sources(pw, variant)
    regimes = np.array([o.regime for o in prof.objects])
    trans = region_transitions(pw.stays, float(d["min_stay_s"]))
    dst = np.maximum(ev.to_rec, 0)
    within = (space.rec_region[np.maximum(src, 0)] == space.rec_region[dst]) & rel
    all_hours = ((ev.t % DAY) // HOUR).astype(np.int64)
    per_regime = {}
    for r in REGIMES:
        n_obj = int((regimes == r).sum())
        m = rel & (regimes[ev.obj] == r) if len(ev) else np.zeros(0, dtype=bool)
        per_regime[r] = {"objects": n_obj, "relocations": int(m.sum()),
                         "per_object_day": round(float(m.sum()) / max(1, n_obj) / pw.days, 4),
                         "within_region_share": round(float(within[m].sum()) / max(1, int(m.sum())), 4),
                         "relocations_per_hour": np.bincount(all_hours[m], minlength=24).astype(int).tolist()}
    hours = all_hours[rel]
    n_pers = max(1, int((regimes == "personal").sum()))
    col = collisions(pw, variant)
    return {
        "variant": variant,
        "region_transitions_per_resident_day": round(float(trans.mean()) / pw.days, 4),
        "region_transitions_per_resident": [round(float(x) / pw.days, 4) for x in trans],
        "relocations_per_personal_object_day": round(per_regime["personal"]["relocations"] / n_pers / pw.days, 4),
        "within_region_share": round(float(within.sum()) / max(1, int(rel.sum())), 4),
        "relocations": int(rel.sum()),
        "state_changes": int(len(ev)),
        "terminal_collisions": col["terminal"],
        "collisions_during": col["during"],
        "collisions_initial": col["initial"],
        "slot_mismatches": col["wrong_slot"],
        "per_regime": per_regime,
        "relocations_per_hour": np.bincount(hours, minlength=24).astype(int).tolist(),
        "causes": dict(sorted(Counter(int(c) for c in ev.cause[rel]).items())) if len(ev) else {},
        "generator": pw.worlds[variant].stats,
    }


def target_check(stats: dict[str, Any]) -> dict[str, Any]:
    """Each paper target with the realized value, the relative error and a pass flag."""
    d = definitions()
    tol = float(d["target_tolerance"])
    out = {}
    for key, target in d["paper_targets"].items():
        got = stats[key]
        if target == 0:
            out[key] = {"target": target, "realized": got, "ok": got == 0}
        else:
            rel = (got - target) / target
            out[key] = {"target": target, "realized": got, "relative_error": round(rel, 4), "ok": abs(rel) <= tol}
    return out


# ----------------------------------------------------------------------------------------
# Fairness of the paired worlds
# ----------------------------------------------------------------------------------------


def _dwell_times(pw: PairedWorlds, variant: str) -> np.ndarray:
    """Seconds between consecutive state changes of the same object (placed dwell before the next change)."""
    ev = pw.worlds[variant].events
    out = []
    for o in range(len(pw.profile.objects)):
        t = ev.t[ev.obj == o]
        placed = ev.to_rec[ev.obj == o] >= 0
        if len(t) > 1:
            out.append(np.diff(t)[placed[:-1]])
    return np.concatenate(out) if out else np.zeros(0)


def visible_changes(pw: PairedWorlds, variant: str) -> np.ndarray:
    """(days*24/window,) number of objects whose placed receptacle differs between the start
    and the end of each window (the patrol-window proxy of 'visible changes')."""
    d = definitions()
    w = float(d["visible_change_window_s"])
    ev = pw.worlds[variant].events
    n_win = int(pw.days * DAY // w)
    home = np.array([o.home_rec for o in pw.profile.objects], dtype=np.int64)
    edges = np.arange(n_win + 1) * w
    counts = np.zeros(n_win, dtype=np.int64)
    for o in range(len(pw.profile.objects)):
        m = ev.obj == o
        t, r = ev.t[m], ev.to_rec[m]
        placed = r >= 0
        t, r = t[placed], r[placed]
        if not len(t):
            continue
        # placed receptacle at each window edge
        i = np.searchsorted(t, edges, side="right") - 1
        state = np.where(i >= 0, r[np.maximum(i, 0)], home[o])
        counts += (state[1:] != state[:-1]).astype(np.int64)
    return counts


def _ks(a: np.ndarray, b: np.ndarray) -> float:
    if not len(a) or not len(b):
        return float("nan")
    grid = np.sort(np.concatenate([a, b]))
    fa = np.searchsorted(np.sort(a), grid, side="right") / len(a)
    fb = np.searchsorted(np.sort(b), grid, side="right") / len(b)
    return float(np.abs(fa - fb).max())


def _rel(a: float, b: float) -> float:
    return float(abs(a - b) / max(abs(a), 1e-12))


def fairness(pw: PairedWorlds) -> dict[str, Any]:
    """Routine vs random: moves per object, destination multisets, dwell and visible changes."""
    d = definitions()
    tol = float(d["fairness_tolerance"])
    out: dict[str, Any] = {}
    per = {}
    for v in ("routine", "random"):
        ev = pw.worlds[v].events
        _, rel = event_sources(pw, v)
        n = len(pw.profile.objects)
        per[v] = {
            "moves": np.bincount(ev.obj[rel], minlength=n),
            "changes": np.bincount(ev.obj, minlength=n),
            "object_day": Counter(zip(ev.obj[rel].tolist(), (ev.t[rel] // DAY).astype(int).tolist(), strict=True)),
            "dest": [Counter(ev.to_rec[rel & (ev.obj == o)].tolist()) for o in range(n)],
            "dwell": _dwell_times(pw, v),
            # per-day totals: the time-of-day profile of changes is what the control removes,
            # their number per day is what it must keep
            "visible": visible_changes(pw, v).reshape(pw.days, -1).sum(axis=1),
        }
    a, b = per["routine"], per["random"]
    out["objects_with_equal_moves"] = int((a["moves"] == b["moves"]).sum())
    out["objects_with_equal_state_changes"] = int((a["changes"] == b["changes"]).sum())
    out["objects"] = len(pw.profile.objects)
    diff_days = sum(abs(a["object_day"][k] - b["object_day"].get(k, 0)) for k in a["object_day"]) + \
        sum(v for k, v in b["object_day"].items() if k not in a["object_day"])
    out["object_day_count_differences"] = int(diff_days)
    out["objects_with_equal_destination_multiset"] = int(sum(x == y for x, y in zip(a["dest"], b["dest"], strict=True)))
    out["destination_differences"] = int(sum(sum(((x - y) + (y - x)).values()) for x, y in zip(a["dest"], b["dest"], strict=True)))
    qs = np.linspace(0.1, 0.9, 9)
    for key in ("dwell", "visible"):
        xa, xb = a[key].astype(float), b[key].astype(float)
        med_a, med_b = float(np.median(xa)) if len(xa) else 0.0, float(np.median(xb)) if len(xb) else 0.0
        qa = np.quantile(xa, qs) if len(xa) else np.zeros(len(qs))
        qb = np.quantile(xb, qs) if len(xb) else np.zeros(len(qs))
        out[key] = {
            "routine_median": round(med_a, 3), "random_median": round(med_b, 3),
            "routine_mean": round(float(xa.mean()), 3) if len(xa) else 0.0,
            "random_mean": round(float(xb.mean()), 3) if len(xb) else 0.0,
            "routine_deciles": [round(float(x), 3) for x in qa], "random_deciles": [round(float(x), 3) for x in qb],
            "ks": round(_ks(xa, xb), 4),
        }
        out[key]["median_rel_diff"] = round(_rel(med_a, med_b), 4) if med_a else 0.0
        out[key]["mean_rel_diff"] = round(_rel(out[key]["routine_mean"], out[key]["random_mean"]), 4)
        # scale-free distance of the two distributions: mean absolute decile difference / mean routine decile
        out[key]["decile_rel_diff"] = round(float(np.abs(qa - qb).mean() / max(float(np.abs(qa).mean()), 1e-12)), 4)
        out[key]["ok"] = out[key]["decile_rel_diff"] <= tol and out[key]["mean_rel_diff"] <= tol
    out["ok"] = bool(out["objects_with_equal_moves"] == out["objects"]
                     and out["objects_with_equal_destination_multiset"] == out["objects"]
                     and out["dwell"]["ok"] and out["visible"]["ok"])
    out["random_control"] = pw.worlds["random"].stats
    return out


def occupancy(pw: PairedWorlds, variant: str, o: int) -> dict[int, float]:
    """Share of the horizon object ``o`` spends on each receptacle (-1: carried), from its
    initial placement (home) through every state change."""
    ev = pw.worlds[variant].events
    m = ev.obj == o
    t = np.concatenate([[0.0], ev.t[m], [pw.days * DAY]])
    states, inv = np.unique(np.concatenate([[pw.profile.objects[o].home_rec], ev.to_rec[m]]), return_inverse=True)
    share = np.bincount(inv, weights=np.diff(t)) / (pw.days * DAY)
    return dict(zip(states.tolist(), share.tolist(), strict=True))


def occupancy_distance(pw: PairedWorlds) -> dict[str, Any]:
    """How far the random control moves each object's marginal placement (the time share on
    each receptacle, which the paper's paired worlds hold fixed): total-variation distance
    between its routine and random occupancy, mean and worst object per regime."""
    d = definitions()
    limit = float(d["occupancy_tv_max"])
    per: dict[str, list[tuple[float, str]]] = {r: [] for r in REGIMES}
    for ob in pw.profile.objects:
        a, b = occupancy(pw, "routine", ob.index), occupancy(pw, "random", ob.index)
        tv = 0.5 * sum(abs(a.get(k, 0.0) - b.get(k, 0.0)) for k in set(a) | set(b))
        per[ob.regime].append((tv, ob.category))
    out: dict[str, Any] = {"limit": limit, "per_regime": {}}
    for r, rows in per.items():
        if not rows:
            continue
        worst = max(rows)
        out["per_regime"][r] = {"objects": len(rows), "mean_tv": round(float(np.mean([x for x, _ in rows])), 4),
                                "max_tv": round(worst[0], 4), "max_category": worst[1]}
    moving = [x for r, rows in per.items() if r != "stable" for x, _ in rows]
    out["mean_tv_moving"] = round(float(np.mean(moving)), 4) if moving else 0.0
    out["ok"] = out["mean_tv_moving"] <= limit
    return out


def hour_entropy_bits(per_hour: Sequence[int]) -> float | None:
    """Shannon entropy (bits) of a histogram of clock hours (1-h bins); None without events."""
    counts = np.asarray(per_hour, dtype=float)
    if counts.sum() == 0:
        return None
    p = counts[counts > 0] / counts.sum()
    return round(float(-(p * np.log2(p)).sum()), 4)


def time_banding(routine: Mapping[str, Any], random: Mapping[str, Any]) -> dict[str, Any]:
    """Are routine relocations banded in clock time? Entropy of relocation hours per regime in
    both worlds, from their :func:`realized_stats`. The random control spreads episodes
    uniformly over its window, so its entropy sits near log2(window hours); a routine world
    that knows the clock must sit clearly below it (research note section 8: HOMER+ routine
    3.56-3.64 bits against 4.17 for 18 uniform hours). ``ok`` compares the routine-regime
    objects, the ones the routine stages drive."""
    d = definitions()
    w0, w1 = (float(x) for x in d["random_window_h"])
    out: dict[str, Any] = {"uniform_window_bits": round(float(np.log2(w1 - w0)), 4),
                           "margin_bits": float(d["time_banding_margin_bits"])}
    for v, stats in (("routine", routine), ("random", random)):
        out[v] = {"all": hour_entropy_bits(stats["relocations_per_hour"]),
                  **{r: hour_entropy_bits(x["relocations_per_hour"]) for r, x in stats["per_regime"].items()}}
    a, b = out["routine"]["routine"], out["random"]["routine"]
    out["routine_objects_gap_bits"] = None if a is None or b is None else round(b - a, 4)
    out["ok"] = out["routine_objects_gap_bits"] is not None and out["routine_objects_gap_bits"] >= out["margin_bits"]
    return out


# ----------------------------------------------------------------------------------------
# Learnability
# ----------------------------------------------------------------------------------------


def state_grid(pw: PairedWorlds, variant: str) -> tuple[np.ndarray, np.ndarray]:
    """(objects, samples) receptacle index (-1 carried) on the learnability grid, and (samples,) times."""
    d = definitions()
    step = float(d["learnability_grid_s"])
    per_day = np.arange(6 * HOUR, 24 * HOUR, step)
    times = (np.arange(pw.days)[:, None] * DAY + per_day[None, :]).ravel()
    ev = pw.worlds[variant].events
    n = len(pw.profile.objects)
    grid = np.empty((n, len(times)), dtype=np.int64)
    for o in range(n):
        m = ev.obj == o
        t, r = ev.t[m], ev.to_rec[m]
        if not len(t):
            grid[o] = pw.profile.objects[o].home_rec
            continue
        i = np.searchsorted(t, times, side="right") - 1
        grid[o] = np.where(i >= 0, r[np.maximum(i, 0)], pw.profile.objects[o].home_rec)
    return grid, times


def learnability(pw: PairedWorlds, variant: str, objects: np.ndarray | None = None,
                 scope: str | None = None) -> dict[str, float]:
    """Time-of-day-conditioned frequency predictor vs plain object-frequency predictor.

    Both are fitted on the train days and scored on the test days (definitions.json) over
    the given objects (default: the regimes in ``learnability_regimes``). ``scope`` (default
    ``learnability_scope`` of the definitions): ``placed`` scores every sample where the
    object rests on a receptacle; ``changed`` fits and scores only samples whose placed
    receptacle differs from the one ``learnability_change_lag_s`` earlier (the research
    note's "accuracy on changed cells": where did it go, given that it moved?).
    """
    d = definitions()
    scope = scope or str(d["learnability_scope"])
    tr0, tr1 = d["train_days"]
    te0, te1 = d["test_days"]
    bin_s = float(d["learnability_hour_bin_h"]) * HOUR
    lag = int(round(float(d["learnability_change_lag_s"]) / float(d["learnability_grid_s"])))
    grid, times = state_grid(pw, variant)
    if objects is None:
        regs = set(d["learnability_regimes"])
        objects = np.array([o.index for o in pw.profile.objects if o.regime in regs], dtype=np.int64)
    day = (times // DAY).astype(np.int64)
    tbin = ((times % DAY) // bin_s).astype(np.int64)
    train = (day >= tr0) & (day <= tr1)
    test = (day >= te0) & (day <= te1)
    alpha = float(d["learnability_smoothing"])
    hit_tod = hit_freq = total = 0
    ll_tod = ll_freq = 0.0
    for o in objects:
        g = grid[o]
        use = g >= 0
        if scope == "changed":
            prev = np.concatenate([np.full(lag, -2), g[:-lag]])
            same_day = np.concatenate([np.zeros(lag, dtype=bool), day[lag:] == day[:-lag]])
            use &= (g != prev) & same_day
        fit = train & use
        keep = test & use
        if not fit.any() or not keep.any():
            continue
        # outcome space: the object's legal receptacles (a frequency model over them)
        support = np.array(sorted(set(pw.profile.objects[int(o)].legal) | set(np.unique(g[fit | keep]).tolist())))
        col = {int(v): k for k, v in enumerate(support)}
        gi = np.array([col[int(v)] for v in g[fit]])
        bins_fit = tbin[fit]
        freq = np.bincount(gi, minlength=len(support)).astype(float)
        tod = {int(b): np.bincount(gi[bins_fit == b], minlength=len(support)).astype(float) for b in np.unique(bins_fit)}
        p_freq = (freq + alpha) / (freq.sum() + alpha * len(support))
        gt = np.array([col[int(v)] for v in g[keep]])
        bt = tbin[keep]
        for b in np.unique(bt):
            m = bt == b
            c = tod.get(int(b))
            p_tod = p_freq if c is None else (c + alpha) / (c.sum() + alpha * len(support))
            ll_tod += float(np.log(p_tod[gt[m]]).sum())
            ll_freq += float(np.log(p_freq[gt[m]]).sum())
            pred = int(np.argmax(p_tod))
            hit_tod += int((gt[m] == pred).sum())
        hit_freq += int((gt == int(np.argmax(p_freq))).sum())
        total += len(gt)
    n = max(1, total)
    return {"scope": scope, "time_of_day": round(hit_tod / n, 4), "object_frequency": round(hit_freq / n, 4),
            "gain": round((hit_tod - hit_freq) / n, 4),
            "nll_time_of_day": round(-ll_tod / n, 4), "nll_object_frequency": round(-ll_freq / n, 4),
            "nll_gain": round((ll_tod - ll_freq) / n, 4), "samples": int(total), "objects": int(len(objects))}


# ----------------------------------------------------------------------------------------
# Heatmaps
# ----------------------------------------------------------------------------------------


def change_density(pw: PairedWorlds, variant: str) -> np.ndarray:
    """(days, 24) relocations per scene-day in each one-hour time-of-day bin."""
    ev = pw.worlds[variant].events
    _, rel = event_sources(pw, variant)
    out = np.zeros((pw.days, 24), dtype=np.int64)
    if len(ev):
        day = (ev.t[rel] // DAY).astype(np.int64)
        hour = ((ev.t[rel] % DAY) // HOUR).astype(np.int64)
        np.add.at(out, (day, hour), 1)
    return out


def write_heatmaps(pw: PairedWorlds, path: str | Path) -> Path:
    """PNG of the change density, routine vs random (the paper's paired-world figure)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .parquet_io import atomic_write_bytes

    mats = {v: change_density(pw, v) for v in ("routine", "random")}
    vmax = max(int(m.max()) for m in mats.values()) or 1
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8), sharey=True, constrained_layout=True)
    for ax, (v, m) in zip(axes, mats.items(), strict=True):
        im = ax.imshow(m, aspect="auto", origin="lower", cmap="viridis", vmin=0, vmax=vmax,
                       extent=(0, 24, 0, pw.days), interpolation="nearest")
        ax.set_title(f"{v} (mean {m.sum() / pw.days:.1f} relocations/day)")
        ax.set_xlabel("time of day (h)")
        ax.set_xticks(range(0, 25, 3))
    axes[0].set_ylabel("day")
    fig.colorbar(im, ax=axes, label="Change rate (relocations per scene-day per hour)")
    fig.suptitle(f"Temporal change density, {pw.profile.scene_id}")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


# ----------------------------------------------------------------------------------------
# Trace grounding
# ----------------------------------------------------------------------------------------


def generated_durations(pw: PairedWorlds) -> dict[str, np.ndarray]:
    """Activity durations (s) of the generated residents, per activity."""
    a = pw.activities
    dur = a.end - a.start
    return {str(act): dur[a.activity == act] for act in sorted(set(a.activity.tolist()))}


def grounding(pw: PairedWorlds, real: dict[str, np.ndarray], *, label: str) -> dict[str, Any]:
    """Per activity: KS distance between generated and real durations plus CDF quantiles."""
    gen = generated_durations(pw)
    qs = [0.1, 0.25, 0.5, 0.75, 0.9]
    rows = {}
    for act in sorted(set(gen) & set(real)):
        g, r = gen[act], real[act]
        if len(g) < 5 or len(r) < 5:
            continue
        rows[act] = {"ks": round(_ks(g, r), 4), "n_generated": int(len(g)), "n_real": int(len(r)),
                     "generated_quantiles_s": [round(float(x), 1) for x in np.quantile(g, qs)],
                     "real_quantiles_s": [round(float(x), 1) for x in np.quantile(r, qs)]}
    ks = [v["ks"] for v in rows.values()]
    return {"reference": label, "activities": rows, "median_ks": round(float(np.median(ks)), 4) if ks else None}


def aras_heldout_durations(days: tuple[int, int] = (25, 30)) -> tuple[dict[str, np.ndarray], str]:
    """ARAS activity segment durations of days [d0, d1] of both houses (the real trace)."""
    from . import config, sources

    root = config.sources_root() / "aras"
    out: dict[str, list[np.ndarray]] = {}
    files_used = []
    for house in ("House A", "House B"):
        files = [root / house / f"DAY_{k}.csv" for k in range(days[0], days[1] + 1)]
        files = [f for f in files if f.is_file()]
        if not files:
            continue
        files_used += [f"{house}/{f.name}" for f in files]
        t = sources.ingest_source("aras", root, files=files).table
        kind = np.asarray(t.column("event_kind").to_numpy(zero_copy_only=False))
        act = np.asarray(t.column("activity").to_numpy(zero_copy_only=False))
        dur = np.asarray(t.column("duration_s").to_numpy(zero_copy_only=False), dtype=float)
        m = (kind == "activity") & np.isfinite(dur)
        for a in sorted(set(act[m].tolist())):
            if a in (None, "other", "idle"):
                continue
            out.setdefault(a, []).append(dur[m & (act == a)])
    return {k: np.concatenate(v) for k, v in out.items()}, f"ARAS {', '.join(files_used)}"


def _aras_table(days: tuple[int, int]) -> tuple[Any, list[str]]:
    """ARAS source events of days [d0, d1] of both houses, concatenated (one table)."""
    import pyarrow as pa

    from . import config, sources

    root = config.sources_root() / "aras"
    tables, used = [], []
    for house in ("House A", "House B"):
        files = [root / house / f"DAY_{k}.csv" for k in range(days[0], days[1] + 1)]
        files = [f for f in files if f.is_file()]
        if files:
            tables.append(sources.ingest_source("aras", root, files=files).table)
            used += [f"{house}/{f.name}" for f in files]
    return (pa.concat_tables(tables) if tables else None), used


def grounding_holdout(pw: PairedWorlds, train_days: tuple[int, int] = (1, 24),
                      test_days: tuple[int, int] = (25, 30)) -> dict[str, Any]:
    """Trace grounding with a real hold-out: refit the ARAS-sourced priors on ARAS days
    ``train_days`` only (the sources stage's own fitters), regenerate the household's worlds
    with them, and compare activity durations with ARAS days ``test_days`` (KS per activity)."""
    from .household import HouseholdPriors
    from .priors import fit_priors

    train, train_files = _aras_table(train_days)
    test, test_files = _aras_table(test_days)
    if train is None or test is None:
        return {"reference": "ARAS absent", "activities": {}, "median_ks": None}
    fit = fit_priors({"aras": train}, {"aras": train_files})
    base = {"parameters": {}}
    # start from the generator's own document parameters, replace the ARAS ones with the train-only fit
    for p in pw.priors.params.values():
        base["parameters"][p.name] = {"value": p.value, "tag": p.tag, "provenance": p.provenance}
    refit = HouseholdPriors.from_document(fit.doc)
    aras_params = {n: p for n, p in refit.params.items() if p.origin == "priors_document" and "source=aras" in p.provenance}
    params = dict(pw.priors.params)
    params.update(aras_params)
    priors = HouseholdPriors(params, pw.priors.document_id)
    from .worlds import simulate_residents

    acts, _, _ = simulate_residents(pw.profile, pw.space, priors, root_seed=pw.root_seed, days=pw.days, shift=pw.shift)
    held = type("HeldOut", (), {"activities": acts})()
    kind = np.asarray(test.column("event_kind").to_numpy(zero_copy_only=False))
    act = np.asarray(test.column("activity").to_numpy(zero_copy_only=False))
    dur = np.asarray(test.column("duration_s").to_numpy(zero_copy_only=False), dtype=float)
    m = (kind == "activity") & np.isfinite(dur)
    real = {a: dur[m & (act == a)] for a in sorted(set(act[m].tolist())) if a not in (None, "other", "idle")}
    out = grounding(held, real, label=f"ARAS days {test_days[0]}-{test_days[1]} held out "
                                      f"(priors refit on days {train_days[0]}-{train_days[1]})")
    out["refit_parameters"] = sorted(aras_params)
    return out


# ----------------------------------------------------------------------------------------
# Behaviour shift
# ----------------------------------------------------------------------------------------


def shift_diagnostic(pw: PairedWorlds, kinds: tuple[str, ...] = ("phase", "return_delay", "destination", "combined"),
                     ) -> dict[str, Any]:
    """Regenerate the household under each behaviour shift (from the shift day) and score the
    time-of-day predictor fitted on the unshifted train days against the shifted test days."""
    out = {"none": learnability(pw, "routine")}
    for kind in kinds:
        shifted = generate(pw.profile, pw.space, pw.priors, root_seed=pw.root_seed, days=pw.days,
                           shift=ShiftSpec.from_definitions(kind))
        same_train = _same_prefix(pw, shifted, int(definitions()["shift_from_day"]))
        out[kind] = {**learnability(shifted, "routine"), "train_days_identical": same_train}
    return out


def _same_prefix(a: PairedWorlds, b: PairedWorlds, day: int) -> bool:
    ea, eb = a.worlds["routine"].events, b.worlds["routine"].events
    ma, mb = ea.t < (day - 1) * DAY, eb.t < (day - 1) * DAY
    return bool(ma.sum() == mb.sum() and np.array_equal(ea.t[ma], eb.t[mb]) and np.array_equal(ea.to_rec[ma], eb.to_rec[mb]))


# ----------------------------------------------------------------------------------------
# The whole report
# ----------------------------------------------------------------------------------------


def _nonstable(pw: PairedWorlds) -> np.ndarray:
    return np.array([o.index for o in pw.profile.objects if o.regime != "stable"], dtype=np.int64)


def build_report(pw: PairedWorlds, *, out_dir: str | Path | None = None, with_grounding: bool = False,
                 with_shift: bool = False) -> dict[str, Any]:
    """Everything above for one household; writes the heatmap PNG when ``out_dir`` is given."""
    routine = realized_stats(pw, "routine")
    random = realized_stats(pw, "random")
    report: dict[str, Any] = {
        "scene_id": pw.profile.scene_id, "household_id": pw.profile.household_id, "days": pw.days,
        "residents": len(pw.profile.residents), "objects": len(pw.profile.objects),
        "regimes": dict(sorted(Counter(o.regime for o in pw.profile.objects).items())),
        "definitions": {k: definitions()[k] for k in ("min_stay_s", "relocation_rule", "within_region_rule",
                                                      "personal_rate_rule", "episode_gap_s")},
        "routine": routine, "random": random,
        "static": realized_stats(pw, "static"),
        "targets": target_check(routine),
        "fairness": fairness(pw),
        "occupancy": occupancy_distance(pw),
        "time_banding": time_banding(routine, random),
        "learnability": {"routine": learnability(pw, "routine"), "random": learnability(pw, "random"),
                         "routine_all_nonstable": learnability(pw, "routine", _nonstable(pw)),
                         "random_all_nonstable": learnability(pw, "random", _nonstable(pw))},
        "parameters": pw.priors.rows(),
        "parameter_origins": pw.priors.origin_counts(),
        "exceptions": dict(sorted(Counter(x[2].split("_")[0] if x[2].startswith("skipped") else x[2]
                                          for x in pw.exceptions).items())),
    }
    if out_dir is not None:
        report["heatmap_png"] = str(write_heatmaps(pw, Path(out_dir) / "change_density_routine_vs_random.png"))
    if with_grounding:
        report["grounding"] = grounding_holdout(pw)
    if with_shift:
        report["behaviour_shift"] = shift_diagnostic(pw)
    return report


def format_report(rep: dict[str, Any]) -> str:
    """Human-readable summary (what ``evoworld world report`` prints)."""
    lines = [f"household {rep['household_id']} in {rep['scene_id']}: {rep['residents']} residents, "
             f"{rep['objects']} objects {rep['regimes']}, {rep['days']} days",
             f"counting rules: min stay {rep['definitions']['min_stay_s']:.0f} s; {rep['definitions']['relocation_rule']}; "
             f"{rep['definitions']['within_region_rule']}",
             "", f"{'statistic':44s} {'paper':>8s} {'routine':>9s} {'random':>9s} {'rel.err':>8s}  ok"]
    for key, t in rep["targets"].items():
        rnd = rep["random"][key]
        err = t.get("relative_error")
        lines.append(f"{key:44s} {t['target']:>8} {t['realized']:>9} {rnd:>9} "
                     f"{'' if err is None else f'{err:+.3f}':>8s}  {'yes' if t['ok'] else 'NO'}")
    lines.append(f"{'collisions during / initial / slot mismatches':44s} {'':>8s} "
                 f"{rep['routine']['collisions_during']:>3}/{rep['routine']['collisions_initial']}/{rep['routine']['slot_mismatches']}"
                 f"   {rep['random']['collisions_during']:>3}/{rep['random']['collisions_initial']}/{rep['random']['slot_mismatches']}")
    lines.append("")
    lines.append("moves per regime (relocations per object-day, within-region share): routine | random")
    for r in REGIMES:
        a, b = rep["routine"]["per_regime"][r], rep["random"]["per_regime"][r]
        lines.append(f"  {r:10s} {a['objects']:3d} objects  {a['per_object_day']:7.3f} {a['within_region_share']:.3f}"
                     f" | {b['per_object_day']:7.3f} {b['within_region_share']:.3f}")
    lines.append("relocations per hour (routine): " + " ".join(str(x) for x in rep["routine"]["relocations_per_hour"]))
    lines.append("relocations per hour (random):  " + " ".join(str(x) for x in rep["random"]["relocations_per_hour"]))
    f = rep["fairness"]
    lines += ["", f"paired-world fairness ({'ok' if f['ok'] else 'NOT ok'}): equal moves {f['objects_with_equal_moves']}/{f['objects']}, "
              f"equal destination multiset {f['objects_with_equal_destination_multiset']}/{f['objects']} "
              f"({f['destination_differences']} destinations differ), object-day count differences {f['object_day_count_differences']}"]
    for key, name in (("dwell", "dwell before next change (s)"), ("visible", "visible changes per day (1-h windows)")):
        x = f[key]
        lines.append(f"  {name}: median {x['routine_median']} vs {x['random_median']}, "
                     f"mean {x['routine_mean']} vs {x['random_mean']} ({x['mean_rel_diff']:.3f}), "
                     f"decile distance {x['decile_rel_diff']:.3f}, KS {x['ks']}  "
                     f"{'ok' if x['ok'] else 'NOT ok'}")
    rc = f.get("random_control", {})
    lines.append(f"  random control: {rc.get('dwell_classes', 1)} dwell classes, "
                 f"{rc.get('placements', 1)} placement passes, {rc.get('slot_swaps_total', 0)} swaps, "
                 f"{rc.get('reorders_total', 0)} reorders, {rc.get('end_repairs', 0)} end repairs, "
                 f"{rc.get('retimed_objects', 0)} objects re-timed, "
                 f"{rc.get('postponed_events', 0)} moves postponed ({rc.get('long_waits', 0)} over a day); "
                 f"unplaced at the horizon: {rc.get('dropped_at_horizon', 0)} changes of objects "
                 f"{rc.get('unplaced_objects', [])}")
    oc = rep["occupancy"]
    worst = ", ".join(f"{r} {x['mean_tv']:.3f} (worst {x['max_category']} {x['max_tv']:.2f})"
                      for r, x in oc["per_regime"].items())
    lines.append(f"  marginal placement (time share per receptacle, routine vs random total variation): moving objects "
                 f"{oc['mean_tv_moving']:.3f}, limit {oc['limit']}  {'ok' if oc['ok'] else 'NOT ok'}; {worst}")
    tb = rep["time_banding"]
    lines.append(f"time banding (entropy of relocation hours, bits; uniform over the random window "
                 f"{tb['uniform_window_bits']}): routine objects {tb['routine']['routine']} vs random "
                 f"{tb['random']['routine']} (gap {tb['routine_objects_gap_bits']}, needs >= {tb['margin_bits']})  "
                 f"{'ok' if tb['ok'] else 'NOT ok'}; all objects {tb['routine']['all']} vs {tb['random']['all']}")
    lr = rep["learnability"]
    lines.append(f"learnability (days 0-79 -> 85-89): routine time-of-day {lr['routine']['time_of_day']} vs "
                 f"frequency {lr['routine']['object_frequency']} (gain {lr['routine']['gain']:+.3f}); random "
                 f"{lr['random']['time_of_day']} vs {lr['random']['object_frequency']} (gain {lr['random']['gain']:+.3f})")
    if "grounding" in rep:
        g = rep["grounding"]
        lines.append(f"trace grounding vs {g['reference'][:80]}...: median KS {g['median_ks']}")
        for act, v in g["activities"].items():
            lines.append(f"  {act:18s} KS {v['ks']:.3f}  generated p50 {v['generated_quantiles_s'][2]:8.0f} s  "
                         f"real p50 {v['real_quantiles_s'][2]:8.0f} s  (n {v['n_generated']}/{v['n_real']})")
    if "behaviour_shift" in rep:
        lines.append("behaviour shift (time-of-day predictor from unshifted days 0-79, scored on shifted days 85-89):")
        for k, v in rep["behaviour_shift"].items():
            lines.append(f"  {k:13s} time-of-day {v['time_of_day']}  frequency {v['object_frequency']}  gain {v['gain']:+.3f}")
    lines.append("")
    lines.append(f"parameters ({rep['parameter_origins']}):")
    for p in rep["parameters"]:
        val = str(p["value"])
        val = val if len(val) <= 48 else val[:45] + "..."
        lines.append(f"  {p['name']:32s} {p['tag']:9s} {p['origin']:17s} {val}")
    if "heatmap_png" in rep:
        lines.append(f"heatmap: {rep['heatmap_png']}")
    return "\n".join(lines)
