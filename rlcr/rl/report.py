"""What a training run reports: its result, the CSV logs, the learning curve plot, and the model card written
next to the model file."""

from __future__ import annotations

import csv
import os
import platform
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w
import torch
from torch import nn

from rlcr.grid.gym import EpisodeStats
from rlcr.rl.checkpoint import Progress
from rlcr.rl.config import DQNConfig
from rlcr.rl.evaluate import EvalResult
from rlcr.rl.policy import save_model

TRAIN_LOG_FIELDS = ("env_steps", "world_steps", "wall_time", "episode", "scenario", "n_vehicles",
                    "episode_return", "success", "reached", "length", "epsilon", "loss")
"""The columns of train.csv: one row per finished training episode."""
EVAL_LOG_FIELDS = ("env_steps", "wall_time", "scenario", "resolved", "lengths", "problem")
"""The columns of eval.csv: one row per scenario of each greedy evaluation."""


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


class _CsvLog:
    """A CSV file written a row at a time and flushed, so a run's log is readable while it trains."""

    def __init__(self, path: Path, columns: Sequence[str], append: bool):
        exists = append and path.exists()
        # no `with`: the file stays open over the whole training, a row at a time; close() closes it
        self._file = open(path, "a" if exists else "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._writer = csv.DictWriter(self._file, fieldnames=list(columns))
        if not exists:
            self._writer.writeheader()

    def write(self, **row) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class RunLogs:
    """The logs of a run in its folder `out`, train.csv and eval.csv (appended to when `append` and present);
    without a folder nothing is written."""

    def __init__(self, out: Path | None, append: bool):
        self._train = _CsvLog(out / "train.csv", TRAIN_LOG_FIELDS, append) if out is not None else None
        self._eval = _CsvLog(out / "eval.csv", EVAL_LOG_FIELDS, append) if out is not None else None

    def episode(self, progress: Progress, ep: EpisodeStats, epsilon: float, recent_losses: Sequence[float],
                wall_time: float) -> None:
        """A row for the training episode `ep` just ended, with the mean of the recent losses."""
        if self._train is not None:
            self._train.write(env_steps=progress.env_steps, world_steps=progress.world_steps,
                              wall_time=round(wall_time, 2), episode=progress.episodes,
                              scenario=ep.scenario, n_vehicles=len(ep.returns),
                              episode_return=round(float(ep.returns.sum()), 2), success=int(ep.success),
                              reached=round(float(np.mean(ep.reached)), 3),
                              length=ep.length, epsilon=round(epsilon, 4),
                              loss="" if not recent_losses else f"{np.mean(recent_losses):.5f}")

    def evaluations(self, env_steps: int, evals: Sequence[EvalResult], wall_time: float) -> None:
        """A row per scenario of a greedy evaluation after `env_steps`."""
        if self._eval is not None:
            for e in evals:
                self._eval.write(env_steps=env_steps, wall_time=round(wall_time, 2), scenario=e.scenario,
                                 resolved=int(e.resolved), problem=e.problem or "",
                                 lengths=" ".join(map(str, e.lengths.values())) if e.lengths else "")

    def close(self) -> None:
        for log in (self._train, self._eval):
            if log is not None:
                log.close()


def plot_learning_curve(train_csv: Path, eval_csv: Path, png: Path) -> Path:
    """Success rate and mean return of training episodes, the loss, and the greedy evaluations, over env
    steps; written to `png`."""
    import matplotlib  # imported here: the backend must be chosen before pyplot is first imported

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
    """The CPU, its cores, torch's version and thread count, and the OS: what a run's wall time depends on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return (f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} with {threads} thread(s), "
            f"{platform.system()}")


def model_card(result: TrainResult, title: str) -> str:
    """The markdown model card of a trained model: config, seed, steps, wall time, machine, evaluations."""
    c = result.config
    lines = [f"# {title}", "",
             (f"Double DQN, {c.network} on the `{c.obs_mode}` observation, one network shared by all "
              f"vehicles, trained on `{c.scenarios}` scenarios."), ""]
    if c.demo_scenarios:
        lines += [(f"Pre-trained from exact-search demonstrations (DQfD): the optimal joint plans of "
                   f"{c.demo_scenarios} random training scenarios, {c.demo_pretrain_steps} gradient steps of "
                   f"TD plus large-margin loss (margin {c.demo_margin}, weight {c.demo_loss_weight}) on them "
                   f"alone, then {100 * c.demo_batch_fraction:.0f} % of every batch from them during the DQN "
                   f"training."), ""]
    if c.dagger_rounds:
        lines += [(f"DAgger after pre-training: {c.dagger_rounds} rounds, each rolling the greedy policy out "
                   f"on {c.dagger_scenarios} fresh training scenarios, labelling every joint state of the "
                   f"failed roll-outs with the search's optimal joint step, adding those to the "
                   f"demonstrations and training {c.dagger_steps} more gradient steps on them all."), ""]
    lines += ["## Training", "",
              f"- seed: {c.seed}",
              (f"- env steps (vehicle transitions): {result.env_steps}; world steps: {result.world_steps}; "
               f"gradient steps: {result.gradient_steps}; episodes: {result.episodes}"),
              f"- wall time: {result.wall_time:.0f} s",
              f"- machine: {machine_summary(c.torch_threads)}", ""]
    if result.first_resolved:
        lines += ["First greedy resolution during training:", ""]
        lines += [f"- {name}: after {steps} env steps, {wall:.0f} s"
                  for name, (steps, wall) in result.first_resolved.items()]
        lines.append("")
    lines += ["## Greedy evaluation at the end of training", ""]
    lines += [f"- {e.summary(detail=True)}" for e in result.final_evals]
    lines += ["", "## Config", "", "```toml", tomli_w.dumps(c.to_dict()).rstrip(), "```", ""]
    return "\n".join(lines)


def save_trained_model(path: Path, net: nn.Module, config: DQNConfig, result: TrainResult,
                       obs_shape: tuple[int, int, int]) -> Path:
    """Write the model file of a run and its model card (the same name, .md); returns the model's path."""
    card = model_card(result, f"rlcr DQN policy ({config.scenarios})")
    path.with_suffix(".md").write_text(card, encoding="utf-8")
    return save_model(path, net, config.to_dict(), card, obs_mode=config.obs_mode, obs_shape=obs_shape,
                      network=config.network)
