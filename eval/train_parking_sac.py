"""SAC with hindsight experience replay (stable-baselines3) on single-vehicle parking in the MuJoCo lot.

    pip install 'rlcr[sb3]'
    OMP_NUM_THREADS=1 .venv/bin/python eval/train_parking_sac.py [--steps 50000] [--eval-episodes 100]
        [--seed 0] [--out runs/parking-sac.zip] [--validate-every 25000 --validate-episodes 20]
        [--demos runs/demos.npz [more.npz ...] --bc-steps 2000 --demo-fraction 0.1]
        [--gamma 0.95] [--learning-starts 1000] [--buffer-size N]
        [--backplay 0.5 --backplay-window 10 --backplay-growth 100000] [--ego-goal]

The env is `rlcr/ParkingMujoco-v0` with its defaults (a random single-vehicle scenario of the paper's lot per
episode, the parked rows around; the others, if any, parked) except `goal_in_observation=False`: hindsight
replay relabels `desired_goal` only, so the goal must not hide in `observation` too. Training draws its
scenarios from the training seeds (rlcr.sim.parking_config.TRAIN_SEEDS, [0, 1 000 000)); the success rate
is measured on held-out scenarios with seeds EVAL_SEEDS[0] + k (61 000 000 + k), k = 0 .. eval_episodes - 1,
acting deterministically. With --validate-every, the model is scored every so many steps on validation
scenarios VALIDATION_SEEDS[0] + k (61 900 000 + k, apart from the held-out ones) and the best one is kept and
evaluated at the end (saved next to --out as *-best.zip). Success is the env's `is_success`: target box,
heading within 0.15 rad, speed below 0.1 m/s. The last line is JSON: success rate, mean cost (steps below
d_min or in contact) of the held-out episodes, env steps, wall time.

Demonstrations (Nair et al. 2018, "Overcoming exploration in reinforcement learning with demonstrations"):
`--demos FILE` (made by eval/parking_demos.py: rlcr's planner and distributed MPC drive, the env records its
own transitions) puts the demo episodes into the hindsight replay buffer before learning, episode by episode
through the buffer's add(), so that HER relabels them like any episode. Unless --buffer-size says otherwise
the buffer then holds steps + demo transitions, so the demos are never overwritten. `--bc-steps N` warms up
first: N rounds of one SAC update on the buffer (the demos alone, relabelled) and one behaviour-cloning step
of the actor (MSE of its deterministic action to the demo's action). `--demo-fraction F` draws that share of
every batch from the demos (relabelled as the rest), as Nair et al.'s separate demo buffer does; without it
the demos are sampled as often as any transition, ever less as the buffer fills. `--bc-weight W` keeps
cloning the demos while SAC learns (Nair et al.'s Q-filter): after every env step one more actor step on
W times the squared difference of its deterministic action and the demo action, over the demo transitions
of a batch where the critic rates the demo action above the actor's; without it the actor may forget the
warm-up's cloning as soon as SAC's own loss takes over.

Backplay (Resnick et al. 2018, "Backplay: 'Man muss immer umkehren'"): `--backplay P` starts a share P of the
training episodes on a demo's path instead of at the scenario's start: in that demo's scenario, at the state
the demo was in k steps before it parked (the reset option ego_start), k drawn uniformly from 1 to a window
that grows linearly from `--backplay-window` steps to the longest demo over the first `--backplay-growth`
env steps (a demo shorter than the window starts anywhere on it, its own start included). Parking from a
second away is learnt first, and the value of arriving spreads backwards along the paths, which a discount
of 0.95-0.98 alone does not carry over a demo's ~170 steps. The other episodes, and every evaluation, start
where their scenarios do.

`--ego-goal` gives the networks the goal in the ego's frame as four more features, computed from the goals
(rlcr.sim.parking_features.EgoGoalExtractor): the goals are in the lot's frame, and the relative goal cannot
be in `observation` with hindsight replay.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from rlcr.sim.parking_config import EVAL_SEEDS
from rlcr.sim.parking_env import ParkingMujocoEnv

VALIDATION_SEEDS = (61_900_000, 62_000_000)
"""Scenario seeds [first, end) that choose the best checkpoint: inside EVAL_SEEDS but far from the held-out
scenarios EVAL_SEEDS[0] + k the result is reported on."""

ENV_OPTIONS = {"others": "parked", "goal_in_observation": False, "time_limit": 30.0}
"""The env of training and evaluation: 30 s episodes (300 steps), ample for one vehicle in the paper's lot."""


def make_env(**options) -> ParkingMujocoEnv:
    return ParkingMujocoEnv(**{**ENV_OPTIONS, **options})


SAC_OPTIONS = {"learning_starts": 1000, "batch_size": 256, "gamma": 0.95, "tau": 0.05, "learning_rate": 1e-3,
               "buffer_size": 200_000, "policy_kwargs": {"net_arch": [256, 256]}}
"""SAC's settings (stable-baselines3's names), after highway-env's parking-v0 SAC + HER example; the discount
0.95 looks about 20 steps (2 s) ahead."""


class StoredInfo(dict):
    """A step's info as the hindsight replay buffer keeps it: deep-copied (as the buffer does for every
    relabelled sample) as a shallow copy, since compute_reward only reads it; copying every value of every
    sampled info took a fifth of a training step."""

    def __deepcopy__(self, memo: dict) -> dict:
        return dict(self)


def her_buffer_class():
    """stable-baselines3's HerReplayBuffer, its infos stored as StoredInfo."""
    from stable_baselines3 import HerReplayBuffer

    class LeanHerReplayBuffer(HerReplayBuffer):
        def add(self, obs, next_obs, action, reward, done, infos) -> None:
            super().add(obs, next_obs, action, reward, done, [StoredInfo(info) for info in infos])

    return LeanHerReplayBuffer


def demo_paths(demos: dict[str, np.ndarray], env: ParkingMujocoEnv,
               episodes: int | None = None) -> list[tuple[int, np.ndarray]]:
    """Per demo episode (the first `episodes`, default all): its scenario seed and the ego's states (T, 5)
    before each of its T steps, read back from the demo's observations (rlcr.sim.parking_obs.ego_state)."""
    from rlcr.scenario import random_scenario
    from rlcr.sim.parking_obs import ego_state, lot_center

    ends = np.cumsum(demos["episode_lengths"])
    paths = []
    for seed, end, length in list(zip(demos["seeds"].tolist(), ends, demos["episode_lengths"]))[:episodes]:
        scenario = random_scenario(env.config.random_vehicles, seed)
        center = lot_center(scenario.lot.geofence.vertices)
        states = ego_state(demos["obs.observation"][end - length:end], center, env.config, scenario.vehicle)
        paths.append((int(seed), states))
    return paths


def backplay_env(env: ParkingMujocoEnv, demos: dict[str, np.ndarray], share: float, first_window: int,
                 growth_steps: int, seed: int):
    """`env` in a wrapper that starts a share of the episodes on a demo's path (module docstring, Backplay);
    its `window` is the current window in steps."""
    import gymnasium

    paths = demo_paths(demos, env)
    longest = max(len(states) for _, states in paths)

    class Backplay(gymnasium.Wrapper):
        def __init__(self):
            super().__init__(env)
            self.rng, self.steps = np.random.default_rng(seed), 0

        @property
        def window(self) -> int:
            grown = first_window + (longest - first_window) * min(1.0, self.steps / max(growth_steps, 1))
            return max(1, round(grown))

        def reset(self, *, seed=None, options=None):
            if options or self.rng.random() >= share:
                return self.env.reset(seed=seed, options=options)
            scenario_seed, states = paths[self.rng.integers(len(paths))]
            back = int(self.rng.integers(1, min(self.window, len(states)) + 1))
            return self.env.reset(seed=seed, options={"scenario_seed": scenario_seed,
                                                      "ego_start": states[len(states) - back]})

        def step(self, action):
            self.steps += 1
            return self.env.step(action)

    return Backplay()


DEMO_PATH_BACKS = (5, 20, 50, 100, None)
"""Where `demo_path_success` starts: steps before a demo parked (None: the demo's, the scenario's, start)."""


def demo_path_success(model, demos: dict[str, np.ndarray], episodes: int,
                      backs: tuple = DEMO_PATH_BACKS) -> dict[str, float]:
    """Success rate of the model, acting deterministically, from starts on the paths of the first `episodes`
    demos: per entry of `backs`, that many steps before the demo parked (None: its start). What backplay has
    taught, on scenarios it trained on: against the validation's new scenarios, how far it generalises."""
    env = make_env()
    paths = demo_paths(demos, env, episodes)
    rates = {}
    for back in backs:
        wins = 0
        for seed, states in paths:
            k = len(states) if back is None else min(back, len(states))
            obs, _ = env.reset(options={"scenario_seed": seed, "ego_start": states[len(states) - k]})
            done, info = False, {}
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
            wins += bool(info["is_success"])
        rates["start" if back is None else str(back)] = wins / len(paths) if paths else 0.0
    return rates


def validation_callback(every: int, episodes: int, best_path: Path | None,
                        demos: dict[str, np.ndarray] | None = None):
    """A stable-baselines3 callback that scores the model on `episodes` validation scenarios as learning
    starts and every `every` steps, prints one line, and saves the best model so far to `best_path`; with
    `demos`, one more line: demo_path_success on as many demos."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Validate(BaseCallback):
        def __init__(self):
            super().__init__()
            self.best, self.start = -1.0, time.perf_counter()

        def _on_training_start(self) -> None:
            self._on_step()  # the model as learning starts: after a warm-up, what behaviour cloning gave

        def _on_step(self) -> bool:
            if self.num_timesteps % every:
                return True
            result = evaluate(self.model, episodes, first_seed=VALIDATION_SEEDS[0])
            better = result["success_rate"] > self.best
            if better:
                self.best = result["success_rate"]
                if best_path is not None:
                    self.model.save(best_path)
            print(f"{self.num_timesteps} steps, {time.perf_counter() - self.start:.0f} s: validation success "
                  f"{100 * result['success_rate']:.0f} % of {episodes}, mean cost {result['mean_cost']:.1f}, "
                  f"mean length {result['mean_length']:.0f}{' (best)' if better else ''}", flush=True)
            if demos is not None:
                rates = demo_path_success(self.model, demos, episodes)
                print("  success from the demos' paths, steps before the end: " + ", ".join(
                    f"{k} {100 * v:.0f} %" for k, v in rates.items()), flush=True)
            return True

    return Validate()


def load_demos(*paths: Path) -> dict[str, np.ndarray]:
    """The arrays of demo files of eval/parking_demos.py (its docstring has the layout), one file's episodes
    after another's."""
    files = []
    for path in paths:
        with np.load(path) as data:
            files.append({key: data[key] for key in data.files})
    return {key: np.concatenate([f[key] for f in files]) for key in files[0]}


def add_demos(buffer, demos: dict[str, np.ndarray]) -> int:
    """Add the demo episodes to a HerReplayBuffer transition by transition through its add(), each episode
    ending with done (a last step that did not terminate counts as a time-out, so its value is bootstrapped),
    so that HER knows where every episode starts and ends. Returns the transitions added."""
    keys = [k.removeprefix("obs.") for k in demos if k.startswith("obs.")]
    info_keys = [k.removeprefix("info.") for k in demos if k.startswith("info.")]
    last = set((np.cumsum(demos["episode_lengths"]) - 1).tolist())
    for t in range(len(demos["actions"])):
        done, terminated = t in last, bool(demos["terminated"][t])
        info = {key: demos[f"info.{key}"][t] for key in info_keys}
        info["TimeLimit.truncated"] = done and not terminated
        obs = {k: demos[f"obs.{k}"][t][None] for k in keys}
        next_obs = {k: demos[f"next_obs.{k}"][t][None] for k in keys}
        reward = np.array([demos["rewards"][t]])
        buffer.add(obs, next_obs, demos["actions"][t][None], reward, np.array([done]), [info])
    return len(demos["actions"])


def demo_observations(demos: dict[str, np.ndarray], rows: np.ndarray) -> dict:
    """The Dict observations of the demo transitions `rows`, as the policy's float32 torch tensors."""
    import torch as th

    return {k.removeprefix("obs."): th.as_tensor(v[rows], dtype=th.float32) for k, v in demos.items()
            if k.startswith("obs.")}


def behaviour_cloning_loss(model, demos: dict[str, np.ndarray], rows: np.ndarray | None = None):
    """Mean squared difference of the actor's deterministic actions and the demo actions (of `rows`, default
    all), a torch scalar."""
    import torch as th

    rows = np.arange(len(demos["actions"])) if rows is None else rows
    obs = demo_observations(demos, rows)
    return th.mean((model.actor(obs, deterministic=True) - th.as_tensor(demos["actions"][rows])) ** 2)


def demo_replay_buffer_class():
    """her_buffer_class() whose every batch holds a share `demo_fraction` of demo transitions (Nair et al.'s
    separate demo buffer): the demos are the buffer's first `demo_transitions` rows (add_demos into the empty
    buffer), which a buffer of at least steps + demo transitions never overwrites."""
    import torch as th
    from stable_baselines3.common.type_aliases import DictReplayBufferSamples

    class DemoHerReplayBuffer(her_buffer_class()):
        def __init__(self, *args, demo_transitions: int = 0, demo_fraction: float = 0.0, **kwargs):
            super().__init__(*args, **kwargs)
            self.demo_transitions, self.demo_fraction = demo_transitions, demo_fraction

        def sample(self, batch_size: int, env=None) -> DictReplayBufferSamples:
            n_demo = min(round(self.demo_fraction * batch_size), batch_size - 1)
            batches = [super().sample(batch_size - n_demo, env)]
            rows = np.random.randint(0, self.demo_transitions, n_demo)
            n_virtual = int(self.her_ratio * n_demo)  # relabelled as often as the rest
            for get, part in ((self._get_virtual_samples, rows[:n_virtual]),
                              (self._get_real_samples, rows[n_virtual:])):
                if len(part):
                    batches.append(get(part, np.zeros(len(part), dtype=int), env))
            return DictReplayBufferSamples(
                observations={k: th.cat([b.observations[k] for b in batches]) for k in self.observations},
                actions=th.cat([b.actions for b in batches]),
                next_observations={k: th.cat([b.next_observations[k] for b in batches])
                                   for k in self.observations},
                dones=th.cat([b.dones for b in batches]), rewards=th.cat([b.rewards for b in batches]))

    return DemoHerReplayBuffer


def q_filtered_cloning_loss(model, demos: dict[str, np.ndarray], rows: np.ndarray, weight: float):
    """`weight` times the mean squared difference of the actor's deterministic actions and the demo actions
    of `rows`, counted only where the critic's smaller Q of the demo action exceeds that of the actor's
    action (Nair et al.'s Q-filter: no cloning where the policy already does better); a torch scalar."""
    import torch as th

    obs = demo_observations(demos, rows)
    demo_actions = th.as_tensor(demos["actions"][rows], dtype=th.float32)
    actions = model.actor(obs, deterministic=True)
    with th.no_grad():
        q_demo = th.min(th.cat(model.critic(obs, demo_actions), dim=1), dim=1).values
        q_actor = th.min(th.cat(model.critic(obs, actions), dim=1), dim=1).values
        better = (q_demo > q_actor).float()
    return weight * th.mean(better * th.sum((actions - demo_actions) ** 2, dim=1))


def cloning_callback(demos: dict[str, np.ndarray], weight: float, batch_size: int, seed: int):
    """A stable-baselines3 callback that, once learning has started, takes one actor step on
    q_filtered_cloning_loss over `batch_size` demo transitions after every env step."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Clone(BaseCallback):
        def __init__(self):
            super().__init__()
            self.rng = np.random.default_rng(seed)

        def _on_step(self) -> bool:
            if self.num_timesteps <= self.model.learning_starts:
                return True
            rows = self.rng.integers(len(demos["actions"]), size=batch_size)
            loss = q_filtered_cloning_loss(self.model, demos, rows, weight)
            self.model.actor.optimizer.zero_grad()
            loss.backward()
            self.model.actor.optimizer.step()
            return True

    return Clone()


def warm_up(model, demos: dict[str, np.ndarray], steps: int) -> None:
    """`steps` rounds of one SAC update on the replay buffer (the demos, before any env step) and one
    behaviour-cloning step of the actor on a batch of demo transitions."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))  # train() logs; nothing is written
    rng, n = np.random.default_rng(model.seed), len(demos["actions"])
    for _ in range(steps):
        model.train(gradient_steps=1, batch_size=model.batch_size)
        loss = behaviour_cloning_loss(model, demos, rng.integers(n, size=model.batch_size))
        model.actor.optimizer.zero_grad()
        loss.backward()
        model.actor.optimizer.step()


def train(steps: int, seed: int = 0, env_options: dict | None = None, callback=None,
          demos: dict[str, np.ndarray] | None = None, bc_steps: int = 0, demo_fraction: float = 0.0,
          bc_weight: float = 0.0, backplay: float = 0.0, backplay_window: int = 10,
          backplay_growth: int = 100_000, **sac_options):
    """A SAC + HER model trained for `steps` env steps; `sac_options` replace SAC_OPTIONS' entries. With
    `demos` (load_demos), the buffer starts with them, and `bc_steps` rounds of warm_up come first; with
    `demo_fraction`, that share of every batch is drawn from the demos (demo_replay_buffer_class); with
    `bc_weight`, the actor keeps cloning the demos through the Q-filter (cloning_callback); with `backplay`,
    that share of the episodes starts on the demos' paths (backplay_env)."""
    from stable_baselines3 import SAC

    env = make_env(**(env_options or {}))
    if backplay > 0:
        if demos is None or not 0 < backplay <= 1 or backplay_window < 1 or backplay_growth < 0:
            raise ValueError(f"backplay {backplay} needs demos, a share in (0, 1], a window of at least 1 "
                             f"step and a growth of at least 0 steps, got {backplay_window} and "
                             f"{backplay_growth}")
        env = backplay_env(env, demos, backplay, backplay_window, backplay_growth, seed)
    options = {**SAC_OPTIONS, **sac_options}
    buffer_class = her_buffer_class()
    buffer_options = {"n_sampled_goal": 4, "goal_selection_strategy": "future",
                      "copy_info_dict": True}  # the reward needs the info
    if demo_fraction > 0:
        n_demo = len(demos["actions"]) if demos is not None else 0
        if not 0 < demo_fraction < 1 or options["buffer_size"] < steps + n_demo or n_demo == 0:
            raise ValueError(f"demo_fraction {demo_fraction} needs demos, a fraction in (0, 1) and a buffer "
                             f"of at least steps + demo transitions ({steps + n_demo}), got "
                             f"{options['buffer_size']}")
        buffer_class = demo_replay_buffer_class()
        buffer_options.update(demo_transitions=n_demo, demo_fraction=demo_fraction)
    model = SAC("MultiInputPolicy", env, seed=seed, device="cpu", replay_buffer_class=buffer_class,
                replay_buffer_kwargs=buffer_options, verbose=0, **options)
    if bc_weight > 0:
        if demos is None or not math.isfinite(bc_weight):
            raise ValueError(f"bc_weight {bc_weight} needs demos and a finite weight")
        clone = cloning_callback(demos, bc_weight, options["batch_size"], seed)
        callback = clone if callback is None else [callback, clone]
    if demos is not None:
        add_demos(model.replay_buffer, demos)
        if bc_steps > 0:
            warm_up(model, demos, bc_steps)
    model.learn(total_timesteps=steps, callback=callback)
    return model


def evaluate(model, episodes: int, first_seed: int = EVAL_SEEDS[0], env_options: dict | None = None) -> dict:
    """Success rate and mean cost per episode of the model, acting deterministically, on held-out
    scenarios first_seed + k."""
    env = make_env(**(env_options or {}))
    successes, costs, lengths = [], [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=k, options={"scenario_seed": first_seed + k})
        done, cost, n, info = False, 0.0, 0, {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            cost += info["cost"]
            n += 1
            done = terminated or truncated
        successes.append(bool(info["is_success"]))
        costs.append(cost)
        lengths.append(n)
    return {"episodes": episodes, "success_rate": float(np.mean(successes)) if episodes else 0.0,
            "mean_cost": float(np.mean(costs)) if episodes else 0.0,
            "mean_length": float(np.mean(lengths)) if episodes else 0.0,
            "seeds": [first_seed, first_seed + episodes]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50_000, help="env steps of training")
    parser.add_argument("--eval-episodes", type=int, default=100, help="held-out scenarios")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="save the model here (.zip)")
    parser.add_argument("--validate-every", type=int, default=0, help="steps between validations (0: none)")
    parser.add_argument("--validate-episodes", type=int, default=20, help="validation scenarios")
    parser.add_argument("--demos", type=Path, nargs="+", default=None,
                        help="demo episode files (eval/parking_demos.py)")
    parser.add_argument("--bc-steps", type=int, default=0, help="warm-up rounds on the demos (0: none)")
    parser.add_argument("--demo-fraction", type=float, default=0.0,
                        help="share of every batch drawn from the demos (0: the demos are sampled as any)")
    parser.add_argument("--bc-weight", type=float, default=0.0,
                        help="weight of the Q-filtered cloning of the demos while SAC learns (0: none)")
    parser.add_argument("--gamma", type=float, default=SAC_OPTIONS["gamma"],
                        help="discount (0.95 looks ~20 steps ahead; a demo parks in ~170)")
    parser.add_argument("--learning-starts", type=int, default=SAC_OPTIONS["learning_starts"],
                        help="env steps of random actions before learning")
    parser.add_argument("--backplay", type=float, default=0.0,
                        help="share of the training episodes started on a demo's path (0: none)")
    parser.add_argument("--backplay-window", type=int, default=10,
                        help="steps before a demo's end the first backplay starts lie within")
    parser.add_argument("--backplay-growth", type=int, default=100_000,
                        help="env steps over which the window grows to the longest demo")
    parser.add_argument("--ego-goal", action="store_true",
                        help="the goal in the ego's frame as features of the networks (EgoGoalExtractor)")
    parser.add_argument("--buffer-size", type=int, default=None, help="replay buffer transitions (default "
                        f"{SAC_OPTIONS['buffer_size']}, with --demos at least steps + demo transitions)")
    args = parser.parse_args()
    if (args.bc_steps or args.demo_fraction or args.bc_weight or args.backplay) and args.demos is None:
        parser.error("--bc-steps, --demo-fraction, --bc-weight and --backplay need --demos")
    if not 0 <= args.backplay <= 1:
        parser.error(f"--backplay must be in [0, 1], got {args.backplay}")
    if args.backplay_window < 1 or args.backplay_growth < 0:
        parser.error(f"--backplay-window must be at least 1 and --backplay-growth at least 0, got "
                     f"{args.backplay_window} and {args.backplay_growth}")
    if not (args.bc_weight >= 0 and math.isfinite(args.bc_weight)):
        parser.error(f"--bc-weight must be a finite number >= 0, got {args.bc_weight}")
    if not 0 <= args.demo_fraction < 1:
        parser.error(f"--demo-fraction must be in [0, 1), got {args.demo_fraction}")
    demos = load_demos(*args.demos) if args.demos is not None else None
    policy_kwargs = dict(SAC_OPTIONS["policy_kwargs"])
    if args.ego_goal:
        from rlcr.sim.parking_features import EgoGoalExtractor

        policy_kwargs["features_extractor_class"] = EgoGoalExtractor
    demo_transitions = len(demos["actions"]) if demos is not None else 0
    buffer_size = args.buffer_size or max(SAC_OPTIONS["buffer_size"],
                                          args.steps + demo_transitions if demos is not None else 0)
    if demos is not None:
        print(f"{len(demos['episode_lengths'])} demo episodes, {demo_transitions} transitions, from "
              f"{', '.join(map(str, args.demos))}; replay buffer {buffer_size}", flush=True)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
    best_path = args.out.with_name(args.out.stem + "-best.zip") if args.out is not None else None
    callback = (validation_callback(args.validate_every, args.validate_episodes, best_path, demos)
                if args.validate_every > 0 else None)
    start = time.perf_counter()
    model = train(args.steps, args.seed, callback=callback, demos=demos, bc_steps=args.bc_steps,
                  demo_fraction=args.demo_fraction, bc_weight=args.bc_weight, backplay=args.backplay,
                  backplay_window=args.backplay_window, backplay_growth=args.backplay_growth,
                  learning_starts=args.learning_starts, buffer_size=buffer_size, gamma=args.gamma,
                  policy_kwargs=policy_kwargs)
    train_s = time.perf_counter() - start
    print(f"trained {args.steps} env steps in {train_s:.0f} s ({args.steps / train_s:.0f} steps/s)",
          flush=True)
    if args.out is not None:
        model.save(args.out)
        print(f"saved {args.out}")
    if callback is not None and callback.best > -1 and best_path is not None:
        from stable_baselines3 import SAC

        model = SAC.load(best_path, env=make_env(), device="cpu")  # HerReplayBuffer needs the env
        print(f"evaluating the best validated model ({best_path}, validation success "
              f"{100 * callback.best:.0f} %)")
    result = evaluate(model, args.eval_episodes)
    wall = time.perf_counter() - start
    print(f"held-out scenarios {result['seeds'][0]}..{result['seeds'][1] - 1}: success "
          f"{100 * result['success_rate']:.0f} % of {result['episodes']}, mean cost "
          f"{result['mean_cost']:.1f} steps per episode, mean length {result['mean_length']:.0f} steps")
    print(json.dumps({"success_rate": result["success_rate"], "mean_cost": result["mean_cost"],
                      "eval_episodes": result["episodes"], "eval_seeds": result["seeds"],
                      "env_steps": args.steps, "train_s": round(train_s, 1), "wall_s": round(wall, 1),
                      "seed": args.seed, "demo_episodes": len(demos["episode_lengths"]) if demos else 0,
                      "bc_steps": args.bc_steps, "demo_fraction": args.demo_fraction,
                      "bc_weight": args.bc_weight, "gamma": args.gamma, "backplay": args.backplay,
                      "backplay_window": args.backplay_window, "backplay_growth": args.backplay_growth,
                      "ego_goal": args.ego_goal}))


if __name__ == "__main__":
    main()
