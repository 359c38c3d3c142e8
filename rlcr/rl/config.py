"""The configuration of a DQN training run: a dataclass whose every field carries a docstring, and its TOML
form.

Kept apart from `rlcr.rl.dqn` so that the command line can build its flags from these fields without
importing torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from types import MappingProxyType

import tomli_w

from rlcr.core.config import ConfigError, config_from_table, config_to_table, field_docs, read_config_file

# ConfigError is rlcr.core.config's, imported here for `from rlcr.rl.config import ConfigError`.
from rlcr.grid.observe import OBS_MODES

NETWORKS = ("grid-cnn", "nature-cnn")
SCENARIO_SOURCES = ("paper-4v", "paper-mix", "random")
PAPER_EVAL_SCENARIOS = ("paper-4v", "paper-3v", "paper-2v")
TRAIN_SEED_BOUND = 1_000_000
"""Random training scenarios use seeds below this bound, so no evaluation scenario is seen in training."""
HELD_OUT_SEED_START = 10_000_000
"""The policy's held-out evaluation (eval/eval_policy.py) uses seeds from here on."""
VALIDATION_SEED_START = 30_000_000
"""Model selection and tuning use seeds from here on (the random-100 suite has 20_000_000 on)."""


@dataclass(frozen=True)
class DQNConfig:
    """Everything a training run depends on; the run is a function of this and the machine."""

    seed: int = 0
    """Seeds numpy, torch, Python's random, exploration and the scenario sampler."""
    total_steps: int = 400_000
    """Training budget in vehicle transitions (one per live vehicle per world step)."""
    n_worlds: int = 16
    """Parallel copies of the world; every vehicle of every copy is one slot sharing the network."""
    scenarios: str = "paper-mix"
    """Where episodes come from: `paper-4v` (the fixed scenario), `paper-mix` (paper-4v and its 1-3 vehicle
    sub-scenarios), or `random` (random 1-4 vehicle scenarios, optionally with a curriculum)."""
    paper_mix_weights: tuple[float, float, float, float] = (0.2, 0.2, 0.3, 0.3)
    """paper-mix: probability of a sub-scenario of 1, 2, 3 and 4 of the paper's vehicles (subsets uniform)."""
    random_start_fraction: float = 0.5
    """paper-mix and random: fraction of episodes whose vehicles start a random walk away from their goals,
    so that the goal reward is found early and the starts spread over the lot."""
    start_walk_max: int = 12
    """The longest of those random walks, in grid moves (lengths are uniform in 1..start_walk_max)."""
    random_max_vehicles: int = 4
    """random: the most vehicles in a random scenario."""
    curriculum_fraction: float = 0.3
    """random: the vehicle count allowed grows linearly from 1 to random_max_vehicles over this fraction of
    total_steps (0 disables the curriculum)."""
    random_paper_fraction: float = 0.1
    """random: fraction of episodes drawn from paper-mix instead, so the generalist also sees the paper
    scenario."""
    obs_mode: str = "grid"
    """Observation: `grid` (compact ego-relative channels), `grid-paired` (each other vehicle's cells and goal
    in channels of their own, so the ego sees whose goal is whose; at most 4 vehicles) or `rgb` (the paper's
    image)."""
    network: str = "grid-cnn"
    """Q-network: `grid-cnn` (small CNN for the grid observation) or `nature-cnn` (the paper's, for rgb)."""
    max_episode_steps: int = 60
    """Episode cap in training (world steps); the paper's 500 is far more than any resolution needs."""
    buffer_size: int = 100_000
    """Replay buffer capacity in transitions (observations stored as uint8)."""
    batch_size: int = 128
    """Transitions per gradient step."""
    learning_rate: float = 1e-3
    """Adam step size."""
    gamma: float = 0.97
    """Discount factor."""
    n_step: int = 1
    """Steps of the multi-step return in the TD target (1 is one-step DQN). Larger n speeds up credit for the
    goal but carries the exploring policy's bumps into the targets."""
    reward_scale: float = 1e-3
    """Multiplies the paper's rewards for learning (see the module docstring)."""
    potential_shaping: float = 0.1
    """Weight w of the learning-only shaping gamma * phi(o') - phi(o), phi = -w * grid distance from the ego's
    centre to its goal's (0 at the goal): policy-invariant (Ng et al. 1999). 0 disables; `grid` and
    `grid-paired` only."""
    target_update_period: int = 100
    """Gradient steps between target-network updates."""
    tau: float = 1.0
    """Target update: target <- tau * online + (1 - tau) * target (1.0 is a hard copy)."""
    epsilon_start: float = 1.0
    """Exploration probability at the start."""
    epsilon_end: float = 0.05
    """Exploration probability after the decay."""
    epsilon_fraction: float = 0.2
    """Fraction of total_steps over which epsilon decays linearly."""
    learning_starts: int = 5_000
    """Transitions collected before the first gradient step."""
    train_frequency: int = 1
    """World steps (of all n_worlds copies) between gradient steps."""
    gradient_steps: int = 1
    """Gradient steps per training call."""
    max_grad_norm: float = 10.0
    """Gradient clipping: the largest L2 norm of all gradients together."""
    torch_threads: int = 1
    """torch intra-op threads; on two cores shared with other work, one thread is often faster than two."""
    eval_period: int = 10_000
    """Transitions between greedy evaluations on the paper scenarios (0 disables)."""
    eval_max_steps: int = 100
    """Episode cap of the greedy evaluation roll-outs (world steps)."""
    checkpoint_period: int = 50_000
    """Transitions between checkpoints written to the output folder (0: only at the end)."""
    stop_on_success: bool = False
    """Stop as soon as the greedy policy resolves every evaluation scenario (the training bench uses it)."""
    eval_scenarios: tuple[str, ...] = PAPER_EVAL_SCENARIOS
    """Scenarios of the periodic greedy evaluation."""
    demo_scenarios: int = 0
    """Demonstrations (DQfD, Hester et al. 2018): random training scenarios (seeds below TRAIN_SEED_BOUND, 1
    to random_max_vehicles vehicles) solved by the exact search `rlcr.strategy.search`; every vehicle's step
    of the optimal joint plan (waits included) is one expert transition. 0 disables demonstrations (plain
    DQN)."""
    demo_pretrain_steps: int = 0
    """Gradient steps on demonstrations only, before any interaction with the world."""
    demo_batch_fraction: float = 0.25
    """After pre-training: fraction of every batch drawn from the demonstrations (the rest from the
    replay)."""
    demo_margin: float = 0.8
    """Margin l of the large-margin loss J_E = max_a [Q(s, a) + l [a != a_E]] - Q(s, a_E), in scaled reward
    units; it makes the expert action the greedy one by at least this much."""
    demo_loss_weight: float = 1.0
    """Weight of J_E next to the TD loss on the demonstration rows of a batch."""
    dagger_rounds: int = 0
    """DAgger (Ross et al. 2011) after pre-training: rounds of rolling the greedy policy out on fresh random
    training scenarios (drawn as the demonstrations are), labelling every joint state of each failed roll-out
    with the exact search's optimal joint step from that state, adding those expert transitions to the
    demonstrations and training on them all. It teaches the way back from the policy's own mistakes, which
    the optimal plans alone never show. 0 disables; a run with DAgger cannot be resumed."""
    dagger_scenarios: int = 500
    """Training scenarios rolled out per DAgger round."""
    dagger_steps: int = 5_000
    """Gradient steps on the grown demonstrations after each DAgger round (TD plus large-margin loss)."""
    dagger_search_expansions: int = 300_000
    """Node budget of the search from each labelled state; a state it cannot solve within it is skipped."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "paper_mix_weights", tuple(float(w) for w in self.paper_mix_weights))
        object.__setattr__(self, "eval_scenarios", tuple(self.eval_scenarios))
        problems = []
        for name in ("total_steps", "n_worlds", "buffer_size", "batch_size", "target_update_period",
                     "train_frequency", "gradient_steps", "torch_threads", "max_episode_steps",
                     "eval_max_steps", "random_max_vehicles", "n_step", "start_walk_max", "dagger_scenarios",
                     "dagger_search_expansions"):
            if not getattr(self, name) >= 1:
                problems.append(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("learning_starts", "eval_period", "checkpoint_period", "demo_scenarios",
                     "demo_pretrain_steps", "dagger_rounds", "dagger_steps"):
            if not getattr(self, name) >= 0:
                problems.append(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("gamma", "tau", "epsilon_start", "epsilon_end", "epsilon_fraction",
                     "curriculum_fraction", "random_paper_fraction", "random_start_fraction",
                     "demo_batch_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                problems.append(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("learning_rate", "reward_scale", "max_grad_norm", "demo_margin"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be > 0, got {getattr(self, name)}")
        for f in fields(self):
            if f.type == "float" and not math.isfinite(getattr(self, f.name)):
                problems.append(f"{f.name} must be a finite number, got {getattr(self, f.name)}")
        if self.scenarios not in SCENARIO_SOURCES:
            problems.append(f"scenarios must be one of {', '.join(SCENARIO_SOURCES)}, got {self.scenarios!r}")
        if self.obs_mode not in OBS_MODES:
            problems.append(f"obs_mode must be one of {', '.join(OBS_MODES)}, got {self.obs_mode!r}")
        if self.network not in NETWORKS:
            problems.append(f"network must be one of {', '.join(NETWORKS)}, got {self.network!r}")
        weights = self.paper_mix_weights
        if len(weights) != 4 or min(weights) < 0 or sum(weights) <= 0:
            problems.append(f"paper_mix_weights must be 4 weights >= 0 with a positive sum, got {weights}")
        if not 1 <= self.random_max_vehicles <= 4:
            problems.append(f"random_max_vehicles must be 1-4, got {self.random_max_vehicles}")
        if not self.potential_shaping >= 0:
            problems.append(f"potential_shaping must be >= 0, got {self.potential_shaping}")
        if self.potential_shaping and self.obs_mode not in ("grid", "grid-paired"):
            problems.append("potential_shaping reads the ego and goal cells from the grid observation; set "
                            f"it to 0 for obs_mode {self.obs_mode!r}")
        if not self.demo_loss_weight >= 0:
            problems.append(f"demo_loss_weight must be >= 0, got {self.demo_loss_weight}")
        if self.demo_pretrain_steps and not self.demo_scenarios:
            problems.append("demo_pretrain_steps needs demonstrations: set demo_scenarios >= 1")
        if self.dagger_rounds and not self.demo_scenarios:
            problems.append("dagger_rounds adds to the demonstrations: set demo_scenarios >= 1")
        if self.batch_size > self.buffer_size:
            problems.append(f"batch_size {self.batch_size} exceeds buffer_size {self.buffer_size}")
        if problems:
            raise ConfigError("; ".join(problems))

    def to_dict(self) -> dict:
        """The TOML-ready table of the fields (`rlcr.core.config.config_to_table`)."""
        return config_to_table(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> DQNConfig:
        """The config of a table of fields (any subset; the others keep their defaults), every key and value
        checked by `rlcr.core.config.config_from_table`; ConfigError naming `source` and the key."""
        return config_from_table(cls(), data, source)


def field_help(name: str) -> str:
    """The docstring of a DQNConfig field."""
    return _FIELD_DOCS.get(name, "")


_FIELD_DOCS = MappingProxyType(field_docs(DQNConfig))


def save_config(config: DQNConfig, path: str | Path) -> Path:
    path = Path(path)
    path.write_text(tomli_w.dumps(config.to_dict()), encoding="utf-8")
    return path


def load_config(path: str | Path) -> DQNConfig:
    """A DQNConfig from a TOML file of its fields (any subset; the others keep their defaults), read within
    the limits of `rlcr.core.userfiles`."""
    return DQNConfig.from_dict(read_config_file(path, "config"), str(path))
