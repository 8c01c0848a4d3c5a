"""Behavioural audits of generated households (paper B.1 and B.4).

Each check returns an ``audit_result`` row (family ``behaviour``): personal objects do not
simply track their owners; actor or activity identity does not predict irregular
destinations beyond affordance; the mobility-type rule with thresholds frozen on training
days recovers the intended regime on later days; every regime spans several categories,
instances and scenes, and no category alone reveals a regime. Thresholds and bounds are in
``manifests/household/definitions.json``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from evoworld_build import seeding
from evoworld_build.household import REGIMES
from evoworld_build.world_report import event_sources, state_grid
from evoworld_build.worlds import DAY, OUTSIDE, PairedWorlds, _Locator, definitions

FAMILY = "behaviour"


def _row(check: str, passed: bool, value: float | None, threshold: float | None, detail: str,
         extra: Any = None) -> dict[str, Any]:
    """One ``audit_result`` row; structured extras go into ``detail`` as JSON."""
    import json

    if extra is not None:
        detail = f"{detail} | {json.dumps(extra, sort_keys=True, default=str)}"
    return {"episode_id": None, "family": FAMILY, "check": check, "passed": bool(passed),
            "value": None if value is None else float(value), "threshold": None if threshold is None else float(threshold),
            "detail": detail, "action": None if passed else "fix_generator_rules"}


# --- personal objects do not track their owners ------------------------------------------


def personal_owner_tracking(pw: PairedWorlds, variant: str = "routine") -> list[dict[str, Any]]:
    """Co-location of personal objects with their owner, carried share, and whether the
    owner's region predicts the object's region better than the object's habit spot does."""
    d = definitions()
    grid, times = state_grid(pw, variant)
    loc = _Locator(pw.stays, len(pw.profile.residents))
    region = pw.space.rec_region
    personal = [o for o in pw.profile.objects if o.regime == "personal" and o.owner is not None]
    if not personal:
        return [_row("personal_not_owner_tracking", True, None, None, "no personal objects")]
    coloc, carried, own_acc, habit_acc = [], [], [], []
    for o in personal:
        g = grid[o.index]
        owner_reg = np.array([loc.at(o.owner, float(t))[0] for t in times])
        home = owner_reg != OUTSIDE
        placed = g >= 0
        obj_reg = np.where(placed, region[np.maximum(g, 0)], -2)
        m = placed & home
        coloc.append(float((obj_reg[m] == owner_reg[m]).mean()) if m.any() else 0.0)
        carried.append(float((~placed).mean()))
        primary = int(region[o.habit[0]])
        own_acc.append(float((obj_reg[m] == owner_reg[m]).mean()) if m.any() else 0.0)
        habit_acc.append(float((obj_reg[m] == primary).mean()) if m.any() else 0.0)
    c_max, k_max = float(d["audit_owner_colocation_max"]), float(d["audit_carried_share_max"])
    mc, mk = float(np.mean(coloc)), float(np.mean(carried))
    return [
        _row("personal_owner_colocation", mc <= c_max, round(mc, 4), c_max,
             f"mean share of placed, owner-at-home time that a personal object is in its owner's region ({len(personal)} objects)"),
        _row("personal_carried_share", mk <= k_max, round(mk, 4), k_max, "mean share of time a personal object is carried"),
        _row("personal_owner_region_vs_habit", float(np.mean(own_acc)) <= float(np.mean(habit_acc)) + 0.05,
             round(float(np.mean(own_acc)), 4), round(float(np.mean(habit_acc)) + 0.05, 4),
             "accuracy of the owner's current region as a predictor of the object's region; threshold = accuracy "
             "of the primary habit spot's region + 0.05"),
    ]


# --- irregular destinations: affordance only ---------------------------------------------


def _mi(x: np.ndarray, y: np.ndarray) -> float:
    """Mutual information (bits) of two label arrays."""
    if not len(x):
        return 0.0
    _, xi = np.unique(x, return_inverse=True)
    _, yi = np.unique(y, return_inverse=True)
    joint = np.zeros((xi.max() + 1, yi.max() + 1))
    np.add.at(joint, (xi, yi), 1)
    p = joint / joint.sum()
    px, py = p.sum(1, keepdims=True), p.sum(0, keepdims=True)
    nz = p > 0
    return float((p[nz] * np.log2(p[nz] / (px @ py)[nz])).sum())


def irregular_independence(pw: PairedWorlds, variant: str = "routine") -> list[dict[str, Any]]:
    """MI(actor; destination) and MI(activity; destination) of irregular relocations against
    a permutation null of the same labels (destinations stay affordance-weighted)."""
    d = definitions()
    ev = pw.worlds[variant].events
    _, rel = event_sources(pw, variant)
    irr = np.array([o.regime == "irregular" for o in pw.profile.objects])
    m = rel & irr[ev.obj] if len(ev) else np.zeros(0, dtype=bool)
    rows = []
    n_perm, q = int(d["audit_mi_permutations"]), float(d["audit_mi_quantile"])
    for name, labels in (("actor", ev.actor), ("activity", ev.activity)):
        lab = np.asarray([str(x) for x in labels[m]])
        dest = ev.to_rec[m]
        if len(dest) < 10 or len(set(lab.tolist())) < 2:
            rows.append(_row(f"irregular_{name}_independence", True, None, None,
                             f"{len(dest)} irregular relocations with {len(set(lab.tolist()))} distinct {name}s: nothing to predict"))
            continue
        # the null keeps each object's destinations (affordance) and permutes labels within object
        g = seeding.rng(pw.root_seed, pw.profile.scene_id, variant, 0, "audit-irregular", name)
        obs = _mi(lab, dest)
        objs = ev.obj[m]
        null = np.empty(n_perm)
        for k in range(n_perm):
            perm = lab.copy()
            for o in np.unique(objs):
                idx = np.flatnonzero(objs == o)
                perm[idx] = lab[idx][g.permutation(len(idx))]
            null[k] = _mi(perm, dest)
        bound = float(np.quantile(null, q))
        rows.append(_row(f"irregular_{name}_independence", obs <= bound, round(obs, 5), round(bound, 5),
                         f"MI({name}; destination) over {len(dest)} irregular relocations vs the {q:.2f} quantile of "
                         f"{n_perm} within-object permutations"))
    return rows


# --- the mobility-type rule ----------------------------------------------------------------


def _activity_lock(pw: PairedWorlds, variant: str, sel: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Per object: share of its selected relocations made within ``tol`` s of a start or end
    of an activity of the acting resident, and the share expected by chance for moves by the
    same residents at uniform times (the part of that resident's horizon covered by the
    +/- ``tol`` windows around its activity boundaries). Moves without an actor count as
    unlocked."""
    ev = pw.worlds[variant].events
    a = pw.activities
    n = len(pw.profile.objects)
    horizon = pw.days * DAY
    hit = np.zeros(len(ev), dtype=bool)
    chance = np.zeros(len(ev))
    for r in range(len(pw.profile.residents)):
        b = np.unique(np.concatenate([a.start[a.resident == r], a.end[a.resident == r]]))
        m = sel & (ev.actor == r)
        if not len(b) or not m.any():
            continue
        t = ev.t[m]
        i = np.searchsorted(b, t)
        d = np.minimum(np.abs(t - b[np.clip(i - 1, 0, len(b) - 1)]), np.abs(b[np.clip(i, 0, len(b) - 1)] - t))
        hit[m] = d <= tol
        # measure of the union of the boundary windows (neighbouring windows overlap)
        covered = float(np.minimum(np.diff(b), 2 * tol).sum() + 2 * tol)
        chance[m] = min(1.0, covered / horizon)
    share = np.zeros(n)
    base = np.zeros(n)
    for o in range(n):
        m = sel & (ev.obj == o)
        if m.any():
            share[o] = float(hit[m].mean())
            base[o] = float(chance[m].mean())
    return share, base


def mobility_features(pw: PairedWorlds, variant: str, days: tuple[int, int],
                      ref_days: tuple[int, int] | None = None) -> dict[str, np.ndarray]:
    """Per object over ``days`` (inclusive), from the realized trajectory only:

    - ``r_move``: relocations per day;
    - ``G_act``: activity locking gain = share of relocations made at a start or end of an
      activity of the acting resident (within ``audit_activity_lock_s``) minus the share
      expected by chance for the same residents (routine chain steps happen at activity
      boundaries; personal drops, delayed returns and irregular moves mostly do not);
    - ``C_habit``: share of relocations onto the object's two most used destinations.

    The top destinations are learned on ``ref_days`` (default: ``days`` itself), so that
    features of a short evaluation window are not inflated by few samples.

    ``G_act`` deliberately does not condition the destination on the receptacle left: any
    object shuttling between two spots (a bag between its hook and the hall) has its next
    destination fixed by where it is, whatever the activity, which made destination-mode
    gains as high for two-spot personal objects as for routine chains.
    """
    d = definitions()
    ev = pw.worlds[variant].events
    _, rel = event_sources(pw, variant)
    n = len(pw.profile.objects)
    day = (ev.t // DAY).astype(np.int64)
    sel = rel & (day >= days[0]) & (day <= days[1])
    ref = sel if ref_days is None else rel & (day >= ref_days[0]) & (day <= ref_days[1])
    span = days[1] - days[0] + 1
    r_move = np.bincount(ev.obj[sel], minlength=n) / span
    share, chance = _activity_lock(pw, variant, sel, float(d["audit_activity_lock_s"]))
    g_act = np.where(r_move > 0, share - chance, 0.0)
    c_habit = np.zeros(n)
    for o in range(n):
        mo, mr = sel & (ev.obj == o), ref & (ev.obj == o)
        if mr.sum() < 3 or not mo.any():
            continue
        cnt = Counter(ev.to_rec[mr].tolist())
        top2 = set(sorted(cnt, key=lambda k: (-cnt[k], k))[:2])
        c_habit[o] = float(np.isin(ev.to_rec[mo], list(top2)).mean())
    return {"r_move": r_move, "G_act": g_act, "C_habit": c_habit}


def _best_threshold(x: np.ndarray, pos: np.ndarray, below: bool = False) -> float:
    """Threshold on x maximising balanced accuracy of pos (x >= t, or x < t with below)."""
    cands = np.unique(np.concatenate([x, [x.min() - 1e-9, x.max() + 1e-9]]))
    best, best_t = -1.0, float(cands[0])
    for i in range(len(cands) - 1):
        t = float((cands[i] + cands[i + 1]) / 2)
        pred = x < t if below else x >= t
        tpr = (pred & pos).sum() / max(1, pos.sum())
        tnr = (~pred & ~pos).sum() / max(1, (~pos).sum())
        if (tpr + tnr) / 2 > best:
            best, best_t = (tpr + tnr) / 2, t
    return best_t


def apply_rule(f: dict[str, np.ndarray], th: dict[str, float]) -> np.ndarray:
    """The frozen rule of paper B.4: stable, else activity (routine), else personal, else irregular."""
    out = np.full(len(f["r_move"]), "irregular", dtype=object)
    habit = f["C_habit"] >= th["tau_habit"]
    act = f["G_act"] >= th["tau_act"]
    out[habit] = "personal"
    out[act] = "routine"
    out[f["r_move"] < th["tau_move"]] = "stable"
    return out


def _train_windows(tr: tuple[int, int], length: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """(feature window, reference window) pairs inside the train days: consecutive windows of
    the evaluation window's length over the second half of the train days, each with the
    train days before it as reference (as the evaluation window has all train days)."""
    half = (int(tr[0]) + int(tr[1])) // 2
    out = []
    start = half + 1
    while start + length - 1 <= int(tr[1]):
        out.append(((start, start + length - 1), (int(tr[0]), start - 1)))
        start += length
    return out or [((half + 1, int(tr[1])), (int(tr[0]), half))]


def mobility_rule(pw: PairedWorlds, variant: str = "routine") -> list[dict[str, Any]]:
    """Thresholds selected on the train days, then frozen and applied to the days after them.

    The thresholds are fitted on features of windows as long as the evaluation window (pooled
    over the second half of the train days): features of a 10-day window are noisier than
    those of 40 days, and a threshold placed in the gap of low-noise features misclassifies
    noisy evaluation features.
    """
    d = definitions()
    tr = tuple(d["train_days"])
    if pw.days <= int(tr[1]) + 1:  # a short world: the same 80/20 chronological split
        tr = (0, int(pw.days * 0.8) - 1)
    ev_days = (int(tr[1]) + 1, pw.days - 1)
    intended = np.array([o.regime for o in pw.profile.objects])
    wins = _train_windows(tr, ev_days[1] - ev_days[0] + 1)
    feats = [mobility_features(pw, variant, w, ref_days=ref) for w, ref in wins]
    f_tr = {k: np.concatenate([f[k] for f in feats]) for k in feats[0]}
    lab = np.concatenate([intended] * len(feats))
    th = {"tau_move": _best_threshold(f_tr["r_move"], lab == "stable", below=True)}
    ns = lab != "stable"
    th["tau_act"] = _best_threshold(f_tr["G_act"][ns], lab[ns] == "routine") if ns.any() else 1.0
    rest = ns & (lab != "routine")
    th["tau_habit"] = _best_threshold(f_tr["C_habit"][rest], lab[rest] == "personal") if rest.any() else 1.0
    f_ev = mobility_features(pw, variant, ev_days, ref_days=tr)
    got = apply_rule(f_ev, th)
    acc = float((got == intended).mean())
    per = {r: round(float((got[intended == r] == r).mean()), 4) for r in REGIMES if (intended == r).any()}
    confused = dict(sorted(Counter(f"{a}->{b}" for a, b in zip(intended, got, strict=True) if a != b).items()))
    need = float(d["audit_regime_recovery_min"])
    return [_row("mobility_rule_recovery", acc >= need, round(acc, 4), need,
                 f"share of objects whose regime the rule recovers; thresholds frozen on {len(wins)} windows of "
                 f"days {wins[0][0][0]}-{wins[-1][0][1]}, applied to days {ev_days[0]}-{ev_days[1]}",
                 {"per_regime": per, "thresholds": {k: round(v, 5) for k, v in th.items()}, "confused": confused})]


# --- regime coverage -----------------------------------------------------------------------


def regime_coverage(worlds: Sequence[PairedWorlds]) -> list[dict[str, Any]]:
    """Every regime spans several categories, instances and scenes; no category reveals a regime."""
    d = definitions()
    k = int(d["audit_min_categories_per_regime"])
    cats: dict[str, set[str]] = {}
    inst: Counter[str] = Counter()
    scenes: dict[str, set[str]] = {}
    cat_regimes: dict[str, set[str]] = {}
    cat_count: Counter[str] = Counter()
    for pw in worlds:
        for o in pw.profile.objects:
            cats.setdefault(o.regime, set()).add(o.category)
            inst[o.regime] += 1
            scenes.setdefault(o.regime, set()).add(pw.profile.scene_id)
            cat_regimes.setdefault(o.category, set()).add(o.regime)
            cat_count[o.category] += 1
    n_scenes = len({pw.profile.scene_id for pw in worlds})
    rows = []
    thin = {r: len(c) for r, c in cats.items() if len(c) < k or inst[r] < k}
    per_cat = {r: len(c) for r, c in sorted(cats.items())}
    rows.append(_row("regime_spans_categories", not thin, min(per_cat.values()) if per_cat else 0, k,
                     "fewest distinct categories of any regime", {"categories": per_cat, "instances": dict(inst),
                                                                  "too_few": thin}))
    need_scenes = min(k, n_scenes)
    few = {r: len(s) for r, s in scenes.items() if len(s) < need_scenes}
    per_scene = {r: len(s) for r, s in sorted(scenes.items())}
    rows.append(_row("regime_spans_scenes", not few, min(per_scene.values()) if per_scene else 0, need_scenes,
                     f"fewest scenes of any regime, over {n_scenes} scene(s)", per_scene))
    revealing = sorted(c for c, rs in cat_regimes.items() if cat_count[c] >= 2 and len(rs) == 1)
    singles = sorted(c for c in cat_regimes if cat_count[c] < 2)
    rows.append(_row("no_category_reveals_regime", not revealing, len(revealing), 0,
                     f"categories with >= 2 instances all in one regime; {len(singles)} single-instance categories "
                     f"cannot be mixed within a household", {"revealing": revealing, "single_instance": singles}))
    return rows


def run(worlds: Sequence[PairedWorlds]) -> list[dict[str, Any]]:
    """Every behavioural audit over the given households (routine worlds)."""
    rows: list[dict[str, Any]] = []
    for pw in worlds:
        for r in (*personal_owner_tracking(pw), *irregular_independence(pw), *mobility_rule(pw)):
            r["detail"] = f"[{pw.profile.scene_id}/{pw.profile.household_id}] {r['detail']}"
            rows.append(r)
    rows.extend(regime_coverage(worlds))
    return rows
