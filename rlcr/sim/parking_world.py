"""The world of the MuJoCo parking environments: a scenario on the MuJoCo plant, measured exactly.

`ParkingWorld(scenario, config, parked)` simulates the scenario's vehicles on `MujocoPlant` (one step = one
control period tau, contacts included), except the `parked` ones: those become static boxes of the MuJoCo
model, like the lot's rows of parked cars (a push does not move them; their state stays the start). After
every step it measures, per vehicle, the exact (FCL, `rlcr.sim.distances`) distances to the nearest
obstacles and vehicles, the clearance to the geofence and the contacts the plant reported for it, and puts
together its observation, goals and `info` (`rlcr.sim.parking_obs`).

The measuring is `ParkingMeasure`'s, which needs nothing but the scenario and every vehicle's state (a parked
vehicle is measured as a vehicle standing at its start): the policy controller (`rlcr.sim.policy_controller`)
observes through it too, so that a policy sees in the closed loop exactly what it saw in this world.

`info` of a vehicle in a step: `is_success` (at its goal), `cost` (1.0 when the exact distance to any body
fell below the scenario's d_min at the end of the step, or the vehicle was in contact in any physics step of
it, or its body left the geofence: the Safety-Gymnasium convention; else 0.0), `min_distance` (m, FCL, to
the nearest body at the end of the step), `contacts` (physics steps of the step in contact with another
body), `contact_bodies` (their names), `collision` (a contact, a negative distance or outside the geofence),
`fence_clearance` (m), `effort` (the effort term's |action|^2 / 2), `goal_half_size` (m), `scenario`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace

import mujoco
import numpy as np

from rlcr.core.geometry import body_polytope
from rlcr.core.plant import PlantStep
from rlcr.scenario import Obstacle, Scenario
from rlcr.sim.distances import BoxDistances, Nearest
from rlcr.sim.mujoco_plant import MujocoPlant
from rlcr.sim.parking_config import ParkingEnvConfig
from rlcr.sim.parking_obs import (
    Fence,
    achieved_goal,
    desired_goal,
    footprint_corners,
    goal_reward,
    goal_success,
    lot_center,
    observe,
)


class LeanMujocoPlant(MujocoPlant):
    """`MujocoPlant` with the same physics and the same reports, stepped with less Python per physics step:
    the steering end stop is the same clip computed on Python floats (the same IEEE arithmetic), and the
    contacts of a physics step are kept as their geom pairs, turned into body pairs once per distinct set at
    the end of the period (tests/test_parking_env.py checks that both plants agree)."""

    def step(self, inputs: np.ndarray, duration: float) -> PlantStep:
        w = self.world
        inputs, n_steps = self.checked_step(inputs, duration)
        model, data = w.model, w.data
        timestep = model.opt.timestep
        spec = w.scenario.vehicle
        data.ctrl[w.drive] = inputs[:, 0]
        omega = np.clip(inputs[:, 1], -spec.omega_max, spec.omega_max).tolist()
        steering = list(zip(w.qpos_steer[:, 0].tolist(), w.steer.tolist(), omega))
        delta_max = float(spec.delta_max)
        qpos, ctrl = data.qpos, data.ctrl
        per_sample = n_steps // self.samples_per_period
        touching: Counter[bytes] = Counter()  # the contacts' geom pairs of a physics step -> such steps
        states = []
        for k in range(1, n_steps + 1):
            for q, actuator, rate in steering:  # np.clip(rate, lo, hi) is min(max(rate, lo), hi)
                delta = float(qpos[q])
                lo, hi = (-delta_max - delta) / timestep, (delta_max - delta) / timestep
                ctrl[actuator] = min(max(rate, lo), hi)
            mujoco.mj_step(model, data)
            if data.ncon:
                touching[data.contact.geom[: data.ncon].tobytes()] += 1
            if k % per_sample == 0:
                states.append(w.read_states())
        contacts: Counter[tuple[str, str]] = Counter()
        kind = data.contact.geom.dtype
        for geoms, n in touching.items():
            for pair in self._contact_pairs(np.frombuffer(geoms, dtype=kind).reshape(-1, 2)):
                contacts[pair] += n
        times = self.time + duration * np.arange(1, self.samples_per_period + 1) / self.samples_per_period
        self.time += duration
        return PlantStep(times=times, states=np.stack(states), contacts=dict(contacts))

    def _contact_pairs(self, geoms: np.ndarray) -> set[tuple[str, str]]:
        """`MujocoWorld.contact_pairs` of one physics step's contacts, given by their geom pairs (n, 2)."""
        w = self.world
        pairs = set()
        for a, b in np.sort(w.geom_owner[geoms], axis=1).tolist():
            if a >= 0:
                pairs.add((w.body_names[a], w.body_names[b]))
        return pairs


class ParkingMeasure:
    """A vehicle's observation, goals and exact distances in a scenario, from every vehicle's state: the
    vehicles' boxes posed at their states, the lot's obstacles, its geofence and the targets (module
    docstring). `place(states)` sets the states; the other methods measure at them."""

    def __init__(self, scenario: Scenario, config: ParkingEnvConfig):
        self.scenario, self.config, self.spec = scenario, config, scenario.vehicle
        self.ids = scenario.vehicle_ids
        lot = scenario.lot
        self.boxes = BoxDistances.of_scenario(scenario, config.physics.collision_height)
        n_vehicles = len(self.ids)
        self.obstacle_boxes = tuple(range(n_vehicles, n_vehicles + len(lot.obstacles)))
        self.vehicle_box = {v: k for k, v in enumerate(self.ids)}
        fence = lot.geofence
        self.fence = Fence(fence.A, fence.b)
        self.center = lot_center(fence.vertices)
        self.targets = {t.id: t.target for t in scenario.vehicles}
        self._desired = {v: desired_goal(t.center, t.psi, self.center, config)
                         for v, t in self.targets.items()}
        self._half = {v: np.array([(t.x_range[1] - t.x_range[0]) / 2, (t.y_range[1] - t.y_range[0]) / 2])
                      for v, t in self.targets.items()}
        self.states = np.stack([v.start.as_state() for v in scenario.vehicles])
        self.place(self.states)

    def place(self, states: np.ndarray) -> None:
        """Every vehicle at its state: `states` (V, 5) in the scenario's vehicle order (kept, not copied)."""
        if states.shape != (len(self.ids), 5):
            raise ValueError(f"states must have shape ({len(self.ids)}, 5), got {states.shape}")
        self.states = states
        self.boxes.set_poses(states[:, :3])

    def measure(self, vehicle: str) -> tuple[list[Nearest], list[Nearest], tuple[float, tuple[float, float]]]:
        """(nearest obstacles, nearest other vehicles, (fence clearance, outward normal)) of `vehicle`; at
        least one of each kind, where there is one, for min_distance."""
        box, config = self.vehicle_box[vehicle], self.config
        obstacles = self.boxes.nearest(box, self.obstacle_boxes, max(1, config.nearest_obstacles))
        others = [self.vehicle_box[v] for v in self.ids if v != vehicle]
        vehicles = self.boxes.nearest(box, others, max(1, config.vehicle_slots))
        corners = footprint_corners(self.states[box], self.spec)
        return obstacles, vehicles, self.fence.clearance(corners)

    def goals(self, vehicle: str) -> tuple[np.ndarray, np.ndarray]:
        """(achieved_goal, desired_goal) of `vehicle` now (fresh arrays)."""
        state = self.states[self.vehicle_box[vehicle]]
        return achieved_goal(state, self.center, self.config, self.spec), self._desired[vehicle].copy()

    def half_size(self, vehicle: str) -> np.ndarray:
        """The half sizes (m) of `vehicle`'s target box (a fresh array)."""
        return self._half[vehicle].copy()

    def observe(self, vehicle: str) -> tuple[dict, tuple[list[Nearest], list[Nearest],
                                                         tuple[float, tuple[float, float]]]]:
        """(the observation dict of `vehicle`, the measurement it was made of: `measure`'s)."""
        obstacles, vehicles, fence = measured = self.measure(vehicle)
        state = self.states[self.vehicle_box[vehicle]]
        target = self.targets[vehicle]
        goal = np.array([*target.center, target.psi])
        nearby = [(n, self.states[n.index]) for n in vehicles]  # a vehicle's box index is its row
        vector = observe(state, goal, fence, obstacles, nearby, self.center, self.config, self.spec)
        achieved, desired = self.goals(vehicle)
        return {"observation": vector, "achieved_goal": achieved, "desired_goal": desired}, measured


class ParkingWorld:
    """A scenario's vehicles on the MuJoCo plant, the `parked` ones as static boxes (module docstring)."""

    def __init__(self, scenario: Scenario, config: ParkingEnvConfig, parked: tuple[str, ...] = ()):
        self.scenario, self.config, self.spec = scenario, config, scenario.vehicle
        self.ids = scenario.vehicle_ids
        self.parked = tuple(v for v in self.ids if v in set(parked))
        self.moving = tuple(v for v in self.ids if v not in set(parked))
        self.moving_rows = np.array([self.ids.index(v) for v in self.moving], dtype=int)
        self.starts = np.stack([v.start.as_state() for v in scenario.vehicles])
        lot = scenario.lot
        parked_boxes = tuple(Obstacle(v, body_polytope(scenario.task(v).start.as_state(), self.spec))
                             for v in self.parked)
        simulated = replace(scenario, lot=replace(lot, obstacles=lot.obstacles + parked_boxes),
                            vehicles=tuple(scenario.task(v) for v in self.moving))
        physics = config.physics
        physics.check_period(config.mpc.tau, "mujoco")
        self.plant = LeanMujocoPlant(simulated, physics, physics.samples_per_period)
        self.measured = ParkingMeasure(scenario, config)
        self.boxes, self.vehicle_box = self.measured.boxes, self.measured.vehicle_box
        self.center = self.measured.center
        self.states = self.starts.copy()
        self.time = 0.0
        self.last_step: PlantStep | None = None

    def reset(self, start_states: dict[str, np.ndarray] | None = None) -> None:
        """Every vehicle back at its start, or the moving ones named in `start_states` at the state
        (x, y, psi, v, delta) given there instead (for one episode: the next reset starts as before)."""
        self.states = self.starts.copy()
        for vehicle, state in (start_states or {}).items():
            if vehicle not in self.moving:
                raise ValueError(f"start_states: {vehicle!r} is not a moving vehicle of the world")
            self.states[self.ids.index(vehicle)] = state
        self.plant.reset(self.states[self.moving_rows])
        self.time = 0.0
        self.last_step = None
        self._place()

    def _place(self) -> None:
        self.measured.place(self.states)

    def step(self, inputs: np.ndarray) -> PlantStep:
        """One control period with inputs (len(moving), 2) (clipped to the limits by the plant)."""
        inputs = np.asarray(inputs, dtype=float).reshape(len(self.moving), 2)
        step = self.plant.step(inputs, self.config.mpc.tau)
        self.states = self.states.copy()
        self.states[self.moving_rows] = step.final
        self.time = step.times[-1]
        self.last_step = step
        self._place()
        return step

    # ------------------------------------------------------------ measuring one vehicle

    def contacts_of(self, vehicle: str) -> tuple[int, tuple[str, ...]]:
        """Physics steps of the last step in which `vehicle` touched another body, and those bodies."""
        if self.last_step is None:
            return 0, ()
        count, bodies = 0, []
        for (a, b), n in self.last_step.contacts.items():
            if vehicle in (a, b):
                count += n
                bodies.append(b if a == vehicle else a)
        return count, tuple(sorted(set(bodies)))

    def measure(self, vehicle: str) -> tuple[list[Nearest], list[Nearest], tuple[float, tuple[float, float]]]:
        """`ParkingMeasure.measure` of `vehicle` now."""
        return self.measured.measure(vehicle)

    def goals(self, vehicle: str) -> tuple[np.ndarray, np.ndarray]:
        """(achieved_goal, desired_goal) of `vehicle` now (fresh arrays)."""
        return self.measured.goals(vehicle)

    def half_size(self, vehicle: str) -> np.ndarray:
        """The half sizes (m) of `vehicle`'s target box (a fresh array)."""
        return self.measured.half_size(vehicle)

    def observe(self, vehicle: str, action: np.ndarray | None = None) -> tuple[dict, dict]:
        """(observation dict, info) of `vehicle` after the last step; `action` (the agent's, in [-1, 1]^2)
        for the effort term."""
        obs, (obstacles, vehicles, fence) = self.measured.observe(vehicle)
        achieved, desired = obs["achieved_goal"], obs["desired_goal"]
        half = self.half_size(vehicle)
        distances = [n.distance for n in (*obstacles[:1], *vehicles[:1])]
        min_distance = min(distances) if distances else float("inf")
        contacts, bodies = self.contacts_of(vehicle)
        clearance = fence[0]
        collision = contacts > 0 or min_distance < 0 or clearance < 0
        effort = 0.0 if action is None else float(np.sum(np.square(action)) / 2)
        info = {
            "is_success": bool(goal_success(achieved, desired, half, self.config, self.spec)),
            "cost": float(collision or min_distance < self.scenario.safety_distance),
            "min_distance": float(min_distance),
            "contacts": int(contacts),
            "contact_bodies": bodies,
            "collision": bool(collision),
            "fence_clearance": float(clearance),
            "effort": effort,
            "goal_half_size": half,
            "scenario": self.scenario.name,
        }
        return obs, info

    def reward(self, obs: dict, info: dict) -> float:
        return float(goal_reward(obs["achieved_goal"], obs["desired_goal"], info, self.config, self.spec,
                                 info["goal_half_size"]))
