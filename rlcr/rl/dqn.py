"""Deep Q-learning of the shared grid-world policy: the training loop and its losses, CleanRL style.

One Q-network is shared by every vehicle of every parallel copy of the world (paper section III-D): each
vehicle is one slot of a vector of worlds, it sees the world from its own point of view, and all slots'
transitions go into one replay buffer. The learner is double DQN with a target network, a Huber loss, Adam
and gradient clipping; with demonstrations of the exact search (DQfD) a large-margin loss on their rows makes
the expert's action the greedy one.

Steps: `env_steps` counts vehicle transitions (one per live slot per world step), the unit of the replay
buffer and of the paper's 5e7-1e8 training steps.

The parts the loop calls live in modules of their own: `networks` (the Q-networks), `replay` (the buffer and
the n-step returns), `rewards` (scaling and shaping), `scenarios` (where episodes come from), `demos`
(demonstrations and DAgger), `evaluate` (greedy roll-outs), `checkpoint` (save, load and check) and `report`
(CSV logs, learning curve, model card).
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from rlcr.grid.gym import SharedPolicyVectorEnv
from rlcr.rl.checkpoint import Progress, load_checkpoint, save_checkpoint
from rlcr.rl.config import ConfigError, DQNConfig, save_config
from rlcr.rl.demos import dagger_round, generate_demonstrations
from rlcr.rl.evaluate import EvalResult, evaluate_greedy
from rlcr.rl.networks import build_network
from rlcr.rl.policy import GreedyPolicy
from rlcr.rl.replay import (
    Batch,
    NStepCollector,
    ReplayBuffer,
    buffer_contents,
    mixed_batch,
    transitions_buffer,
)
from rlcr.rl.report import RunLogs, TrainResult, plot_learning_curve, save_trained_model
from rlcr.rl.rewards import learning_rewards
from rlcr.rl.scenarios import ScenarioSampler

LOSS_WINDOW = 100
"""Gradient steps whose mean loss train.csv reports with each episode."""
PRETRAIN_REPORT_PERIOD = 1000
"""Gradient steps between the progress lines of training on demonstrations alone."""

# ---------------------------------------------------------------- losses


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
                  max_grad_norm: float, n_expert: int = 0, margin: float = 0.8,
                  expert_weight: float = 1.0) -> float:
    """One Adam step on the double-DQN loss with clipped gradients; returns the loss before the step.

    The first `n_expert` rows of the batch are demonstrations: they add `expert_weight` times the large-margin
    loss on their actions (DQfD).
    """
    loss = double_dqn_loss(online, target, batch)
    if n_expert:
        expert_q = online(batch.obs[:n_expert])
        loss = loss + expert_weight * large_margin_loss(expert_q, batch.actions[:n_expert], margin)
    optimizer.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(online.parameters(), max_grad_norm)
    optimizer.step()
    return float(loss.item())


def update_target(online: nn.Module, target: nn.Module, tau: float) -> None:
    """target <- tau * online + (1 - tau) * target (tau = 1: a hard copy)."""
    with torch.no_grad():
        for p_t, p in zip(target.parameters(), online.parameters()):
            p_t.mul_(1.0 - tau).add_(p, alpha=tau)


@dataclass
class Learner:
    """What the gradient steps change: the online and target networks and Adam (`progress` counts them)."""

    config: DQNConfig
    online: nn.Module
    target: nn.Module
    optimizer: torch.optim.Optimizer
    progress: Progress

    def learn(self, batch: Batch, n_expert: int) -> float:
        """One gradient step (the first `n_expert` rows demonstrations), then the target update every
        target_update_period steps; returns the loss."""
        c = self.config
        loss = gradient_step(self.online, self.target, self.optimizer, batch, c.max_grad_norm, n_expert,
                             c.demo_margin, c.demo_loss_weight)
        self.progress.gradient_steps += 1
        if self.progress.gradient_steps % c.target_update_period == 0:
            update_target(self.online, self.target, c.tau)
        return loss


# ---------------------------------------------------------------- acting


def linear_epsilon(config: DQNConfig, env_steps: int) -> float:
    """The exploration probability after `env_steps`: epsilon_start to epsilon_end linearly over
    epsilon_fraction of total_steps, then constant."""
    span = config.epsilon_fraction * config.total_steps
    frac = 1.0 if span <= 0 else min(1.0, env_steps / span)
    return config.epsilon_start + frac * (config.epsilon_end - config.epsilon_start)


def epsilon_greedy(q_values: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
    """Greedy actions, each replaced by a uniform random one with probability epsilon."""
    actions = q_values.argmax(axis=1)
    explore = rng.random(len(actions)) < epsilon
    actions[explore] = rng.integers(0, q_values.shape[1], size=int(explore.sum()))
    return actions


# ---------------------------------------------------------------- the phases of a run


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def train_on_demonstrations(learner: Learner, demos: ReplayBuffer, n_steps: int,
                            batch_rng: np.random.Generator, phase: str, say: Callable[[str], None]) -> None:
    """`n_steps` gradient steps on batches of demonstrations alone (TD and large-margin loss on every row)."""
    size = learner.config.batch_size
    for _ in range(n_steps):
        loss = learner.learn(demos.sample(size, batch_rng), size)
        if learner.progress.gradient_steps % PRETRAIN_REPORT_PERIOD == 0:
            say(f"{phase}: {learner.progress.gradient_steps} gradient steps, loss {loss:.4f}")


def pretrain(learner: Learner, policy: GreedyPolicy, demos: ReplayBuffer, batch_rng: np.random.Generator,
             say: Callable[[str], None]) -> ReplayBuffer:
    """Pre-training on the demonstrations, then the DAgger rounds, each adding the search's labels of the
    greedy policy's failed roll-outs to the demonstrations and training on them all; returns the grown
    demonstrations."""
    config = learner.config
    train_on_demonstrations(learner, demos, config.demo_pretrain_steps, batch_rng,
                            "pre-training on demonstrations", say)
    for round_index in range(config.dagger_rounds):
        learner.online.eval()
        labelled = dagger_round(config, policy, round_index, say)
        learner.online.train()
        demos = transitions_buffer([buffer_contents(demos), *labelled])
        train_on_demonstrations(learner, demos, config.dagger_steps, batch_rng, f"DAgger round {round_index}",
                                say)
    return demos


def evaluate(config: DQNConfig, policy: GreedyPolicy, progress: Progress, logs: RunLogs, started: float,
             say: Callable[[str], None]) -> list[EvalResult]:
    """The greedy evaluation on config.eval_scenarios, logged, and each scenario's first resolution noted."""
    evals = evaluate_greedy(policy, config.eval_scenarios, config.eval_max_steps)
    now = time.perf_counter() - started
    for e in evals:
        if e.resolved and e.scenario not in progress.first_resolved:
            progress.first_resolved[e.scenario] = (progress.env_steps, now)
    logs.evaluations(progress.env_steps, evals, now)
    say(f"[{progress.env_steps} steps, {now:.0f} s] " + " | ".join(e.summary() for e in evals))
    return evals


# ---------------------------------------------------------------- training run


def train(config: DQNConfig, out_dir: str | Path | None = None, resume: bool = False,
          progress_bar: bool = True, log: Callable[[str], None] | None = None) -> TrainResult:
    """Train the shared Q-network; with `out_dir`, write logs, checkpoints, the curve and the model there.

    `resume` continues from `out_dir/checkpoint.pt` (weights, optimizer, counters and generators; the replay
    buffer is not saved, so it refills for `learning_starts` transitions before learning resumes).

    With `demo_scenarios`, the expert transitions of the exact search are generated first (a resumed run
    regenerates the same ones from the seed), a fresh run pre-trains on them for `demo_pretrain_steps`, then
    runs `dagger_rounds` rounds of DAgger (`dagger_round`), each adding the search's labels of the greedy
    policy's failed roll-outs to them and training `dagger_steps` more steps; every later batch takes
    `demo_batch_fraction` of its rows from them (DQfD).
    """
    # setup
    torch.set_num_threads(config.torch_threads)
    seed_everything(config.seed)
    out = Path(out_dir) if out_dir is not None else None
    say = log or tqdm.write
    sampler = ScenarioSampler(config)
    env = SharedPolicyVectorEnv(sampler, n_worlds=config.n_worlds, max_vehicles=4, obs_mode=config.obs_mode,
                                max_steps=config.max_episode_steps, seed=config.seed)
    obs_shape = tuple(env.obs_shape)
    online = build_network(config.network, obs_shape)
    target = build_network(config.network, obs_shape)
    target.load_state_dict(online.state_dict())
    optimizer = torch.optim.Adam(online.parameters(), lr=config.learning_rate)
    buffer = ReplayBuffer(config.buffer_size, obs_shape)
    collector = NStepCollector(env.n_slots, config.n_step, config.gamma)
    explore_rng = np.random.default_rng([config.seed, 1])
    batch_rng = np.random.default_rng([config.seed, 2])
    progress = Progress()
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    if resume:
        if out is None:
            raise ConfigError("resume needs an output folder holding checkpoint.pt")
        if config.dagger_rounds:
            raise ConfigError("a run with DAgger cannot be resumed: its labelled states came from the policy "
                              "during training and are not in the checkpoint")
        checkpoint = load_checkpoint(out / "checkpoint.pt", config, online, optimizer)
        progress = checkpoint.restore(online, target, optimizer, explore_rng, batch_rng, env)
        say(f"resumed from {out / 'checkpoint.pt'} at {progress.env_steps} env steps")
    if out is not None:
        save_config(config, out / "config.toml")
    logs = RunLogs(out, append=resume)
    learner = Learner(config, online, target, optimizer, progress)
    policy = GreedyPolicy(online, config.obs_mode, obs_shape)

    # demonstrations (the run's wall time includes them)
    started = time.perf_counter() - progress.wall_time
    demos = generate_demonstrations(config, say) if config.demo_scenarios else None
    n_demo_rows = round(config.demo_batch_fraction * config.batch_size) if demos is not None else 0
    if demos is not None and not resume:
        demos = pretrain(learner, policy, demos, batch_rng, say)

    obs, _ = env.reset(seed=None if resume else config.seed)
    learning_from = progress.env_steps + config.learning_starts if resume else config.learning_starts
    recent_losses: list[float] = []
    evals: list[EvalResult] = []
    bar = tqdm(total=config.total_steps, initial=min(progress.env_steps, config.total_steps), unit="step",
               disable=not progress_bar, dynamic_ncols=True)
    while progress.env_steps < config.total_steps:
        # act
        sampler.progress = progress.env_steps / config.total_steps
        epsilon = linear_epsilon(config, progress.env_steps)
        with torch.no_grad():
            q = online(torch.from_numpy(obs)).numpy()
        actions = epsilon_greedy(q, epsilon, explore_rng)
        step = env.step(actions)

        # store
        act = step.active
        rewards = np.zeros_like(step.reward)
        rewards[act] = learning_rewards(config, step.reward[act], obs[act], step.next_obs[act],
                                        step.terminated[act])
        done = collector.add(obs, actions, rewards, step.next_obs, act, step.terminated, step.truncated)
        buffer.extend(done)
        obs = step.obs
        n_new = int(act.sum())
        progress.env_steps += n_new
        progress.world_steps += 1
        bar.update(n_new)

        # learn (with the target update)
        learning = progress.env_steps >= learning_from and buffer.size >= config.batch_size
        if learning and progress.world_steps % config.train_frequency == 0:
            for _ in range(config.gradient_steps):
                batch = mixed_batch(buffer, demos, n_demo_rows, config.batch_size, batch_rng)
                recent_losses.append(learner.learn(batch, n_demo_rows))

        # log
        for episode in step.episodes:
            progress.episodes += 1
            logs.episode(progress, episode, epsilon, recent_losses, time.perf_counter() - started)
            recent_losses = recent_losses[-LOSS_WINDOW:]

        # evaluate
        if config.eval_period and progress.env_steps >= progress.next_eval:
            progress.next_eval = progress.env_steps + config.eval_period
            evals = evaluate(config, policy, progress, logs, started, say)
            if all(e.resolved for e in evals) and config.stop_on_success:
                say(f"every evaluation scenario resolved after {progress.env_steps} env steps; stopping")
                break

        # checkpoint
        if out is not None and config.checkpoint_period and progress.env_steps >= progress.next_checkpoint:
            progress.next_checkpoint = progress.env_steps + config.checkpoint_period
            if progress.env_steps > 0:
                progress.wall_time = time.perf_counter() - started
                save_checkpoint(out / "checkpoint.pt", config, online, target, optimizer, progress,
                                explore_rng, batch_rng, env)
    bar.close()

    # the final evaluation and the run's files
    progress.wall_time = time.perf_counter() - started
    if not evals or progress.env_steps >= config.total_steps:
        evals = evaluate(config, policy, progress, logs, started, say)
    result = TrainResult(config, progress.env_steps, progress.world_steps, progress.gradient_steps,
                         progress.wall_time, progress.episodes, dict(progress.first_resolved), evals, online)
    if out is not None:
        logs.close()
        save_checkpoint(out / "checkpoint.pt", config, online, target, optimizer, progress, explore_rng,
                        batch_rng, env)
        plot_learning_curve(out / "train.csv", out / "eval.csv", out / "learning_curve.png")
        result.model_path = save_trained_model(out / "model.pt", online, config, result, obs_shape)
    return result
