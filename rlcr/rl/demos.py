"""Demonstrations from the exact search (DQfD) and DAgger, in which the search labels the policy's own states.

An expert transition is one driving vehicle's step along the search's optimal joint plan, in the replay
buffer's form (rlcr.rl.replay). DAgger rolls the greedy policy out, and labels every joint state of a failed
roll-out with the search's optimal joint step from there: it teaches the way back from the policy's own
mistakes, which the optimal plans alone never show.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from rlcr.grid.episode import GridEpisode, GridFrames
from rlcr.grid.observe import Observer
from rlcr.grid.world import STOP, GridTask
from rlcr.rl.config import DQNConfig
from rlcr.rl.replay import ReplayBuffer, transitions_buffer
from rlcr.rl.rewards import learning_rewards
from rlcr.rl.scenarios import demonstration_scenario, scenario_at
from rlcr.scenario import Placement, Scenario
from rlcr.strategy.core import StrategyError
from rlcr.strategy.replay import joint_actions
from rlcr.strategy.rollout import GridPolicy
from rlcr.strategy.search import SearchConfig, search_strategy


def expert_transitions(scenario: Scenario, config: DQNConfig, max_joint_steps: int | None = None,
                       max_expansions: int | None = None) -> tuple[np.ndarray, ...]:
    """Every driving vehicle's transitions along the exact search's optimal joint plan of `scenario`.

    Returns (obs, actions, returns, next_obs, discount) as the replay buffer stores them: observations of
    `config.obs_mode` as uint8, the one-step reward scaled and shaped as in training, discount 0 at the goal.
    The actions are those of `rlcr.strategy.replay.joint_actions` (Stop where the plan waits). A vehicle that
    starts on its goal is parked there, as it would be in the middle of an episode (DAgger labels such
    states). `max_joint_steps` keeps only the plan's first joint steps; `max_expansions` overrides the
    search's node budget. Raises StrategyError if the search finds no plan, or if the plan does not replay
    without a bounce.
    """
    search = SearchConfig() if max_expansions is None else SearchConfig(max_expansions=max_expansions)
    plan = joint_actions(scenario, search_strategy(scenario, search).strategy)
    task = GridTask.from_scenario(scenario)
    episode = GridEpisode(task)
    episode.driving = [start != goal for start, goal in zip(task.starts, task.goals)]
    observe = Observer(config.obs_mode)

    def observations() -> np.ndarray:
        frames = GridFrames.from_episodes(task.walls, [episode], episode.n_vehicles)
        return observe(frames)[0].astype(np.uint8)

    obs, rows = observations(), []
    for joint in plan[:max_joint_steps]:
        driving = np.flatnonzero(episode.driving)
        step = episode.step(list(joint))
        if step.wall_hit.any() or step.collided.any():
            raise StrategyError(f"scenario {scenario.name!r}: the search's plan bounces in the grid world")
        next_obs = observations()
        rows += [(obs[i], joint[i], step.rewards[i], next_obs[i], step.reached[i]) for i in driving]
        obs = next_obs
    if max_joint_steps is None and not episode.success:
        raise StrategyError(f"scenario {scenario.name!r}: the search's plan leaves vehicles short of their "
                            "goals")
    o, a, r, nxt, reached = (np.array(column) for column in zip(*rows))
    returns = learning_rewards(config, r, o, nxt, reached)
    return o, a.astype(np.int64), returns.astype(np.float32), nxt, np.where(reached, 0.0, config.gamma)


def generate_demonstrations(config: DQNConfig, say: Callable[[str], None] = print) -> ReplayBuffer:
    """A buffer holding exactly the expert transitions of `config.demo_scenarios` random training scenarios.

    The scenarios come from `demonstration_scenario` with a generator of their own seeded by config.seed. The
    rare walk-start scenario the search cannot resolve is skipped and counted.
    """
    rng = np.random.default_rng([config.seed, 3])
    parts, skipped, started = [], 0, time.perf_counter()
    for _ in range(config.demo_scenarios):
        try:
            parts.append(expert_transitions(demonstration_scenario(config, rng), config))
        except StrategyError:
            skipped += 1
    demos = transitions_buffer(parts)
    say(f"{demos.size} expert transitions from {len(parts)} searched scenarios ({skipped} without a plan "
        f"skipped) in {time.perf_counter() - started:.0f} s")
    return demos


def greedy_visited_states(scenario: Scenario, policy: GridPolicy,
                          max_steps: int) -> tuple[list[tuple[Placement, ...]], bool]:
    """The joint states a greedy roll-out of `policy` visits in `scenario`, the start first, until it
    resolves, repeats a joint state (it would loop forever) or reaches `max_steps`; and whether it
    resolved."""
    task = GridTask.from_scenario(scenario)
    episode = GridEpisode(task, max_steps=max_steps)
    observe = Observer(policy.obs_mode)
    visited = [tuple(episode.placements)]
    while not episode.done:
        driving = np.flatnonzero(episode.driving)
        obs = observe(GridFrames.from_episodes(task.walls, [episode], episode.n_vehicles))[0]
        joint = [STOP] * episode.n_vehicles
        for i, a in zip(driving, policy.act(obs[driving])):
            joint[i] = int(a)
        episode.step(joint)
        state = tuple(episode.placements)
        if state in visited:
            break
        visited.append(state)
    return visited, episode.success


def dagger_round(config: DQNConfig, policy: GridPolicy, round_index: int,
                 say: Callable[[str], None] = print) -> list[tuple]:
    """The expert transitions of one DAgger round: the search's optimal first joint step from every joint
    state of every failed greedy roll-out of `policy` on `config.dagger_scenarios` fresh training scenarios.

    The scenarios come from `demonstration_scenario` with a generator seeded by (config.seed, round_index), so
    each round sees new ones. Resolved roll-outs are not labelled: their states already lead to the goals.
    """
    rng = np.random.default_rng([config.seed, 4, round_index])
    parts, resolved, skipped, started = [], 0, 0, time.perf_counter()
    for _ in range(config.dagger_scenarios):
        scenario = demonstration_scenario(config, rng)
        states, success = greedy_visited_states(scenario, policy, config.max_episode_steps)
        resolved += success
        if success:
            continue
        for placements in states:
            try:
                parts.append(expert_transitions(scenario_at(scenario, placements), config, 1,
                                                config.dagger_search_expansions))
            except StrategyError:
                skipped += 1
    n_transitions = sum(len(part[1]) for part in parts)
    say(f"DAgger round {round_index}: the greedy policy resolved {resolved}/{config.dagger_scenarios} "
        f"training scenarios; {n_transitions} expert transitions from {len(parts)} states of the failed ones "
        f"({skipped} the search could not solve skipped) in {time.perf_counter() - started:.0f} s")
    return parts
