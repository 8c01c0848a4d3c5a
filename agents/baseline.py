"""Baseline navigation agent: search the candidates in a baseline predictor's order.

The agent ranks the episode's candidate states once, at the start, with one of the
baseline predictors of :mod:`evoworld_build.predictors` (Uniform, Last Seen, Object
Frequency, Time Frequency, Markov, Instance Hotspot, History Role) and inspects them in that order (ties: the nearer
candidate first, by the camera poses of earlier public observations, then the state id).
It has no belief update: a candidate inspected without a confirmed sighting is dropped
(the paper's "<predictor> + Search" baselines). A confident sighting anywhere (an
opportunistic view on the way) sends it to inspect that state first; a confident sighting
from an inspection viewpoint ends the episode with STOP on that state. When the candidates
are used up it EXPLOREs while it may, inspecting any revealed state it saw the target at,
and otherwise gives up with NOT_FOUND. It reports the predictor's belief with its first
action (scored as the initial belief).

It uses only what the protocol gives it (public episode fields, the target's public
history, its own observations) and a model file fitted from the public training split::

    evoworld validate-solvability --build OUT --out RUN      # writes RUN/models/<name>.json
    evoworld evaluate --split test --build OUT --out RUN2 \\
        --agent "python agents/baseline.py --predictor last_seen --model RUN/models/last_seen.json"
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

try:
    from evoworld_build.agent_protocol import Agent
except ImportError:  # run from a checkout without installing: the repo root holds the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from evoworld_build.agent_protocol import Agent

from evoworld_build import predictors  # noqa: E402 - after the path fix above


class BaselineAgent(Agent):
    """Fixed-order search over a baseline predictor's ranking (see the module docstring)."""

    def __init__(self, model: predictors.Predictor) -> None:
        self.model = model
        self.min_conf = model.params.min_seen_confidence

    def reset(self, episode: dict[str, Any], history: list[dict[str, Any]], message: dict[str, Any]) -> None:
        self.candidates = [s for s in episode["candidate_states"] if s != predictors.UNKNOWN]
        self.belief = self.model.predict(episode, history)
        self.where: dict[str, list[float]] = {}
        for row in history:
            pose = row.get("camera_pose")
            if pose and row["state_id"] not in self.where:
                self.where[row["state_id"]] = list(pose[:2])
        self.pose = message["pose"]
        start = self.pose

        def dist(s: str) -> float:
            p = self.where.get(s)
            return math.hypot(p[0] - start[0], p[1] - start[1]) if p else math.inf

        self.order = sorted(self.candidates, key=lambda s: (-round(self.belief.get(s, 0.0), 12), dist(s), s))
        self.done: set[str] = set()  # inspected without a confirmed sighting
        self.sighted: list[str] = []  # states with a confident sighting, in order of sighting
        self.first = True

    def _evidence(self, message: dict[str, Any]) -> None:
        for ev in message.get("evidence", []):
            if ev["outcome"] == "seen" and float(ev["confidence"]) >= self.min_conf:
                s = ev["state_id"]
                if ev.get("view") == "inspect" and message.get("state_id") == s:
                    self.confirmed = s
                if s not in self.sighted:
                    self.sighted.append(s)
            if ev.get("camera_pose") and ev["state_id"] not in self.where:
                self.where[ev["state_id"]] = list(ev["camera_pose"][:2])

    def act(self, message: dict[str, Any]) -> dict[str, Any]:
        action = self.decide(message)
        if self.first:
            self.first = False
            action["belief"] = self.belief
        return action

    def decide(self, message: dict[str, Any]) -> dict[str, Any]:
        self.pose = message.get("pose", self.pose)
        self.confirmed: str | None = None
        self._evidence(message)
        for s in message.get("revealed_states", []):
            if s not in self.order:
                self.order.append(s)
        if message.get("type") == "observation" and message.get("action") == "INSPECT":
            state = message.get("state_id")
            if self.confirmed == state:
                return {"action": "STOP", "state_id": state}
            self.done.add(state)
        budgets = message.get("budgets", {})
        if budgets.get("inspections", 1) <= 0:
            return {"action": "NOT_FOUND"}
        for s in self.sighted:
            if s not in self.done and s in self.order:
                return {"action": "INSPECT", "state_id": s}
        for s in self.order:
            if s not in self.done and s in self.candidates:
                return {"action": "INSPECT", "state_id": s}
        if budgets.get("explorations", 0) > 0 and message.get("note") is None:
            return {"action": "EXPLORE"}
        return {"action": "NOT_FOUND"}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predictor", required=True, choices=sorted(predictors.PREDICTORS))
    ap.add_argument("--model", default=None, help="Fitted model JSON (not needed for uniform).")
    args = ap.parse_args(argv)
    if args.model is None:
        if args.predictor != "uniform":
            ap.error(f"--model is required for --predictor {args.predictor}")
        model: predictors.Predictor = predictors.Uniform()
    else:
        model = predictors.load_model(args.model)
        if model.name != args.predictor:
            ap.error(f"--model holds a {model.name} predictor, not {args.predictor}")
    BaselineAgent(model).run()


if __name__ == "__main__":
    main()
