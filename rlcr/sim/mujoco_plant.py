"""The MuJoCo plant: the MPC's commands drive actuators, MuJoCo integrates, contacts are real.

How the no-slip kinematic bicycle comes out of MuJoCo (all of it native actuators, no per-step Python):

- Pose. Each vehicle is a body at its rear axle with joints slide x, slide y, hinge z (world coordinates),
  so qpos is (x, y, psi). A child body at the front axle turns on a steering hinge: its qpos is delta.
- Speed. The drive is a MuJoCo actuator with integrator dynamics on a site at the rear axle, acting along the
  body's x axis: its activation is the speed set-point, d(act)/dt = ctrl = a, clamped to [v_min, v_max];
  its force kv (act - v_long) (limited to mu m g) servoes the rear axle's longitudinal speed to that
  set-point with time constant `drive_time_constant` (5 ms). So v' = a up to that lag.
- Steering. A velocity actuator on the steering hinge, ctrl = omega: the hinge turns at omega with time
  constant `steer_time_constant` (1 ms). End stop: before each physics step the plant limits the commanded
  rate so that the hinge cannot pass +-delta_max within the step (as the kinematic model clips delta); the
  joint's range (a soft MuJoCo limit that the servo could push a few centiradians into) only backs it up.
- No slip. Two velocity actuators with target 0 act sideways at the rear axle (body frame) and at the front
  axle (steered frame): stiff lateral dampers, kv = m / 0.1 ms, like tyres with a huge cornering stiffness.
  With zero lateral speed at both axles the motion is exactly x' = v cos psi, y' = v sin psi,
  psi' = v tan(delta) / L. The implicitfast integrator treats these velocity gains implicitly, so their
  stiffness costs no stability. The lateral forces are capped at mu m g: pushed hard enough, tyres skid.
- Contacts. The collision boxes (see `rlcr.sim.mjcf`) collide through MuJoCo's ordinary contact solver;
  after every physics step the plant counts, per pair of bodies, whether they were in contact. A vehicle
  blocked by a contact keeps its speed set-point, and the drive pushes with up to mu m g.

The state read back each control period is (x, y, psi) from qpos, v = the rear axle's velocity along the
heading (from qvel) and delta from the steering hinge. `prediction_error` measures how far this is from the
MPC's own kinematic prediction for the same inputs.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import mujoco
import numpy as np

from rlcr.core.dynamics import rk4
from rlcr.core.plant import PlantStep
from rlcr.scenario import Scenario, VehicleSpec
from rlcr.sim.mjcf import VehiclePhysics, collision_geom_name, scenario_mjcf


class MujocoWorld:
    """A scenario's MuJoCo model and data with the addresses of every vehicle's joints and actuators."""

    def __init__(self, scenario: Scenario, physics: VehiclePhysics = VehiclePhysics()):
        self.scenario = scenario
        self.physics = physics
        self.vehicle_ids = scenario.vehicle_ids
        self.obstacle_names = tuple(o.name for o in scenario.lot.obstacles)
        self.model = mujoco.MjModel.from_xml_string(scenario_mjcf(scenario, physics))
        self.data = mujoco.MjData(self.model)
        m = self.model

        def joints(part: str, field: str) -> np.ndarray:
            return np.array([getattr(m.joint(f"{v}/{part}"), field)[0] for v in self.vehicle_ids])

        self.qpos_pose = np.stack([joints(p, "qposadr") for p in ("x", "y", "yaw")], axis=1)  # (V, 3)
        self.qvel_pose = np.stack([joints(p, "dofadr") for p in ("x", "y", "yaw")], axis=1)
        steering = ("steer", "steer_front_left", "steer_front_right")
        self.qpos_steer = np.stack([joints(p, "qposadr") for p in steering], 1)
        self.qvel_steer = np.stack([joints(p, "dofadr") for p in steering], 1)
        self.drive = np.array([m.actuator(f"{v}/drive").id for v in self.vehicle_ids])
        self.steer = np.array([m.actuator(f"{v}/steer").id for v in self.vehicle_ids])
        self.drive_act = np.array([m.actuator_actadr[a] for a in self.drive])
        self.body_names = (*self.vehicle_ids, *self.obstacle_names)
        self.collision_geoms = np.array([m.geom(collision_geom_name(b)).id for b in self.body_names])
        # geom id -> index into body_names, -1 for visual geoms
        self.geom_owner = np.full(m.ngeom, -1)
        self.geom_owner[self.collision_geoms] = np.arange(len(self.body_names))

    def set_states(self, states: np.ndarray) -> None:
        """Put every vehicle at state (x, y, psi, v, delta), moving as the bicycle model says; run forward."""
        states = np.asarray(states, dtype=float)
        if states.shape != (len(self.vehicle_ids), 5):
            raise ValueError(f"states must have shape ({len(self.vehicle_ids)}, 5), got {states.shape}")
        d, L = self.data, self.scenario.vehicle.wheelbase
        _, _, psi, v, delta = states.T
        d.qpos[self.qpos_pose] = states[:, :3]
        d.qvel[self.qvel_pose] = np.stack([v * np.cos(psi), v * np.sin(psi), v * np.tan(delta) / L], axis=1)
        d.qpos[self.qpos_steer] = delta[:, None]
        d.qvel[self.qvel_steer] = 0.0
        d.act[self.drive_act] = v
        d.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, d)

    def set_poses(self, poses: np.ndarray, detect_contacts: bool = True) -> None:
        """Put every vehicle at pose (x, y, psi), and steer its wheels to delta when states (V, 5) are given;
        compute positions and, if asked, contacts (no dynamics)."""
        poses = np.asarray(poses, dtype=float)
        self.data.qpos[self.qpos_pose] = poses[:, :3]
        if poses.shape[1] >= 5:
            self.data.qpos[self.qpos_steer] = poses[:, 4:5]
        mujoco.mj_kinematics(self.model, self.data)
        if detect_contacts:
            mujoco.mj_collision(self.model, self.data)

    def read_states(self) -> np.ndarray:
        d = self.data
        pose = d.qpos[self.qpos_pose]
        vel = d.qvel[self.qvel_pose]
        v = vel[:, 0] * np.cos(pose[:, 2]) + vel[:, 1] * np.sin(pose[:, 2])
        return np.column_stack([pose, v, d.qpos[self.qpos_steer[:, 0]]])

    def contact_pairs(self) -> set[tuple[str, str]]:
        """Pairs of bodies (vehicle first, or vehicles in scenario order) in contact in the current data."""
        d = self.data
        pairs = set()
        for g1, g2 in d.contact.geom[: d.ncon]:
            a, b = sorted((self.geom_owner[g1], self.geom_owner[g2]))
            if a >= 0:
                pairs.add((self.body_names[a], self.body_names[b]))
        return pairs


class MujocoPlant:
    """The Plant protocol on MuJoCo physics (see the module docstring for how the bicycle is obtained).

    `step` runs `duration / timestep` physics steps and reports `samples_per_period` evenly spaced states;
    `PlantStep.contacts` counts, per pair of bodies, the physics steps in which the pair was in contact.
    """

    def __init__(self, scenario: Scenario, physics: VehiclePhysics = VehiclePhysics(),
                 samples_per_period: int = 10):
        if samples_per_period < 1:
            raise ValueError(f"samples_per_period must be >= 1, got {samples_per_period}")
        self.world = MujocoWorld(scenario, physics)
        self.vehicle_ids = scenario.vehicle_ids
        self.samples_per_period = samples_per_period
        self.time = 0.0
        self.world.set_states(np.stack([v.start.as_state() for v in scenario.vehicles]))

    def reset(self, states: np.ndarray) -> None:
        self.world.set_states(states)
        self.world.data.time = 0.0
        self.time = 0.0

    @property
    def states(self) -> np.ndarray:
        return self.world.read_states()

    def checked_step(self, inputs: np.ndarray, duration: float) -> tuple[np.ndarray, int]:
        """The inputs as a (V, 2) float array and the physics steps of `duration`; ValueError when the shape
        is wrong or `duration` is not a multiple of `samples_per_period` physics steps."""
        inputs = np.asarray(inputs, dtype=float)
        if inputs.shape != (len(self.vehicle_ids), 2):
            raise ValueError(f"inputs must have shape ({len(self.vehicle_ids)}, 2), got {inputs.shape}")
        timestep = self.world.model.opt.timestep
        n_steps = round(duration / timestep)
        if (n_steps < self.samples_per_period or n_steps % self.samples_per_period
                or abs(n_steps * timestep - duration) > 1e-9):
            raise ValueError(f"duration {duration} s must be a multiple of {self.samples_per_period} physics "
                             f"steps of {timestep} s")
        return inputs, n_steps

    def step(self, inputs: np.ndarray, duration: float) -> PlantStep:
        w = self.world
        inputs, n_steps = self.checked_step(inputs, duration)
        timestep = w.model.opt.timestep
        spec = w.scenario.vehicle
        w.data.ctrl[w.drive] = inputs[:, 0]  # MuJoCo clamps to the actuators' ctrlrange = the input limits
        omega = np.clip(inputs[:, 1], -spec.omega_max, spec.omega_max)
        steer_qpos = w.qpos_steer[:, 0]
        per_sample = n_steps // self.samples_per_period
        contacts: Counter[tuple[str, str]] = Counter()
        states = []
        for k in range(1, n_steps + 1):
            # Steering end stop: never command a rate that passes +-delta_max within this physics step.
            delta = w.data.qpos[steer_qpos]
            w.data.ctrl[w.steer] = np.clip(omega, (-spec.delta_max - delta) / timestep,
                                           (spec.delta_max - delta) / timestep)
            mujoco.mj_step(w.model, w.data)
            contacts.update(w.contact_pairs())
            if k % per_sample == 0:
                states.append(w.read_states())
        times = self.time + duration * np.arange(1, self.samples_per_period + 1) / self.samples_per_period
        self.time += duration
        return PlantStep(times=times, states=np.stack(states), contacts=dict(contacts))


@dataclass(frozen=True)
class PredictionError:
    """How far a plant drifts from the kinematic model's prediction over `horizon_steps` control periods,
    started from the plant's own state at every step; max and RMS over vehicles and start steps."""

    horizon_steps: int
    position_max: float  # m
    position_rms: float
    heading_max: float  # rad
    speed_max: float  # m/s
    steering_max: float  # rad

    def summary(self) -> str:
        return (f"{self.horizon_steps}-step prediction: position max {self.position_max:.4f} m "
                f"(rms {self.position_rms:.4f}), heading max {self.heading_max:.4f} rad, "
                f"speed max {self.speed_max:.4f} m/s, steering max {self.steering_max:.4f} rad")


def prediction_error(states: np.ndarray, inputs: np.ndarray, period: float, spec: VehicleSpec,
                     horizon_steps: int = 1, samples: int = 10, substeps: int = 4) -> PredictionError:
    """Compare plant states at control steps (K+1, V, 5) with the kinematic prediction for inputs (K, V, 2).

    From every step k, the bicycle model is rolled forward `horizon_steps` periods with the applied inputs
    and compared with the plant's state at k + horizon_steps. As in `rlcr.sim.kinematic.KinematicPlant`,
    inputs are clipped to their limits and speed and steering saturate at theirs, checked `samples` times per
    period (RK4 with `substeps` steps in between): without that, inputs that push against a limit would show
    up as mismatch.
    """
    states, inputs = np.asarray(states, dtype=float), np.asarray(inputs, dtype=float)
    K = inputs.shape[0]
    if states.shape[0] != K + 1 or states.shape[1:] != (inputs.shape[1], 5) or inputs.shape[2:] != (2,):
        raise ValueError(f"need states (K+1, V, 5) and inputs (K, V, 2), got {states.shape} and "
                         f"{inputs.shape}")
    if not 1 <= horizon_steps <= K:
        raise ValueError(f"horizon_steps must be in [1, {K}], got {horizon_steps}")
    starts = K - horizon_steps + 1
    z = states[:starts].copy()  # (starts, V, 5)
    u = np.clip(inputs, spec.input_lower, spec.input_upper)
    for h in range(horizon_steps):
        for _ in range(samples):
            z = rk4(z, u[h: h + starts], period / samples, spec.wheelbase, substeps)
            z[..., 3:] = np.clip(z[..., 3:], spec.state_lower[3:], spec.state_upper[3:])
    err = states[horizon_steps:] - z
    pos = np.linalg.norm(err[..., :2], axis=-1)
    heading = np.abs((err[..., 2] + np.pi) % (2 * np.pi) - np.pi)
    return PredictionError(horizon_steps, float(pos.max()), float(np.sqrt((pos**2).mean())),
                           float(heading.max()), float(np.abs(err[..., 3]).max()),
                           float(np.abs(err[..., 4]).max()))
