"""The event-driven belief filter and the reference agent's decision rule (paper section 3,
appendix A.3-A.5).

At every decision epoch (:meth:`ReferencePolicy.act`, one per environment observation) the
order is the paper's:

1. **propagate** the current-time belief to the new clock, ``b^- = b^+ K(t_{j+1} - t_j)``
   (identity for N1-N3, the fitted kernel for N4, :class:`~evoworld_build.belief.TransitionKernel`);
2. **reopen** covered candidates whose belief exceeds ``tau_b`` (every protocol: there is no
   permanent exclusion set) or whose predicted return probability ``sum_{r != i} b(r) K(r, i;
   dt)`` exceeds ``tau_return`` (N4), once time has advanced (a new evidence round: the
   coverage gate resets, the old negatives stay in the ledger);
3. **incorporate** each new evidence id once: a no-detection view updates a candidate only
   when it adds round coverage ``dC > delta_C`` (0.05), with likelihood ``1 - r`` (r evaluated
   on the newly covered part, eq. negative / bayes); a detection mixes the posterior toward
   its state (the reference code's rule) and, at the state being inspected, verifies it;
4. **forecast** each candidate's arrival-time belief ``p_arr(i) = (b K(ETA_i))(i)`` and
   **select** ``argmax_i p_arr(i) q_new(i) / (d_i + lambda_t ETA_i + lambda_inspect)`` (``q_new``:
   the detection probability a look from the viewpoint adds in the current round; ``d``:
   straight-line distance to the viewpoint learned from public camera poses times a detour
   factor, with hysteresis against oscillation) or
   EXPLORE (``P(unknown) eta / (c_explore + lambda_scan)``), or NOT_FOUND when no action is
   left, no frontier remains and both the unknown and the searchable mass are below 0.05.

Travel is in short chunks (``NAVIGATE_TO``, 2 m each, one view per chunk), so every chunk is
an epoch; at a candidate's viewpoint the agent INSPECTs it (a deliberate look) and STOPs on
a verified detection.

Variants (the paper's evidence-update table and baselines): ``full`` (= calibrated Bayesian
update, everything on), ``bayes_calibrated`` (same rule, named for the table), ``bayes``
(uncalibrated ``r = recall x dC``), ``hard_removal`` (a covered unsuccessful candidate gets
zero mass), ``no_update`` (negatives never change the belief) and ``top1`` (inspect only the
prior's Top-1 state, then stop or give up). The agent reads only what the protocol sends it
and the model file (fitted from public shards).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from .belief import UNKNOWN, BeliefModel, BeliefParams

VARIANTS = ("full", "top1", "no_update", "hard_removal", "bayes", "bayes_calibrated")


#: A baseline's belief at the query time: ``(episode, history) -> {state: p}``.
Prior = Callable[[Mapping[str, Any], Sequence[Mapping[str, Any]]], Mapping[str, float]]


def planner_prior(dist: Mapping[str, float], candidates: Sequence[str], floor: float) -> dict[str, float]:
    """A baseline predictor's distribution as the filter's initial belief (paper, reporting
    controls: prediction-only systems map their output onto the legal candidate states and
    use the shared planner). ``floor`` of the mass is spread evenly over the candidates and
    ``unknown`` so that evidence can still move it; the rest follows ``dist``."""
    states = list(dict.fromkeys([*candidates, UNKNOWN]))
    w = {s: max(float(dist.get(s, 0.0)), 0.0) for s in states}
    tot = sum(w.values())
    even = 1.0 / len(states)
    return {s: (1.0 - floor) * (w[s] / tot if tot > 0 else even) + floor * even for s in states}


@dataclass
class Ledger:
    """Evidence ledger of one candidate: rounds, round coverage, negatives (paper A.4)."""

    round: int = 0
    coverage: float = 0.0  # C^(m): coverage gathered in the current round
    round_max: float = 0.0  # largest single-view coverage in the round (round >= 1 gate)
    round_start_s: float = 0.0
    last_negative_s: float | None = None
    cum_detection: float = 0.0  # 1 - prod(1 - r) over all rounds
    visited_round: int = -1  # round in which the agent stood at its viewpoint and looked
    negatives: list[tuple[int, str, float]] = field(default_factory=list)  # (round, evidence id, r)


class BeliefFilter:
    """Current-time belief of one episode with its evidence ledgers (see the module docstring).

    Parameters
    ----------
    model : fitted :class:`~evoworld_build.belief.BeliefModel`.
    episode : the public episode (reset message ``episode``).
    history : its public observation rows.
    variant : one of :data:`VARIANTS`.
    params : authored parameters (default: the manifest).
    """

    def __init__(self, model: BeliefModel, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]],
                 variant: str = "full", params: BeliefParams | None = None, prior: Prior | None = None) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
        self.model = model
        self.p = params or BeliefParams.from_manifest()
        self.variant = variant
        self.episode = dict(episode)
        self.obj = str(episode["object_id"])
        self.category = str(episode.get("target_category", ""))
        self.t_query = float(episode["query_time"])
        self.dynamic = episode.get("task_type") == "N4"
        self.public_states = list(episode["candidate_states"])
        self.b: dict[str, float] = (model.predict(episode, history) if prior is None else
                                    planner_prior(prior(episode, history), self.public_states,
                                                  float(self.p.planner_prior_floor)))
        self.states = list(self.b)  # candidates (+ revealed states) + unknown
        self.ledger = {s: Ledger() for s in self.states if s != UNKNOWN}
        self.used: set[str] = set()
        self.elapsed = 0.0
        self.sight = [(float(r["t"]), str(r["state_id"])) for r in history
                      if r["outcome"] == "seen" and r["state_id"] in self.ledger]
        self.positives: list[dict[str, Any]] = []
        self._rows: list[list[float]] | None = None

    # -- 1. propagate ------------------------------------------------------------------------

    def relocation_rows(self) -> list[list[float]]:
        """M: the kernel's relocation rows over ``self.states`` (K(0+) off the diagonal), cached
        per episode at the query hour (an N4 window is at most an hour; rows do not depend on dt)."""
        if self._rows is None or len(self._rows) != len(self.states):
            self._rows = self.model.kernel.relocation_rows(self.states, self.obj, self.model.relocation,
                                                           self.t_query, self.sight)
        return self._rows

    def kernel(self, dt: float) -> list[list[float]]:
        """K(dt) = e^{-lambda dt} I + (1 - e^{-lambda dt}) M (rows sum to 1)."""
        stay = self.model.kernel.stay_prob(self.obj, dt)
        rows = self.relocation_rows()
        return [[stay * (i == j) + (1.0 - stay) * m for j, m in enumerate(row)] for i, row in enumerate(rows)]

    def _flow(self) -> list[float]:
        """(b M)(u): where the current mass would go if it moved."""
        rows = self.relocation_rows()
        vec = [self.b[s] for s in self.states]
        return [sum(vec[r] * rows[r][u] for r in range(len(vec))) for u in range(len(vec))]

    def propagate(self, elapsed_s: float) -> None:
        """Advance the filter clock to ``elapsed_s`` after the query (K = identity unless N4),
        then reopen eligible candidates."""
        dt = float(elapsed_s) - self.elapsed
        if dt <= 0:
            return
        self.elapsed = float(elapsed_s)
        if self.dynamic:
            k = self.kernel(dt)
            vec = [self.b[s] for s in self.states]
            new = [sum(vec[r] * k[r][u] for r in range(len(vec))) for u in range(len(vec))]
            self.b = dict(zip(self.states, new, strict=True))
            self._normalize()
        self.reopen()

    # -- 2. reopen ---------------------------------------------------------------------------

    def return_probability(self, state: str, dt: float, flow: list[float] | None = None) -> float:
        """P_return(i) = sum_{r != i} b(r) K(r, i; dt) (paper eq. return-prob)."""
        if dt <= 0 or not self.dynamic:
            return 0.0
        i = self.states.index(state)
        flow = flow if flow is not None else self._flow()
        # M has a zero diagonal, so (b M)(i) already excludes r = i
        return (1.0 - self.model.kernel.stay_prob(self.obj, dt)) * flow[i]

    def reopen(self) -> list[str]:
        """Start a new round for covered candidates that regained belief or may have returned
        (only after time advanced since their round began). Return probabilities exist only
        under dynamics (N4); the belief rule applies to every protocol (paper A.4: "there is
        no permanent exclusion set"), except for ``no_update``, whose belief never falls."""
        out: list[str] = []
        if self.variant == "no_update":
            return out
        flow = self._flow() if self.dynamic else None
        for s, led in self.ledger.items():
            covered = led.coverage >= float(self.p.sufficient_coverage) or led.visited_round == led.round
            if not covered or self.elapsed <= led.round_start_s:
                continue
            since = self.elapsed - (led.last_negative_s if led.last_negative_s is not None else led.round_start_s)
            if self.b[s] > float(self.p.reopen_tau_b) or \
                    (flow is not None and self.return_probability(s, since, flow) > float(self.p.reopen_tau_return)):
                led.round += 1
                led.coverage = 0.0
                led.round_max = 0.0
                led.round_start_s = self.elapsed
                out.append(s)
        return out

    # -- 3. incorporate ----------------------------------------------------------------------

    def r_of(self, ev: Mapping[str, Any], new_cov: float) -> float:
        """Detection probability of a view's newly covered part of the state."""
        if self.variant == "bayes":
            return float(self.p.uncalibrated_recall) * min(max(new_cov, 0.0), 1.0)
        return self.model.miss_r(ev, new_cov, self.category)

    def incorporate(self, evidence: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
        """Apply each new evidence id once; returns the positive reports among them."""
        pos = []
        for ev in evidence:
            eid = str(ev["evidence_id"])
            s = str(ev["state_id"])
            if eid in self.used or s not in self.ledger:
                continue
            self.used.add(eid)
            led = self.ledger[s]
            cov = float(ev["coverage"])
            # Round 0: the environment's dC is exact (union of the agent's views so far); a
            # reopened round restarts the gate from zero with the best single view as the
            # (conservative) union.
            d_c = float(ev.get("new_coverage", cov)) if led.round == 0 else max(0.0, cov - led.round_max)
            led.round_max = max(led.round_max, cov)
            if ev["outcome"] == "seen":
                # A detection does not consume the coverage gate (that gate is for no-detection
                # evidence): the state stays worth a verifying look from its viewpoint.
                self._positive(s, float(ev["confidence"]))
                pos.append(dict(ev))
                continue
            if d_c <= float(self.p.min_new_coverage):
                continue  # no new surface: never multiply overlapping views
            led.coverage = min(1.0, led.coverage + d_c)
            led.last_negative_s = self.elapsed
            r = self.r_of(ev, d_c)
            led.cum_detection = 1.0 - (1.0 - led.cum_detection) * (1.0 - r)
            led.negatives.append((led.round, eid, r))
            self._negative(s, r, led)
        return pos

    def _negative(self, s: str, r: float, led: Ledger) -> None:
        if self.variant == "no_update":
            return
        if self.variant == "hard_removal":
            if led.coverage >= float(self.p.sufficient_coverage):
                self.b[s] = 0.0
        else:
            self.b[s] *= max(1.0 - r, 1e-12)
        self._normalize()

    def _positive(self, s: str, conf: float) -> None:
        """posterior <- (1 - c) p + c 1[s] (reference code's rule for a detection)."""
        c = min(max(conf, 0.0), 1.0)
        for k in self.b:
            self.b[k] = (1.0 - c) * self.b[k] + (c if k == s else 0.0)
        self._normalize()

    def add_revealed(self, revealed: Sequence[str], detected: set[str]) -> None:
        """EXPLORE added states: they share the unknown mass (1.0 if detected there, else 0.5)."""
        new = [s for s in revealed if s not in self.ledger]
        if not new:
            return
        w = {s: float(self.p.revealed_weight_detected) if s in detected else float(self.p.revealed_weight_undetected)
             for s in new}
        unk = self.b[UNKNOWN]
        tot = sum(w.values()) + 1.0
        for s in new:
            self.b[s] = unk * w[s] / tot
            self.ledger[s] = Ledger(round_start_s=self.elapsed)
        self.b[UNKNOWN] = unk / tot
        self.states = [*[s for s in self.states if s != UNKNOWN], *new, UNKNOWN]
        self._rows = None

    def _normalize(self) -> None:
        tot = sum(self.b.values())
        if tot <= 0:  # hard removal of everything: fall back to uniform over what is left
            for k in self.b:
                self.b[k] = 1.0 / len(self.b)
            return
        for k in self.b:
            self.b[k] /= tot

    # -- 4. forecast -------------------------------------------------------------------------

    def arrival(self, state: str, eta_s: float, flow: list[float] | None = None) -> float:
        """p_arr(i) = (b K(ETA))(i) (paper eq. arrival-belief); b(i) when K is the identity."""
        if not self.dynamic or eta_s <= 0:
            return self.b[state]
        i = self.states.index(state)
        stay = self.model.kernel.stay_prob(self.obj, eta_s)
        flow = flow if flow is not None else self._flow()
        return stay * self.b[state] + (1.0 - stay) * flow[i]

    def reported(self) -> dict[str, float]:
        """The belief over the episode's public candidate states (revealed mass folded into
        ``unknown``), summing to 1: what the agent reports with each action."""
        out = {s: self.b.get(s, 0.0) for s in self.public_states}
        extra = sum(v for s, v in self.b.items() if s not in out)
        out[UNKNOWN] = out.get(UNKNOWN, 0.0) + extra
        tot = sum(out.values())
        return {s: v / tot for s, v in out.items()}


# ---------------------------------------------------------------------------------------
# The decision rule
# ---------------------------------------------------------------------------------------


class ReferencePolicy:
    """The reference agent's per-episode decision loop over a :class:`BeliefFilter`."""

    def __init__(self, model: BeliefModel, variant: str = "full", params: BeliefParams | None = None,
                 prior: Prior | None = None) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
        self.model = model
        self.prior = prior  # a baseline's belief instead of the model's (shared-planner baselines)
        self.variant = variant
        self.p = params or BeliefParams.from_manifest()
        self.decisions = 0

    # -- episode state -------------------------------------------------------------------------

    def reset(self, episode: Mapping[str, Any], history: Sequence[Mapping[str, Any]],
              message: Mapping[str, Any]) -> None:
        self.f = BeliefFilter(self.model, episode, history, self.variant, self.p, prior=self.prior)
        self.task = str(episode.get("task_type", ""))
        self.pose = list(message.get("pose") or episode["start_pose"])
        self.budgets = dict(message.get("budgets") or {})
        self.speed = float(self.p.speed_prior_m_s)
        self.distance = 0.0
        self.target: str | None = None  # state being travelled to
        self.at: str | None = None  # state whose viewpoint the agent stands at
        self.inspected: str | None = None
        self.commit: str | None = None  # state whose viewpoint was just reached (INSPECT it next)
        self.frontier_left = True
        self.top1_done = False
        self.learned: dict[str, tuple[float, float]] = {}  # viewpoints reached in this episode
        self.r_vp: dict[str, float] = {}  # detection probability of a full look from each viewpoint

    # -- one epoch -------------------------------------------------------------------------

    def act(self, message: Mapping[str, Any]) -> dict[str, Any]:
        self.decisions += 1
        if message.get("type") == "observation":
            action = self._observe(message)
            if action is not None:
                return {**action, "belief": self.f.reported()}
        return {**self._select(), "belief": self.f.reported()}

    def _observe(self, msg: Mapping[str, Any]) -> dict[str, Any] | None:
        """Steps 1-3 of the epoch; returns STOP when a detection is verified."""
        elapsed = float(msg.get("elapsed_s", self.f.elapsed))
        dist = float(msg.get("distance_m", self.distance))
        dt = elapsed - self.f.elapsed
        if dt > 1e-9 and dist - self.distance > 1e-9:  # speed EMA from the chunk just executed
            a = float(self.p.speed_ema_alpha)
            self.speed = a * self.speed + (1.0 - a) * (dist - self.distance) / dt
        self.distance = dist
        self.pose = list(msg.get("pose") or self.pose)
        self.budgets = dict(msg.get("budgets") or self.budgets)
        self.f.propagate(elapsed)
        action, state = msg.get("action"), msg.get("state_id")
        if action == "EXPLORE":
            revealed = list(msg.get("revealed_states") or [])
            if not revealed:
                self.frontier_left = False
            det = {str(e["state_id"]) for e in msg.get("evidence", []) if e["outcome"] == "seen"}
            self.f.add_revealed(revealed, det)
            self.at = None
        positives = self.f.incorporate(msg.get("evidence", []))
        arrived = bool(msg.get("arrived")) and action in ("NAVIGATE_TO", "INSPECT") and state is not None
        if arrived:
            self.at = str(state)
            self.learned[self.at] = (float(self.pose[0]), float(self.pose[1]))
        elif action in ("NAVIGATE_TO", "INSPECT", "EXPLORE"):
            self.at = None
        led = self.f.ledger.get(str(state)) if arrived else None
        if action == "INSPECT" and arrived:
            self.inspected = str(state)
            if led is not None:
                led.visited_round = led.round
        self.commit = None
        elsewhere = any(ev["state_id"] != state and float(ev["confidence"]) >= float(self.p.stop_confidence)
                        for ev in positives)
        if action == "NAVIGATE_TO" and arrived and led is not None and led.visited_round != led.round \
                and not elsewhere:
            self.commit = str(state)  # reached its viewpoint: look deliberately next (INSPECT)
        # Verified match: a confident detection of the state whose viewpoint we stand at,
        # from the view just taken there (the arrival or the inspection view).
        if self.at is not None:
            for ev in positives:
                if ev["state_id"] == self.at and float(ev["confidence"]) >= float(self.p.stop_confidence) \
                        and ev.get("view") in ("viewpoint", "inspect"):
                    return {"action": "STOP", "state_id": self.at}
        return None

    # -- selection -------------------------------------------------------------------------

    def _distance(self, state: str) -> float:
        if state in self.learned:  # the viewpoint the environment took us to before
            x, y = self.learned[state]
            return float(self.p.detour_factor) * math.hypot(x - self.pose[0], y - self.pose[1])
        d = self.model.geometry.viewpoint_distance(self.pose[:2], state)
        if d is None:
            return float(self.p.unseen_state_distance_m)
        return float(self.p.detour_factor) * d

    def _eta(self, d: float) -> float:
        return d / max(self.speed, 1e-3) + float(self.p.inspection_time_s)

    def q_new(self, state: str) -> float:
        """Detection probability a look from the state's viewpoint would add in this round.

        ``r_vp - d_round``: the calibrated detection probability of a full view from its best
        known viewpoint, less the detection probability already spent in the round
        (``1 - prod(1 - r)`` of its admitted negatives). A weak glimpse while passing by
        (covering the surface at range, off-axis) leaves most of it; a clear miss from the
        viewpoint leaves nothing. Zero once the agent has looked from the viewpoint.
        """
        led = self.f.ledger[state]
        if led.visited_round == led.round:
            return 0.0  # looked from its viewpoint in this round: nothing new from there
        r_vp = self.r_vp.get(state)
        if r_vp is None:  # fixed per episode: computed once
            vps = self.model.geometry.viewpoints.get(state) or [[0.0, 0.0, 1.0]]
            best = max(vps, key=lambda v: v[2])
            if self.variant == "bayes":
                r_vp = float(self.p.uncalibrated_recall) * best[2]
            else:
                a = self.model.geometry.anchors.get(state)
                rg = math.hypot(a[0] - best[0], a[1] - best[1]) if a else 1.0
                r_vp = self.model.calibrator.r(best[2], rg, 1.0, self.f.category)
            self.r_vp[state] = r_vp
        spent = 1.0
        for rnd, _, r in led.negatives:
            if rnd == led.round:
                spent *= 1.0 - r
        q = r_vp - (1.0 - spent)
        return q if q > float(self.p.min_q_new) else 0.0

    def utilities(self) -> dict[str, float]:
        """Selection utility of every known candidate with something left to learn (eq. planner)."""
        out = {}
        lt, li = float(self.p.lambda_t), float(self.p.lambda_inspect)
        left_m = float(self.budgets.get("path_m", math.inf))
        left_s = float(self.budgets.get("time_s", math.inf))
        flow = self.f._flow() if self.f.dynamic else None
        for s in self.f.ledger:
            q = self.q_new(s)
            if q <= 0:
                continue
            d = 0.0 if self.at == s else self._distance(s)
            eta = self._eta(d)
            if d > left_m + 1e-9 or eta > left_s + 1e-9:
                continue  # cannot be reached within the budgets
            out[s] = self.f.arrival(s, eta, flow) * q / (d + lt * eta + li)
        return out

    def explore_utility(self) -> float:
        if not self.frontier_left or float(self.budgets.get("explorations", 0)) <= 0:
            return -1.0
        return self.f.b[UNKNOWN] * float(self.p.explore_discover) / (float(self.p.explore_cost_m)
                                                                     + float(self.p.explore_lambda_scan))

    def searchable_mass(self) -> float:
        return sum(self.f.b[s] for s in self.f.ledger if self.q_new(s) > 0)

    def _go(self, state: str) -> dict[str, Any]:
        self.target = state
        if self.at == state:
            if float(self.budgets.get("inspections", 1)) > 0:
                return {"action": "INSPECT", "state_id": state}
            led = self.f.ledger[state]  # no inspection left: the arrival view was the look
            led.visited_round = led.round
            return self._select()
        return {"action": "NAVIGATE_TO", "state_id": state}

    def _select(self) -> dict[str, Any]:
        # N1 is the Top-1 protocol: the first inspection goes to the posterior's Top-1 state.
        # If the episode's inspection budget allows more, the search then goes on as in N2.
        if self.variant == "top1" or (self.task == "N1" and self.inspected is None):
            return self._select_top1()
        if self.commit is not None:
            state, self.commit = self.commit, None
            return self._go(state)
        util = self.utilities()
        explore = self.explore_utility()
        if util and max(util.values()) >= explore:
            best = max(sorted(util), key=lambda s: util[s])
            cur = self.target
            # Hysteresis: straight-line distance estimates shift as the route bends, so keep
            # the current target unless another is clearly better (no oscillation).
            if cur in util and cur != best and util[best] <= (1.0 + float(self.p.switch_margin)) * util[cur]:
                best = cur
            return self._go(best)
        if explore > 0:
            return {"action": "EXPLORE"}
        # NOT_FOUND rule (appendix A.5): no action or frontier left and little mass anywhere.
        # With nothing actionable the episode cannot continue either way.
        return {"action": "NOT_FOUND"}

    def _select_top1(self) -> dict[str, Any]:
        """Inspect the Top-1 state of the query-time posterior once; stop on a match, else give up."""
        if self.inspected is not None or self.top1_done:
            return {"action": "NOT_FOUND"}
        if self.target is None:
            cand = {s: v for s, v in self.f.b.items() if s != UNKNOWN}
            self.target = max(sorted(cand), key=lambda s: cand[s])
        if float(self.budgets.get("inspections", 1)) <= 0:
            self.top1_done = True
            return {"action": "NOT_FOUND"}
        return {"action": "INSPECT", "state_id": self.target}

    def not_found_allowed(self) -> bool:
        """Paper A.5: exploration exhausted (or no frontier) and unknown and searchable mass low."""
        return (self.explore_utility() <= 0 and self.f.b[UNKNOWN] < float(self.p.not_found_unknown_mass)
                and self.searchable_mass() < float(self.p.not_found_searchable_mass))
