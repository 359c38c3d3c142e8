"""Deep Q-learning of the shared grid-world policy, in one readable file (CleanRL style).

One Q-network is shared by every vehicle of every parallel copy of the world (paper section III-D): each
vehicle is one slot of a vector of worlds, it sees the world from its own point of view, and all slots'
transitions go into one replay buffer. The learner is double DQN with a target network, a Huber loss, Adam
and gradient clipping.

Rewards: the environment reports the paper's values (+10000 goal, -1000 collision, -1 per step, -10 stop,
minus the distance to the goal). The learner multiplies them by `reward_scale` (1e-3 by default) so that the
Q-values stay of order 1-10; the greedy policy does not change under a positive scaling of the rewards.

For learning only, a potential-based shaping term (`potential_shaping`) rewards progress towards the goal; it
leaves the optimal policy unchanged and gives a signal long before the first goal is reached.

Steps: `env_steps` counts vehicle transitions (one per live slot per world step), the unit of the replay
buffer and of the paper's 5e7-1e8 training steps.
"""

from __future__ import annotations

import csv
import itertools
import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from rlcr.errors import RlcrError
from rlcr.grid.observe import GRID_CHANNELS
from rlcr.grid.world import N_ACTIONS, STOP, apply_action, in_conflict
from rlcr.rl.config import TRAIN_SEED_BOUND, ConfigError, DQNConfig, save_config
from rlcr.rl.files import CHECKPOINT_FORMAT, MODEL_FORMAT, read_torch_file
from rlcr.rl.networks import build_network
from rlcr.rl.policy import GreedyPolicy, save_model
from rlcr.scenario import Placement, Scenario, load_scenario, random_scenario, task_from_placements

# ---------------------------------------------------------------- replay buffer


@dataclass(frozen=True)
class Batch:
    obs: torch.Tensor  # uint8 (B, C, H, W)
    actions: torch.Tensor  # int64 (B,)
    returns: torch.Tensor  # float32 (B,): scaled n-step return r_0 + gamma r_1 + ... + gamma^(m-1) r_(m-1)
    next_obs: torch.Tensor  # uint8 (B, C, H, W): the true observation m steps later, also at episode ends
    discount: torch.Tensor  # float32 (B,): gamma^m, or 0 where the vehicle reached its goal (no bootstrap)


class ReplayBuffer:
    """A ring buffer of vehicle transitions; observations are stored as uint8 to keep it small."""

    def __init__(self, capacity: int, obs_shape: Sequence[int]):
        self.capacity = capacity
        self.obs = np.zeros((capacity, *obs_shape), dtype=np.uint8)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=np.uint8)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.returns = np.zeros(capacity, dtype=np.float32)
        self.discount = np.zeros(capacity, dtype=np.float32)
        self.size = 0
        self.cursor = 0

    def add(self, obs: np.ndarray, actions: np.ndarray, returns: np.ndarray, next_obs: np.ndarray,
            discount: np.ndarray) -> None:
        """Append a batch of transitions (first axis), overwriting the oldest once full."""
        n = len(actions)
        idx = (self.cursor + np.arange(n)) % self.capacity
        self.obs[idx] = obs
        self.next_obs[idx] = next_obs
        self.actions[idx] = actions
        self.returns[idx] = returns
        self.discount[idx] = discount
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        idx = rng.integers(0, self.size, size=batch_size)
        return Batch(torch.from_numpy(self.obs[idx]), torch.from_numpy(self.actions[idx]),
                     torch.from_numpy(self.returns[idx]), torch.from_numpy(self.next_obs[idx]),
                     torch.from_numpy(self.discount[idx]))


class NStepCollector:
    """Turns every slot's stream of one-step transitions into n-step transitions (n = 1: plain DQN).

    A slot's pending steps are emitted once n of them are in, and all at once when its vehicle's episode ends
    (goal reached: no bootstrap; episode cap: bootstrap from the true last observation).
    """

    def __init__(self, n_slots: int, n: int, gamma: float):
        self.n = n
        self.gamma = gamma
        self.pending: list[list[tuple[np.ndarray, int, float]]] = [[] for _ in range(n_slots)]

    def _emit(self, items, next_obs: np.ndarray, reached: bool, out: list) -> None:
        ret = 0.0
        for k, (_, _, r) in enumerate(items):
            ret += self.gamma ** k * r
        obs, action, _ = items[0]
        out.append((obs, action, ret, next_obs, 0.0 if reached else self.gamma ** len(items)))

    def add(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_obs: np.ndarray,
            active: np.ndarray, terminated: np.ndarray, truncated: np.ndarray) -> list:
        """The transitions that are complete after this step, as (obs, action, return, next_obs, discount)."""
        out: list = []
        for s in np.flatnonzero(active):
            queue = self.pending[s]
            queue.append((obs[s], int(actions[s]), float(rewards[s])))
            if terminated[s] or truncated[s]:
                while queue:
                    self._emit(queue, next_obs[s], bool(terminated[s]), out)
                    queue.pop(0)
            elif len(queue) == self.n:
                self._emit(queue, next_obs[s], False, out)
                queue.pop(0)
        return out


# ---------------------------------------------------------------- learning


def double_dqn_loss(online: nn.Module, target: nn.Module, batch: Batch) -> torch.Tensor:
    """Huber loss of Q(s, a) against R + gamma^m Q_target(s', argmax_a' Q_online(s', a')) (double DQN)."""
    with torch.no_grad():
        next_actions = online(batch.next_obs).argmax(dim=1, keepdim=True)
        next_q = target(batch.next_obs).gather(1, next_actions).squeeze(1)
        td_target = batch.returns + batch.discount * next_q
    q = online(batch.obs).gather(1, batch.actions.unsqueeze(1)).squeeze(1)
    return F.smooth_l1_loss(q, td_target)


def large_margin_loss(q: torch.Tensor, expert_actions: torch.Tensor, margin: float) -> torch.Tensor:
    """DQfD's supervised loss J_E = max_a [Q(s, a) + margin [a != a_E]] - Q(s, a_E), averaged over the batch.

    It is 0 exactly when the expert's action beats every other by at least `margin`, so the greedy policy
    copies the expert on its states while the Q-values stay free to follow the TD targets.
    """
    margins = torch.full_like(q, margin).scatter_(1, expert_actions.unsqueeze(1), 0.0)
    return ((q + margins).max(dim=1).values - q.gather(1, expert_actions.unsqueeze(1)).squeeze(1)).mean()


def gradient_step(online: nn.Module, target: nn.Module, optimizer: torch.optim.Optimizer, batch: Batch,
                  max_grad_norm: float, n_expert: int = 0, margin: float = 0.8, expert_weight: float = 1.0) -> float:
    """One Adam step on the double-DQN loss with clipped gradients; returns the loss before the step.

    The first `n_expert` rows of the batch are demonstrations: they add `expert_weight` times the large-margin
    loss on their actions (DQfD).
    """
    loss = double_dqn_loss(online, target, batch)
    if n_expert:
        loss = loss + expert_weight * large_margin_loss(online(batch.obs[:n_expert]), batch.actions[:n_expert],
                                                        margin)
    optimizer.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(online.parameters(), max_grad_norm)
    optimizer.step()
    return float(loss.item())


def update_target(online: nn.Module, target: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for p_t, p in zip(target.parameters(), online.parameters()):
            p_t.mul_(1.0 - tau).add_(p, alpha=tau)


_EGO = [GRID_CHANNELS.index(name) for name in ("ego front", "ego back", "ego goal front", "ego goal back")]


def ego_goal_distance(obs: np.ndarray) -> np.ndarray:
    """Per `grid` observation, the grid distance from the ego's centre to its goal's centre (as in the reward)."""
    b, _, h, w = obs.shape
    flat = obs[:, _EGO].reshape(b, 4, h * w).argmax(axis=2)
    rows, cols = np.divmod(flat, w)
    ego = np.stack([rows[:, 0] + rows[:, 1], cols[:, 0] + cols[:, 1]], axis=1) / 2
    goal = np.stack([rows[:, 2] + rows[:, 3], cols[:, 2] + cols[:, 3]], axis=1) / 2
    return np.hypot(*(ego - goal).T)


def shaping_bonus(weight: float, gamma: float, obs: np.ndarray, next_obs: np.ndarray,
                  terminated: np.ndarray) -> np.ndarray:
    """Potential-based shaping gamma * phi(o') - phi(o) with phi = -weight * ego_goal_distance, phi = 0 at the
    goal. Adding it to the rewards leaves the optimal policy unchanged (Ng, Harada and Russell, 1999)."""
    phi = -weight * ego_goal_distance(obs)
    phi_next = np.where(terminated, 0.0, -weight * ego_goal_distance(next_obs))
    return gamma * phi_next - phi


def linear_epsilon(config: DQNConfig, env_steps: int) -> float:
    span = config.epsilon_fraction * config.total_steps
    frac = 1.0 if span <= 0 else min(1.0, env_steps / span)
    return config.epsilon_start + frac * (config.epsilon_end - config.epsilon_start)


def epsilon_greedy(q_values: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
    """Greedy actions, each replaced by a uniform random one with probability epsilon."""
    actions = q_values.argmax(axis=1)
    explore = rng.random(len(actions)) < epsilon
    actions[explore] = rng.integers(0, q_values.shape[1], size=int(explore.sum()))
    return actions


# ---------------------------------------------------------------- scenarios


def paper_subsets() -> dict[int, list[Scenario]]:
    """Every non-empty sub-scenario of paper-4v, by vehicle count (paper-3v and paper-2v are among them)."""
    full = load_scenario("paper-4v")
    out: dict[int, list[Scenario]] = {}
    for k in range(1, len(full.vehicles) + 1):
        out[k] = [full.subset(ids, name=f"paper-{'-'.join(ids)}")
                  for ids in itertools.combinations(full.vehicle_ids, k)]
    return out


def with_random_starts(scenario: Scenario, rng: np.random.Generator, max_walk: int) -> Scenario:
    """The scenario's goals with starts a random walk of 1..max_walk grid moves away from them.

    Near-goal starts let the learner find the goal reward early, and the walk lengths spread the starts
    over the lot; the walks stay off walls and never conflict with the starts of earlier vehicles. For grid
    training only: the metric start poses follow the cells but are not checked for clearance.
    """
    walls = scenario.lot.walls
    nx, ny = walls.shape
    placed: list[Placement] = []

    def free(q: Placement) -> bool:
        return (all(0 <= c[0] < nx and 0 <= c[1] < ny and not walls[c] for c in q.cells)
                and not any(in_conflict(q, other) for other in placed))

    tasks = []
    for v in scenario.vehicles:
        p = v.grid_goal
        for _ in range(int(rng.integers(1, max_walk + 1))):
            moves = [q for q in (apply_action(p, a) for a in range(1, N_ACTIONS)) if free(q)]
            if not moves:
                break
            p = moves[int(rng.integers(len(moves)))]
        if p == v.grid_goal or not free(p):
            return scenario  # no free start near this goal: keep the scenario's own starts
        placed.append(p)
        tasks.append(task_from_placements(v.id, scenario.lot, p, v.grid_goal))
    return replace(scenario, name=f"{scenario.name}-walk-starts", vehicles=tuple(tasks))


class ScenarioSampler:
    """Draws the scenario of each new training episode, as `config.scenarios` says, from the vector env's seeded
    generator (so runs are reproducible). `progress` (0..1, the fraction of the training budget used) drives
    the curriculum of random scenarios.
    """

    def __init__(self, config: DQNConfig):
        self.config = config
        self.progress = 0.0
        self._paper = paper_subsets()
        self._full = self._paper[4][0]

    def max_vehicles(self) -> int:
        c = self.config
        if c.curriculum_fraction <= 0:
            return c.random_max_vehicles
        grown = 1 + math.floor(self.progress / c.curriculum_fraction * c.random_max_vehicles)
        return int(min(c.random_max_vehicles, grown))

    def _paper_mix(self, rng: np.random.Generator) -> Scenario:
        w = np.array(self.config.paper_mix_weights)
        k = int(rng.choice(4, p=w / w.sum())) + 1
        options = self._paper[k]
        scenario = options[int(rng.integers(len(options)))]
        if rng.random() < self.config.random_start_fraction:
            return with_random_starts(scenario, rng, self.config.start_walk_max)
        return scenario

    def __call__(self, rng: np.random.Generator) -> Scenario:
        source = self.config.scenarios
        if source == "paper-4v":
            return self._full
        if source == "paper-mix" or rng.random() < self.config.random_paper_fraction:
            return self._paper_mix(rng)
        n = int(rng.integers(1, self.max_vehicles() + 1))
        scenario = random_scenario(n, int(rng.integers(TRAIN_SEED_BOUND)))
        if rng.random() < self.config.random_start_fraction:
            return with_random_starts(scenario, rng, self.config.start_walk_max)
        return scenario


# ---------------------------------------------------------------- demonstrations from the exact search


def expert_transitions(scenario: Scenario, config: DQNConfig, max_joint_steps: int | None = None,
                       max_expansions: int | None = None) -> tuple[np.ndarray, ...]:
    """Every driving vehicle's transitions along the exact search's optimal joint plan of `scenario`.

    Returns (obs, actions, returns, next_obs, discount) as the replay buffer stores them: observations of
    `config.obs_mode` as uint8, the one-step reward scaled and shaped as in training, discount 0 at the goal.
    The actions are those of `rlcr.strategy.replay.joint_actions` (Stop where the plan waits). A vehicle that
    starts on its goal is parked there, as it would be in the middle of an episode (DAgger labels such
    states). `max_joint_steps` keeps only the plan's first joint steps; `max_expansions` overrides the search's
    node budget. Raises StrategyError if the search finds no plan, or if the plan does not replay without a
    bounce.
    """
    from rlcr.grid.episode import GridEpisode, GridFrames
    from rlcr.grid.observe import Observer
    from rlcr.grid.world import GridTask
    from rlcr.strategy.core import StrategyError
    from rlcr.strategy.replay import joint_actions
    from rlcr.strategy.search import SearchConfig, search_strategy

    search = SearchConfig() if max_expansions is None else SearchConfig(max_expansions=max_expansions)
    plan = joint_actions(scenario, search_strategy(scenario, search).strategy)
    task = GridTask.from_scenario(scenario)
    episode = GridEpisode(task)
    episode.driving = [start != goal for start, goal in zip(task.starts, task.goals)]
    observe = Observer(config.obs_mode)

    def observations() -> np.ndarray:
        return observe(GridFrames.from_episodes(task.walls, [episode], episode.n_vehicles))[0].astype(np.uint8)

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
        raise StrategyError(f"scenario {scenario.name!r}: the search's plan leaves vehicles short of their goals")
    o, a, r, nxt, reached = (np.array(column) for column in zip(*rows))
    returns = r * config.reward_scale
    if config.potential_shaping:
        returns = returns + shaping_bonus(config.potential_shaping, config.gamma, o, nxt, reached)
    return o, a.astype(np.int64), returns.astype(np.float32), nxt, np.where(reached, 0.0, config.gamma)


def demonstration_scenario(config: DQNConfig, rng: np.random.Generator) -> Scenario:
    """A random training scenario as the demonstrations draw them: 1 to random_max_vehicles vehicles (uniform),
    a seed below TRAIN_SEED_BOUND, and with probability random_start_fraction starts a random walk from the goals."""
    scenario = random_scenario(int(rng.integers(1, config.random_max_vehicles + 1)), int(rng.integers(TRAIN_SEED_BOUND)))
    if rng.random() < config.random_start_fraction:
        scenario = with_random_starts(scenario, rng, config.start_walk_max)
    return scenario


def transitions_buffer(parts: Sequence[tuple[np.ndarray, ...]]) -> ReplayBuffer:
    """A buffer holding exactly the transitions of `parts`, each (obs, actions, returns, next_obs, discount)."""
    o, a, r, nxt, d = (np.concatenate(column) for column in zip(*parts))
    buffer = ReplayBuffer(len(a), o.shape[1:])
    buffer.add(o, a, r, nxt, d)
    return buffer


def buffer_contents(buffer: ReplayBuffer) -> tuple[np.ndarray, ...]:
    """The stored transitions of `buffer` as (obs, actions, returns, next_obs, discount), oldest slot first."""
    n = buffer.size
    return buffer.obs[:n], buffer.actions[:n], buffer.returns[:n], buffer.next_obs[:n], buffer.discount[:n]


def generate_demonstrations(config: DQNConfig, say: Callable[[str], None] = print) -> ReplayBuffer:
    """A buffer holding exactly the expert transitions of `config.demo_scenarios` random training scenarios.

    The scenarios come from `demonstration_scenario` with a generator of their own seeded by config.seed. The
    rare walk-start scenario the search cannot resolve is skipped and counted.
    """
    from rlcr.strategy.core import StrategyError

    rng = np.random.default_rng([config.seed, 3])
    parts, skipped, started = [], 0, time.perf_counter()
    for _ in range(config.demo_scenarios):
        try:
            parts.append(expert_transitions(demonstration_scenario(config, rng), config))
        except StrategyError:
            skipped += 1
    demos = transitions_buffer(parts)
    say(f"{demos.size} expert transitions from {len(parts)} searched scenarios ({skipped} without a plan skipped) "
        f"in {time.perf_counter() - started:.0f} s")
    return demos


# ---------------------------------------------------------------- DAgger: the search labels the policy's own states


def scenario_at(scenario: Scenario, placements: Sequence[Placement]) -> Scenario:
    """`scenario` with every vehicle started on `placements` (one per vehicle; a vehicle on its goal is parked).
    For grid training only: the metric start poses follow the cells but are not checked for clearance."""
    tasks = tuple(task_from_placements(v.id, scenario.lot, p, v.grid_goal) for v, p in zip(scenario.vehicles, placements))
    return replace(scenario, name=f"{scenario.name}-state", vehicles=tasks)


def greedy_visited_states(scenario: Scenario, policy, max_steps: int) -> tuple[list[tuple[Placement, ...]], bool]:
    """The joint states a greedy roll-out of `policy` visits in `scenario`, the start first, until it resolves,
    repeats a joint state (it would loop forever) or reaches `max_steps`; and whether it resolved."""
    from rlcr.grid.episode import GridEpisode, GridFrames
    from rlcr.grid.observe import Observer
    from rlcr.grid.world import GridTask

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


def dagger_round(config: DQNConfig, policy, round_index: int, say: Callable[[str], None] = print) -> list[tuple]:
    """The expert transitions of one DAgger round: the search's optimal first joint step from every joint state
    of every failed greedy roll-out of `policy` on `config.dagger_scenarios` fresh training scenarios.

    The scenarios come from `demonstration_scenario` with a generator seeded by (config.seed, round_index), so
    each round sees new ones. Resolved roll-outs are not labelled: their states already lead to the goals.
    """
    from rlcr.strategy.core import StrategyError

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
    say(f"DAgger round {round_index}: the greedy policy resolved {resolved}/{config.dagger_scenarios} training "
        f"scenarios; {sum(len(part[1]) for part in parts)} expert transitions from {len(parts)} states of the "
        f"failed ones ({skipped} the search could not solve skipped) in {time.perf_counter() - started:.0f} s")
    return parts


def concat_batches(first: Batch, second: Batch) -> Batch:
    """The rows of `first`, then those of `second`."""
    return Batch(*(torch.cat([getattr(first, f.name), getattr(second, f.name)]) for f in fields(Batch)))


# ---------------------------------------------------------------- greedy evaluation


@dataclass(frozen=True)
class EvalResult:
    """A greedy roll-out of one scenario (`rlcr.strategy.rollout`): resolved when every vehicle reached its goal
    and the strategy replays through the grid world without a wall hit or a bounce."""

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


def greedy_evaluation(policy, scenario: Scenario | str, max_steps: int = 100, shielded: bool = False) -> EvalResult:
    """Roll `policy` (obs_mode, act) out greedily (or `shielded`, rlcr.strategy.rollout) for all vehicles of
    `scenario` and check the strategy."""
    from rlcr.strategy.core import StrategyError
    from rlcr.strategy.replay import replay_strategy
    from rlcr.strategy.rollout import rollout_strategy

    scenario = load_scenario(scenario)
    try:
        strategy = rollout_strategy(scenario, policy, max_steps, shielded)
        replay_strategy(scenario, strategy)
    except StrategyError as exc:
        return EvalResult(scenario.name, None, str(exc))
    return EvalResult(scenario.name, dict(strategy.lengths))


# ---------------------------------------------------------------- training run

TRAIN_LOG_FIELDS = ("env_steps", "world_steps", "wall_time", "episode", "scenario", "n_vehicles", "episode_return",
                    "success", "reached", "length", "epsilon", "loss")
EVAL_LOG_FIELDS = ("env_steps", "wall_time", "scenario", "resolved", "lengths", "problem")


@dataclass
class TrainResult:
    """What a training run did; `first_resolved` maps a scenario to (env_steps, wall_time) of its first greedy
    resolution."""

    config: DQNConfig
    env_steps: int
    world_steps: int
    gradient_steps: int
    wall_time: float
    episodes: int
    first_resolved: dict[str, tuple[int, float]] = field(default_factory=dict)
    final_evals: list[EvalResult] = field(default_factory=list)
    net: nn.Module | None = None  # the trained online network
    model_path: Path | None = None


@dataclass
class _Progress:
    """The counters of a run, saved in checkpoints."""

    env_steps: int = 0
    world_steps: int = 0
    gradient_steps: int = 0
    episodes: int = 0
    wall_time: float = 0.0
    next_eval: int = 0
    next_checkpoint: int = 0
    first_resolved: dict = field(default_factory=dict)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def train(config: DQNConfig, out_dir: str | Path | None = None, resume: bool = False, progress_bar: bool = True,
          log: Callable[[str], None] | None = None) -> TrainResult:
    """Train the shared Q-network; with `out_dir`, write logs, checkpoints, the curve and the model there.

    `resume` continues from `out_dir/checkpoint.pt` (weights, optimizer, counters and generators; the replay
    buffer is not saved, so it refills for `learning_starts` transitions before learning resumes).

    With `demo_scenarios`, the expert transitions of the exact search are generated first (a resumed run
    regenerates the same ones from the seed), a fresh run pre-trains on them for `demo_pretrain_steps`, then
    runs `dagger_rounds` rounds of DAgger (`dagger_round`), each adding the search's labels of the greedy
    policy's failed roll-outs to them and training `dagger_steps` more steps; every later batch takes
    `demo_batch_fraction` of its rows from them (DQfD).
    """
    from tqdm import tqdm

    from rlcr.grid.gym import SharedPolicyVectorEnv
    torch.set_num_threads(config.torch_threads)
    seed_everything(config.seed)
    out = Path(out_dir) if out_dir is not None else None
    say = log or (lambda message: tqdm.write(message))

    sampler = ScenarioSampler(config)
    env = SharedPolicyVectorEnv(sampler, n_worlds=config.n_worlds, max_vehicles=4, obs_mode=config.obs_mode,
                                max_steps=config.max_episode_steps, seed=config.seed)
    obs_shape = env.obs_shape
    online = build_network(config.network, obs_shape)
    target = build_network(config.network, obs_shape)
    target.load_state_dict(online.state_dict())
    optimizer = torch.optim.Adam(online.parameters(), lr=config.learning_rate)
    buffer = ReplayBuffer(config.buffer_size, obs_shape)
    collector = NStepCollector(env.n_slots, config.n_step, config.gamma)
    explore_rng = np.random.default_rng([config.seed, 1])
    batch_rng = np.random.default_rng([config.seed, 2])
    state = _Progress()
    reset_seed: int | None = config.seed

    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    if resume:
        if out is None:
            raise ConfigError("resume needs an output folder holding checkpoint.pt")
        if config.dagger_rounds:
            raise ConfigError("a run with DAgger cannot be resumed: its labelled states came from the policy "
                              "during training and are not in the checkpoint")
        ckpt = _load_checkpoint(out / "checkpoint.pt", config, online, optimizer)
        online.load_state_dict(ckpt.online)
        target.load_state_dict(ckpt.target)
        optimizer.load_state_dict(ckpt.optimizer)
        state = ckpt.progress
        explore_rng.bit_generator.state = ckpt.explore_rng
        batch_rng.bit_generator.state = ckpt.batch_rng
        torch.set_rng_state(ckpt.torch_rng)
        env.rng.bit_generator.state = ckpt.env_rng
        reset_seed = None
        say(f"resumed from {out / 'checkpoint.pt'} at {state.env_steps} env steps")
    if out is not None:
        save_config(config, out / "config.toml")
    train_log = _CsvLog(out / "train.csv", TRAIN_LOG_FIELDS, append=resume) if out is not None else None
    eval_log = _CsvLog(out / "eval.csv", EVAL_LOG_FIELDS, append=resume) if out is not None else None

    started = time.perf_counter() - state.wall_time  # the wall time includes the demonstrations
    demos = generate_demonstrations(config, say) if config.demo_scenarios else None
    n_demo_rows = round(config.demo_batch_fraction * config.batch_size) if demos is not None else 0
    policy = GreedyPolicy(online, config.obs_mode, tuple(obs_shape))

    def train_on_demonstrations(n_steps: int, phase: str) -> None:
        for _ in range(n_steps):
            loss = gradient_step(online, target, optimizer, demos.sample(config.batch_size, batch_rng),
                                 config.max_grad_norm, config.batch_size, config.demo_margin, config.demo_loss_weight)
            state.gradient_steps += 1
            if state.gradient_steps % config.target_update_period == 0:
                update_target(online, target, config.tau)
            if state.gradient_steps % 1000 == 0:
                say(f"{phase}: {state.gradient_steps} gradient steps, loss {loss:.4f}")

    if demos is not None and not resume:
        train_on_demonstrations(config.demo_pretrain_steps, "pre-training on demonstrations")
        for round_index in range(config.dagger_rounds):
            online.eval()
            labelled = dagger_round(config, policy, round_index, say)
            online.train()
            demos = transitions_buffer([buffer_contents(demos), *labelled])
            train_on_demonstrations(config.dagger_steps, f"DAgger round {round_index}")

    obs, alive = env.reset(seed=reset_seed)
    learning_from = state.env_steps + config.learning_starts if resume else config.learning_starts
    recent_losses: list[float] = []
    evals: list[EvalResult] = []
    bar = tqdm(total=config.total_steps, initial=min(state.env_steps, config.total_steps), unit="step",
               disable=not progress_bar, dynamic_ncols=True)

    def run_evaluation() -> bool:
        nonlocal evals
        online.eval()
        evals = [greedy_evaluation(policy, name, config.eval_max_steps) for name in config.eval_scenarios]
        online.train()
        now = time.perf_counter() - started
        for e in evals:
            if e.resolved and e.scenario not in state.first_resolved:
                state.first_resolved[e.scenario] = (state.env_steps, now)
            if eval_log is not None:
                eval_log.write(env_steps=state.env_steps, wall_time=round(now, 2), scenario=e.scenario,
                               resolved=int(e.resolved), problem=e.problem or "",
                               lengths=" ".join(map(str, e.lengths.values())) if e.lengths else "")
        say(f"[{state.env_steps} steps, {now:.0f} s] " + " | ".join(e.summary() for e in evals))
        return all(e.resolved for e in evals)

    while state.env_steps < config.total_steps:
        sampler.progress = state.env_steps / config.total_steps
        epsilon = linear_epsilon(config, state.env_steps)
        with torch.no_grad():
            q = online(torch.from_numpy(obs)).numpy()
        actions = epsilon_greedy(q, epsilon, explore_rng)
        step = env.step(actions)
        act = step.active
        rewards = step.reward * config.reward_scale
        if config.potential_shaping:
            rewards[act] += shaping_bonus(config.potential_shaping, config.gamma, obs[act], step.next_obs[act],
                                          step.terminated[act])
        done = collector.add(obs, actions, rewards, step.next_obs, act, step.terminated, step.truncated)
        if done:
            o, a, ret, nxt, disc = zip(*done)
            buffer.add(np.stack(o).astype(np.uint8), np.array(a), np.array(ret), np.stack(nxt).astype(np.uint8),
                       np.array(disc))
        obs = step.obs
        n_new = int(act.sum())
        state.env_steps += n_new
        state.world_steps += 1
        bar.update(n_new)

        learn = state.env_steps >= learning_from and buffer.size >= config.batch_size
        if learn and state.world_steps % config.train_frequency == 0:
            for _ in range(config.gradient_steps):
                batch = buffer.sample(config.batch_size - n_demo_rows, batch_rng)
                if n_demo_rows:
                    batch = concat_batches(demos.sample(n_demo_rows, batch_rng), batch)
                recent_losses.append(gradient_step(online, target, optimizer, batch, config.max_grad_norm,
                                                   n_demo_rows, config.demo_margin, config.demo_loss_weight))
                state.gradient_steps += 1
                if state.gradient_steps % config.target_update_period == 0:
                    update_target(online, target, config.tau)

        for ep in step.episodes:
            state.episodes += 1
            if train_log is not None:
                train_log.write(env_steps=state.env_steps, world_steps=state.world_steps,
                                wall_time=round(time.perf_counter() - started, 2), episode=state.episodes,
                                scenario=ep.scenario, n_vehicles=len(ep.returns),
                                episode_return=round(float(ep.returns.sum()), 2), success=int(ep.success),
                                reached=round(float(np.mean(ep.reached)), 3),
                                length=ep.length, epsilon=round(epsilon, 4),
                                loss="" if not recent_losses else f"{np.mean(recent_losses):.5f}")
            recent_losses = recent_losses[-100:]

        if config.eval_period and state.env_steps >= state.next_eval:
            state.next_eval = state.env_steps + config.eval_period
            if run_evaluation() and config.stop_on_success:
                say(f"every evaluation scenario resolved after {state.env_steps} env steps; stopping")
                break
        if out is not None and config.checkpoint_period and state.env_steps >= state.next_checkpoint:
            state.next_checkpoint = state.env_steps + config.checkpoint_period
            if state.env_steps > 0:
                state.wall_time = time.perf_counter() - started
                _save_checkpoint(out / "checkpoint.pt", config, online, target, optimizer, state,
                                 explore_rng, batch_rng, env)
    bar.close()
    state.wall_time = time.perf_counter() - started
    if not evals or state.env_steps >= config.total_steps:
        run_evaluation()
    result = TrainResult(config, state.env_steps, state.world_steps, state.gradient_steps, state.wall_time,
                         state.episodes, dict(state.first_resolved), evals, online)
    if out is not None:
        for handle in (train_log, eval_log):
            handle.close()
        _save_checkpoint(out / "checkpoint.pt", config, online, target, optimizer, state, explore_rng,
                         batch_rng, env)
        plot_learning_curve(out / "train.csv", out / "eval.csv", out / "learning_curve.png")
        result.model_path = _save_trained_model(out / "model.pt", online, config, result, tuple(obs_shape))
    return result


# ---------------------------------------------------------------- files of a run


class _CsvLog:
    def __init__(self, path: Path, columns: Sequence[str], append: bool):
        exists = append and path.exists()
        self._file = open(path, "a" if exists else "w", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._file, fieldnames=list(columns))
        if not exists:
            self._writer.writeheader()

    def write(self, **row) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


CHECKPOINT_FORMAT_VERSION = 1
"""Version 1: tensors and plain data only, read with weights_only=True. Older checkpoints (no format entry)
needed a full unpickler, which runs whatever code a file names, and are refused."""
CHECKPOINT_ENTRIES = ("format", "version", "config", "online", "target", "optimizer", "progress",
                      "explore_rng", "batch_rng", "env_rng", "torch_rng")
ADAM_STATE_KEYS = frozenset({"step", "exp_avg", "exp_avg_sq"})
"""What Adam (without amsgrad, as `train` builds it) keeps per parameter."""
RNG_INT_BOUND = 2 ** 128
"""The integers of a PCG64 state (state and increment) are 128-bit."""


class CheckpointError(ConfigError, RlcrError):
    """A checkpoint a run cannot resume from; the message names the file and the problem."""


@dataclass(frozen=True)
class Checkpoint:
    """The checked contents of a checkpoint: what resuming restores (the replay buffer is not saved)."""

    online: dict[str, torch.Tensor]
    target: dict[str, torch.Tensor]
    optimizer: dict  # for Optimizer.load_state_dict: the saved moments, the hyperparameters of the config
    progress: _Progress
    explore_rng: dict  # numpy bit_generator states: dicts of strings and ints
    batch_rng: dict
    env_rng: dict
    torch_rng: torch.Tensor  # uint8, as torch.get_rng_state() gives it


def _save_checkpoint(path: Path, config: DQNConfig, online: nn.Module, target: nn.Module,
                     optimizer: torch.optim.Optimizer, state: _Progress, explore_rng: np.random.Generator,
                     batch_rng: np.random.Generator, env) -> None:
    """Write the run's state as tensors and plain data (readable with weights_only=True)."""
    tmp = path.with_suffix(".tmp")
    torch.save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_FORMAT_VERSION, "config": config.to_dict(),
                "online": dict(online.state_dict()), "target": dict(target.state_dict()),
                "optimizer": optimizer.state_dict(), "progress": asdict(state),
                "explore_rng": explore_rng.bit_generator.state, "batch_rng": batch_rng.bit_generator.state,
                "env_rng": env.rng.bit_generator.state, "torch_rng": torch.get_rng_state()}, tmp)
    tmp.replace(path)  # a crash mid-write never leaves a broken checkpoint behind


def _load_checkpoint(path: Path, config: DQNConfig, online: nn.Module,
                     optimizer: torch.optim.Optimizer) -> Checkpoint:
    """The checked checkpoint of a run of `config` training `online` with `optimizer` (both fresh).

    Read with weights_only=True (no code in the file runs), then every entry is checked against the run it
    is to continue: the config (only total_steps may differ), the weights' names, shapes and dtypes, Adam's
    moments, the counters and the generator states. Raises CheckpointError naming the problem.
    """
    if not path.exists():
        raise CheckpointError(f"cannot resume: {path} does not exist")

    def bad(problem: str) -> CheckpointError:
        return CheckpointError(f"{path}: {problem}")

    data = read_torch_file(path, "checkpoint", CheckpointError)
    if not isinstance(data, dict):
        raise bad(f"not an rlcr training checkpoint (it holds a {type(data).__name__})")
    if data.get("format") == MODEL_FORMAT:
        raise bad("a model file, not a training checkpoint (a run resumes from the checkpoint.pt it wrote)")
    if "format" not in data and {"online", "optimizer", "progress"} <= set(data):
        raise bad("a checkpoint of an older rlcr, which only a loader that may run code could read; it is "
                  "refused: start the run afresh (its model.pt still loads)")
    if data.get("format") != CHECKPOINT_FORMAT:
        raise bad(f"not an rlcr training checkpoint (no format {CHECKPOINT_FORMAT!r})")
    if data.get("version") != CHECKPOINT_FORMAT_VERSION:
        raise bad(f"checkpoint format version {data.get('version')!r}, this rlcr reads version "
                  f"{CHECKPOINT_FORMAT_VERSION}")
    if set(data) != set(CHECKPOINT_ENTRIES):
        missing = sorted(set(CHECKPOINT_ENTRIES) - set(data))
        extra = sorted(map(str, set(data) - set(CHECKPOINT_ENTRIES)))
        raise bad("entries " + "; ".join(f"{kind} {', '.join(names)}" for kind, names in
                                          (("missing", missing), ("unexpected", extra)) if names))

    raw = data["config"]
    if not isinstance(raw, dict) or not all(isinstance(k, str) for k in raw):
        raise bad("entry 'config' is not a table of DQNConfig fields")
    try:
        saved = DQNConfig.from_dict(raw, f"{path}: config")
    except (ConfigError, TypeError, ValueError) as exc:
        message = str(exc) if str(exc).startswith(str(path)) else f"{path}: config: {exc}"
        raise CheckpointError(message) from None
    changed = [f.name for f in fields(DQNConfig) if f.name != "total_steps"
               and getattr(saved, f.name) != getattr(config, f.name)]
    if changed:
        raise CheckpointError(f"cannot resume {path}: the config differs in {', '.join(changed)} (only "
                              "total_steps may change on resume)")

    expected = online.state_dict()
    weights = {name: _checked_weights(data[name], expected, bad, name) for name in ("online", "target")}
    rngs = [_checked_numpy_state(data[name], bad, name) for name in ("explore_rng", "batch_rng", "env_rng")]
    moments = _checked_optimizer(data["optimizer"], optimizer, bad)
    return Checkpoint(weights["online"], weights["target"], moments, _checked_progress(data["progress"], bad),
                      *rngs, _checked_torch_state(data["torch_rng"], bad))


Bad = Callable[[str], CheckpointError]


def _checked_tensor(value: object, like: torch.Tensor, bad: Bad, what: str) -> torch.Tensor:
    """`value` as a finite tensor of the shape and dtype of `like`."""
    if not isinstance(value, torch.Tensor) or value.layout != torch.strided:
        raise bad(f"{what} is a {type(value).__name__}, not a dense tensor")
    if value.shape != like.shape or value.dtype != like.dtype:
        raise bad(f"{what} is a {value.dtype} tensor of shape {tuple(value.shape)}, the network's is a "
                  f"{like.dtype} tensor of shape {tuple(like.shape)}")
    if value.is_floating_point() and not bool(torch.isfinite(value).all()):
        raise bad(f"{what} is not finite (NaN or infinite)")
    return value


def _checked_weights(value: object, expected: dict[str, torch.Tensor], bad: Bad, name: str) -> dict:
    if not isinstance(value, dict):
        raise bad(f"entry {name!r} is a {type(value).__name__}, not the network's weights")
    if set(value) != set(expected):
        odd = sorted(map(str, set(value) ^ set(expected)))
        raise bad(f"the {name} weights do not fit the network (names {', '.join(odd[:4])}"
                  f"{', ...' if len(odd) > 4 else ''} differ)")
    return {k: _checked_tensor(value[k], like, bad, f"{name} weight {k!r}") for k, like in expected.items()}


def _checked_optimizer(value: object, optimizer: torch.optim.Optimizer, bad: Bad) -> dict:
    """Adam's saved moments for `optimizer` (fresh), with its own hyperparameters (those of the config)."""
    fresh = optimizer.state_dict()
    params = [p for group in optimizer.param_groups for p in group["params"]]
    if not isinstance(value, dict) or set(value) != {"state", "param_groups"}:
        raise bad("entry 'optimizer' is not an optimizer state (state and param_groups)")
    groups = value["param_groups"]
    if (not isinstance(groups, list) or len(groups) != len(fresh["param_groups"])
            or any(not isinstance(g, dict) or g.get("params") != f["params"]
                   for g, f in zip(groups, fresh["param_groups"]))):
        raise bad(f"the optimizer's parameter groups do not fit the network's {len(params)} parameters")
    state = value["state"]
    if not isinstance(state, dict):
        raise bad("the optimizer's state is not a table of parameters")
    checked = {}
    for index, moments in state.items():
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(params):
            raise bad(f"the optimizer's state names parameter {index!r}; the network has {len(params)}")
        if not isinstance(moments, dict) or set(moments) != ADAM_STATE_KEYS:
            raise bad(f"the optimizer's state of parameter {index} is not Adam's "
                      f"({', '.join(sorted(ADAM_STATE_KEYS))})")
        step = moments["step"]
        if (not isinstance(step, torch.Tensor) or step.layout != torch.strided or step.dim() != 0
                or not step.is_floating_point() or not bool(torch.isfinite(step)) or float(step) < 0):
            raise bad(f"the optimizer's step count of parameter {index} is not a number >= 0")
        like = params[index].detach()
        mean = _checked_tensor(moments["exp_avg"], like, bad, f"Adam's exp_avg of parameter {index}")
        squares = _checked_tensor(moments["exp_avg_sq"], like, bad, f"Adam's exp_avg_sq of parameter {index}")
        if bool((squares < 0).any()):
            raise bad(f"Adam's exp_avg_sq of parameter {index} has negative entries")
        checked[index] = {"step": step, "exp_avg": mean, "exp_avg_sq": squares}
    return {"state": checked, "param_groups": fresh["param_groups"]}


def _count(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _seconds(value: object) -> bool:
    number = isinstance(value, int | float) and not isinstance(value, bool)
    return number and math.isfinite(value) and value >= 0


def _checked_progress(value: object, bad: Bad) -> _Progress:
    names = [f.name for f in fields(_Progress)]
    if not isinstance(value, dict) or set(value) != set(names):
        raise bad(f"entry 'progress' does not hold the counters {', '.join(names)}")
    for name in names:
        if name == "wall_time" and not _seconds(value[name]):
            raise bad(f"progress wall_time {value[name]!r} is not a number of seconds >= 0")
        if name not in ("wall_time", "first_resolved") and not _count(value[name]):
            raise bad(f"progress counter {name} {value[name]!r} is not a whole number >= 0")
    first = value["first_resolved"]
    if not isinstance(first, dict) or not all(
            isinstance(k, str) and isinstance(v, list | tuple) and len(v) == 2 and _count(v[0])
            and _seconds(v[1]) for k, v in first.items()):
        raise bad("progress first_resolved is not a table of scenario -> (env steps, seconds)")
    return _Progress(**{**value, "wall_time": float(value["wall_time"]),
                        "first_resolved": {k: (v[0], float(v[1])) for k, v in first.items()}})


def _checked_numpy_state(value: object, bad: Bad, name: str) -> dict:
    """A numpy PCG64 bit_generator state: of the form np.random.default_rng gives, and accepted by numpy."""
    template = np.random.default_rng(0).bit_generator.state

    def same_form(v: object, t: object) -> bool:
        if isinstance(t, dict):
            return isinstance(v, dict) and set(v) == set(t) and all(same_form(v[k], t[k]) for k in t)
        if isinstance(t, str):
            return v == t
        return isinstance(v, int) and not isinstance(v, bool) and 0 <= v < RNG_INT_BOUND

    if not same_form(value, template):
        raise bad(f"entry {name!r} is not a numpy {template['bit_generator']} generator state")
    try:
        np.random.default_rng(0).bit_generator.state = value
    except (ValueError, TypeError, KeyError, OverflowError) as exc:
        raise bad(f"entry {name!r} is not a valid generator state: {exc}") from None
    return value


def _checked_torch_state(value: object, bad: Bad) -> torch.Tensor:
    like = torch.get_rng_state()
    if (not isinstance(value, torch.Tensor) or value.layout != torch.strided or value.dtype != like.dtype
            or value.shape != like.shape):
        raise bad(f"entry 'torch_rng' is not torch's generator state ({like.numel()} values of {like.dtype})")
    try:
        torch.Generator().set_state(value)
    except RuntimeError as exc:
        raise bad(f"entry 'torch_rng' is not a valid generator state: {str(exc).splitlines()[0]}") from None
    return value


def plot_learning_curve(train_csv: Path, eval_csv: Path, png: Path) -> Path:
    """Success rate and mean return of training episodes, the loss, and the greedy evaluations, over env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def read(path: Path) -> list[dict]:
        with open(path, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))

    rows, evals = read(train_csv), read(eval_csv)
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    if rows:
        steps = np.array([float(r["env_steps"]) for r in rows])
        window = max(1, len(rows) // 50)
        kernel = np.ones(window) / window

        def smooth(v: np.ndarray) -> np.ndarray:
            return np.convolve(v, kernel, mode="valid")

        success = np.array([float(r["success"]) for r in rows])
        returns = np.array([float(r["episode_return"]) / max(1, int(r["n_vehicles"])) for r in rows])
        axes[0].plot(steps[window - 1:], smooth(success), label=f"training episodes (mean of {window})")
        axes[1].plot(steps[window - 1:], smooth(returns))
        with_loss = [(s, float(r["loss"])) for s, r in zip(steps, rows) if r["loss"]]
        if with_loss:
            axes[2].semilogy(*zip(*with_loss), lw=0.8)
    for name in sorted({e["scenario"] for e in evals}):
        pts = [(float(e["env_steps"]), float(e["resolved"])) for e in evals if e["scenario"] == name]
        axes[0].plot(*zip(*pts), "o-", ms=3, lw=0.8, alpha=0.7, label=f"greedy {name} resolved")
    axes[0].set_ylabel("success")
    axes[0].legend(fontsize=8, loc="lower right")
    axes[1].set_ylabel("return per vehicle\n(paper's rewards)")
    axes[2].set_ylabel("Huber loss")
    axes[2].set_xlabel("env steps (vehicle transitions)")
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png


def machine_summary(threads: int) -> str:
    import os
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} with {threads} thread(s), {platform.system()}"


def model_card(result: TrainResult, title: str) -> str:
    """The markdown model card of a trained model: config, seed, steps, wall time, machine, evaluations."""
    c = result.config
    lines = [f"# {title}", "",
             f"Double DQN, {c.network} on the `{c.obs_mode}` observation, one network shared by all vehicles, "
             f"trained on `{c.scenarios}` scenarios.", ""]
    if c.demo_scenarios:
        lines += [f"Pre-trained from exact-search demonstrations (DQfD): the optimal joint plans of {c.demo_scenarios} "
                  f"random training scenarios, {c.demo_pretrain_steps} gradient steps of TD plus large-margin loss "
                  f"(margin {c.demo_margin}, weight {c.demo_loss_weight}) on them alone, then "
                  f"{100 * c.demo_batch_fraction:.0f} % of every batch from them during the DQN training.", ""]
    if c.dagger_rounds:
        lines += [f"DAgger after pre-training: {c.dagger_rounds} rounds, each rolling the greedy policy out on "
                  f"{c.dagger_scenarios} fresh training scenarios, labelling every joint state of the failed roll-outs "
                  f"with the search's optimal joint step, adding those to the demonstrations and training "
                  f"{c.dagger_steps} more gradient steps on them all.", ""]
    lines += ["## Training", "",
              f"- seed: {c.seed}",
              f"- env steps (vehicle transitions): {result.env_steps}; world steps: {result.world_steps}; "
              f"gradient steps: {result.gradient_steps}; episodes: {result.episodes}",
              f"- wall time: {result.wall_time:.0f} s",
              f"- machine: {machine_summary(c.torch_threads)}", ""]
    if result.first_resolved:
        lines += ["First greedy resolution during training:", ""]
        lines += [f"- {name}: after {steps} env steps, {wall:.0f} s" for name, (steps, wall) in result.first_resolved.items()]
        lines.append("")
    lines += ["## Greedy evaluation at the end of training", ""]
    lines += [f"- {e.summary(detail=True)}" for e in result.final_evals]
    lines += ["", "## Config", "", "```toml"]
    import tomli_w

    lines += [tomli_w.dumps(c.to_dict()).rstrip(), "```", ""]
    return "\n".join(lines)


def _save_trained_model(path: Path, net: nn.Module, config: DQNConfig, result: TrainResult,
                        obs_shape: tuple[int, int, int]) -> Path:
    card = model_card(result, f"rlcr DQN policy ({config.scenarios})")
    path.with_suffix(".md").write_text(card, encoding="utf-8")
    return save_model(path, net, config.to_dict(), card, obs_mode=config.obs_mode, obs_shape=obs_shape,
                      network=config.network)
