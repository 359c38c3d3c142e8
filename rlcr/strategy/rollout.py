"""Strategies from a policy: roll it out greedily for all vehicles in the grid world (Algorithm 1 lines 1-6).

Every vehicle's action comes from the same policy applied to that vehicle's own observation; the joint step is
`rlcr.grid.episode.GridEpisode` (the mechanics of `rlcr.grid.world`), the observations those of
`rlcr.grid.observe`. The world and the greedy policy are deterministic, so each vehicle building its own copy
of the world and simulating everyone (`rollout_for_vehicle`) gets exactly the steps of the shared roll-out
(`rollout_strategy`).

`shielded` (not in the paper) wraps the greedy policy in a shield, still deterministic and the same in every
copy: each vehicle ranks its actions by its Q-values, and where the joint step of everyone's best action
would bounce a vehicle (a collision or a wall) or repeat a joint state of the roll-out, vehicles of lower
priority take their next-ranked actions first, until the step is clean (`shielded_actions`). Priority goes to
the vehicle with the most to lose by yielding, the largest gap between its best and its second-best Q-value.
(How this rule was chosen over simpler ones: models/generalist.md and eval/reports/tuning-notes.md.)
A greedy roll-out that bounces or repeats a state has failed; most failures of the generalist policy are two
vehicles driving into each other step after step, and the search's optimum makes one of them yield.
"""

from __future__ import annotations

import itertools
from typing import Protocol

import numpy as np

from rlcr.grid.episode import MAX_STEPS, GridEpisode, GridFrames
from rlcr.grid.observe import OBS_MODES, Observer
from rlcr.grid.world import N_ACTIONS, GridTask, resolve
from rlcr.scenario import Placement, Scenario
from rlcr.strategy.core import Strategy, StrategyError, VehicleStrategy


class GridPolicy(Protocol):
    """A policy for the grid world, shared by all vehicles (`rlcr.rl.policy.GreedyPolicy` is one).

    `act` must depend on the observations only, as a greedy Q-network does: the roll-out stops at the first
    repeated joint state, from which such a policy would loop forever. The shielded roll-out ranks actions by
    a further method, `q_values(obs)`: scores (B, 7) whose argmax is `act`.
    """

    obs_mode: str  # one of rlcr.grid.observe.OBS_MODES

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions (B,) in 0..6 for a batch of observations (B, *observation shape)."""
        ...


def _steps(t: int) -> str:
    return f"{t} step" if t == 1 else f"{t} steps"


def shielded_actions(walls: np.ndarray, placements: tuple[Placement, ...], driving: np.ndarray, q: np.ndarray,
                     seen: set | dict) -> list[int]:
    """The shield's joint action (see the module docstring) for the vehicles `driving` (indices), whose
    action scores are q (len(driving), 7); `seen` holds the joint states (placement tuples) met so far.

    Joint actions are tried in the order of a counter whose digits are the vehicles' action ranks, the vehicle
    of highest priority the leading digit: the lowest-priority vehicle goes through its actions first, and a
    vehicle gives up its best only when no choice of those below it makes the step clean. The first clean one
    is returned; if there is none, everyone's best (the greedy step)."""
    ranks = np.argsort(-q, axis=1, kind="stable")
    best, second = np.take_along_axis(q, ranks[:, :2], axis=1).T
    priority = sorted(range(len(driving)), key=lambda n: (second[n] - best[n], n))  # most to lose first
    moving = [False] * len(placements)
    for i in driving:
        moving[i] = True
    for levels in itertools.product(range(N_ACTIONS), repeat=len(driving)):
        joint = [0] * len(placements)
        for n, level in zip(priority, levels):
            joint[driving[n]] = int(ranks[n, level])
        step = resolve(walls, placements, joint, moving)
        bounced = any(step.collided[i] or step.wall_hit[i] for i in driving)
        if not bounced and tuple(step.placements) not in seen:
            return joint
    greedy = [0] * len(placements)
    for n, i in enumerate(driving):
        greedy[i] = int(ranks[n, 0])
    return greedy


def _roll_out(scenario: Scenario, policy: GridPolicy, max_steps: int,
              shielded: bool) -> list[list[Placement]]:
    """Every vehicle's placements from start to its first arrival on its goal; StrategyError if any is
    stuck."""
    if policy.obs_mode not in OBS_MODES:
        raise StrategyError(f"policy observes {policy.obs_mode!r}; the grid world offers {OBS_MODES}")
    if shielded and not callable(getattr(policy, "q_values", None)):
        raise StrategyError("the shielded roll-out ranks actions by the policy's q_values, which this policy "
                            "lacks")
    task = GridTask.from_scenario(scenario)
    ids = task.vehicle_ids
    episode = GridEpisode(task, max_steps=max_steps)
    observe = Observer(policy.obs_mode)
    history = [[p] for p in episode.placements]
    seen = {tuple(episode.placements): 0}  # a vehicle is parked exactly when it is on its goal
    while not episode.success:
        driving = np.flatnonzero(episode.driving)
        obs = observe(GridFrames.from_episodes(task.walls, [episode], episode.n_vehicles))[0]
        trained = getattr(policy, "obs_shape", None)
        if trained is not None and tuple(obs.shape[1:]) != tuple(trained):  # another lot's grid
            nx, ny = task.walls.shape
            raise StrategyError(f"policy takes observations of shape {tuple(trained)}, scenario "
                                f"{scenario.name!r} gives {tuple(obs.shape[1:])} (a grid of {nx} x {ny})")
        if shielded:
            q = np.asarray(policy.q_values(obs[driving]))
            if q.shape != (len(driving), N_ACTIONS) or not np.all(np.isfinite(q)):
                raise StrategyError(f"policy returned scores of shape {q.shape} for {len(driving)} "
                                    f"observations; it must give {N_ACTIONS} finite scores per observation")
            joint = shielded_actions(task.walls, tuple(episode.placements), driving, q, seen)
        else:
            actions = np.asarray(policy.act(obs[driving]))
            if actions.shape != driving.shape or not np.all((0 <= actions) & (actions < N_ACTIONS)):
                raise StrategyError(f"policy returned actions {actions.tolist()} for {len(driving)} "
                                    f"observations; it must give one action in 0..{N_ACTIONS - 1} per "
                                    "observation")
            joint = [0] * episode.n_vehicles
            for i, a in zip(driving, actions):
                joint[i] = int(a)
        episode.step(joint)
        for i in driving:
            history[i].append(episode.placements[i])
        stuck = [ids[i] for i in range(len(ids)) if episode.driving[i]]
        state = tuple(episode.placements)
        if stuck and state in seen:
            raise StrategyError(
                f"policy roll-out in scenario {scenario.name!r}: vehicles {stuck} still not at their goals "
                f"after {_steps(episode.t)}; the joint state of step {episode.t} repeats that of step "
                f"{seen[state]}, "
                + ("and the shield found no step that does not" if shielded else
                   "so the greedy policy would loop forever"))
        if stuck and episode.truncated:
            raise StrategyError(f"policy roll-out in scenario {scenario.name!r}: vehicles {stuck} still not "
                                f"at their goals after {_steps(episode.t)} (the step cap)")
        seen[state] = episode.t
    return history


def rollout_strategy(scenario: Scenario, policy: GridPolicy, max_steps: int = MAX_STEPS,
                     shielded: bool = False) -> Strategy:
    """All vehicles' strategies from one greedy (or `shielded`) roll-out of `policy` until every vehicle has
    reached its goal.

    Raises StrategyError naming the vehicles still stuck and the step count when the policy does not resolve
    the scenario within `max_steps` steps, or as soon as the roll-out repeats a joint state.
    """
    history = _roll_out(scenario, policy, max_steps, shielded)
    return Strategy(scenario.name, "policy",
                    tuple(VehicleStrategy(vid, tuple(h)) for vid, h in zip(scenario.vehicle_ids, history)))


def rollout_for_vehicle(scenario: Scenario, policy: GridPolicy, vehicle_id: str,
                        max_steps: int = MAX_STEPS, shielded: bool = False) -> VehicleStrategy:
    """One vehicle's own strategy, from its own copy of the world in which it simulates everyone.

    The copy runs until every vehicle has arrived, not just this one: the strategy is only worth following
    if the others, simulated with the same policy, resolve too.
    """
    if vehicle_id not in scenario.vehicle_ids:
        raise StrategyError(f"scenario {scenario.name!r} has no vehicle {vehicle_id!r}; it has "
                            f"{list(scenario.vehicle_ids)}")
    history = _roll_out(scenario, policy, max_steps, shielded)
    return VehicleStrategy(vehicle_id, tuple(history[scenario.vehicle_ids.index(vehicle_id)]))
