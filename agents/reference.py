"""The reference belief/filter agent (paper section 3): persistence-relocation belief,
event-driven filter, arrival-aware selection, visibility-qualified updates, reopening.

It uses only what the evaluator's protocol sends (public episode, the target's public
history, its own observations) and a model file fitted from PUBLIC train/val shards::

    evoworld agent fit --build OUT --out model.json
    evoworld evaluate --split test --build OUT --out RUN \
        --agent "python agents/reference.py --model model.json --variant full"

Variants (``--variant``): full, top1, no_update, hard_removal, bayes, bayes_calibrated
(see :mod:`evoworld_build.belief_filter`). ``--prior-model FILE`` runs a baseline predictor
through the same filter and planner (the paper's shared planner for prediction-only
systems). Decisions and logs go to stderr only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

try:
    from evoworld_build.agent_protocol import Agent
except ImportError:  # run from a checkout without installing: the repo root holds the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from evoworld_build.agent_protocol import Agent

from evoworld_build.belief import BeliefModel
from evoworld_build.belief_filter import VARIANTS, ReferencePolicy


class ReferenceAgent(Agent):
    """Protocol wrapper around :class:`~evoworld_build.belief_filter.ReferencePolicy`."""

    def __init__(self, model: BeliefModel, variant: str = "full", prior: Any = None) -> None:
        self.policy = ReferencePolicy(model, variant, prior=prior)

    def reset(self, episode: dict[str, Any], history: list[dict[str, Any]], message: dict[str, Any]) -> None:
        self.policy.reset(episode, history, message)

    def act(self, message: dict[str, Any]) -> dict[str, Any]:
        return self.policy.act(message)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="model file from `evoworld agent fit`")
    ap.add_argument("--variant", default="full", choices=VARIANTS)
    ap.add_argument("--prior-model", default=None,
                    help="a baseline predictor's model file (evoworld_build.predictors): its belief replaces the "
                         "reference prior, and the shared filter and planner do the rest (shared-planner baseline)")
    args = ap.parse_args(argv)
    prior = None
    if args.prior_model:
        from evoworld_build.predictors import load_model

        prior = load_model(args.prior_model).predict
    ReferenceAgent(BeliefModel.load(args.model), args.variant, prior).run()


if __name__ == "__main__":
    main()
