"""Example agent: last-seen first, then the nearest candidate; stops on a confident sighting.

A real (simple) policy that uses only what the protocol gives it: the public episode, the
target's public history and the observations of its own actions. Candidate positions are
estimated from the camera poses of past observations of each state (the agent has no map).

Run by the evaluator, e.g.::

    evoworld evaluate --split test --agent "python agents/nearest_candidate.py" --build OUT --out RUN
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

try:
    from evoworld_build.agent_protocol import Agent
except ImportError:  # run from a checkout without installing: the repo root holds the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from evoworld_build.agent_protocol import Agent

CONFIDENT = 0.5  # a "seen" report at least this confident is taken as the target


class NearestCandidate(Agent):
    def reset(self, episode: dict[str, Any], history: list[dict[str, Any]], message: dict[str, Any]) -> None:
        self.candidates = [s for s in episode["candidate_states"] if s != "unknown"]
        self.where: dict[str, list[float]] = {}
        for row in history:
            pose = row.get("camera_pose")
            if pose and row["state_id"] in self.candidates:
                self.where.setdefault(row["state_id"], pose[:2])
        seen = [r for r in history if r["outcome"] == "seen" and r["state_id"] in self.candidates]
        self.last_seen = max(seen, key=lambda r: r["t"])["state_id"] if seen else None
        self.ruled_out: set[str] = set()
        self.pose = message["pose"]
        self.sighting: str | None = None
        self.inspecting: str | None = None

    def _order(self) -> list[str]:
        left = [s for s in self.candidates if s not in self.ruled_out]

        def dist(s: str) -> float:
            p = self.where.get(s)
            return math.hypot(p[0] - self.pose[0], p[1] - self.pose[1]) if p else math.inf

        left.sort(key=lambda s: (s != self.last_seen, dist(s), s))
        return left

    def belief(self) -> dict[str, float]:
        """A simple belief to report with each action: sighting > last seen > open > ruled out."""
        w = {s: 0.02 if s in self.ruled_out else 5.0 if s == self.sighting else 3.0 if s == self.last_seen else 1.0
             for s in self.candidates}
        w["unknown"] = 0.1
        total = sum(w.values())
        return {s: v / total for s, v in w.items()}

    def act(self, message: dict[str, Any]) -> dict[str, Any]:
        return {**self.decide(message), "belief": self.belief()}

    def decide(self, message: dict[str, Any]) -> dict[str, Any]:
        self.pose = message.get("pose", self.pose)
        for ev in message.get("evidence", []):
            if ev["outcome"] == "seen" and ev["confidence"] >= CONFIDENT:
                self.sighting = ev["state_id"]
        if message.get("type") == "observation" and message.get("action") == "INSPECT":
            state = message.get("state_id")
            if self.sighting == state:
                return {"action": "STOP", "state_id": state}
            self.ruled_out.add(state)
        if self.sighting and self.sighting not in self.ruled_out:
            return {"action": "INSPECT", "state_id": self.sighting}
        order = self._order()
        if not order or message.get("budgets", {}).get("inspections", 1) <= 0:
            return {"action": "NOT_FOUND"}
        return {"action": "INSPECT", "state_id": order[0]}


if __name__ == "__main__":
    NearestCandidate().run()
