"""Greedy evaluation of a policy: roll it out for all vehicles of a scenario and check the strategy."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rlcr.rl.policy import GreedyPolicy
from rlcr.scenario import Scenario, load_scenario
from rlcr.strategy.core import StrategyError
from rlcr.strategy.replay import replay_strategy
from rlcr.strategy.rollout import GridPolicy, rollout_strategy


@dataclass(frozen=True)
class EvalResult:
    """A greedy roll-out of one scenario (`rlcr.strategy.rollout`): resolved when every vehicle reached its
    goal and the strategy replays through the grid world without a wall hit or a bounce."""

    scenario: str
    lengths: dict[str, int] | None  # vehicle id -> strategy length L; None when not resolved
    problem: str | None = None  # why it was not resolved

    @property
    def resolved(self) -> bool:
        return self.lengths is not None

    def summary(self, detail: bool = False) -> str:
        if self.lengths is None:
            return f"{self.scenario}: not resolved" + (f" ({self.problem})" if detail else "")
        lengths = ", ".join(f"{k} {v}" for k, v in self.lengths.items())
        return f"{self.scenario}: resolved, makespan {max(self.lengths.values())} (lengths {lengths})"


def greedy_evaluation(policy: GridPolicy, scenario: Scenario | str, max_steps: int = 100,
                      shielded: bool = False) -> EvalResult:
    """Roll `policy` (obs_mode, act) out greedily (or `shielded`, rlcr.strategy.rollout) for all vehicles of
    `scenario` and check the strategy."""
    scenario = load_scenario(scenario)
    try:
        strategy = rollout_strategy(scenario, policy, max_steps, shielded)
        replay_strategy(scenario, strategy)
    except StrategyError as exc:
        return EvalResult(scenario.name, None, str(exc))
    return EvalResult(scenario.name, dict(strategy.lengths))


def evaluate_greedy(policy: GreedyPolicy, scenarios: Sequence[str], max_steps: int) -> list[EvalResult]:
    """The greedy evaluation of the network being trained on each of `scenarios`: in eval mode for the
    roll-outs, back in training mode after."""
    policy.net.eval()
    evals = [greedy_evaluation(policy, name, max_steps) for name in scenarios]
    policy.net.train()
    return evals
