"""Collision-margin audit of driven trajectories by two independent distance engines.

For every vehicle pair and every vehicle-obstacle pair, at every sample (control steps plus at least
`min_samples_per_period` samples per control period; coarser data is interpolated), python-fcl computes the
signed distance of the collision boxes (negative: minus the penetration depth). FCL's GJK distance between
separated boxes is wrong when faces are parallel (fcl issue #508; e.g. two cars one behind the other: 4.02 m
instead of 3.6 m), the common case in a lot with axis-aligned rows. So FCL is used in three exact steps:
`fcl.collide` on the boxes (a dedicated box-box SAT test) decides overlap; separated pairs get the distance
between the boxes as triangle meshes (BVH, exact triangle-triangle distances); overlapping pairs get
`fcl.distance` with `enable_signed_distance` (EPA; without that flag FCL returns -1 for any overlap). Per
pair the audit keeps the minimum, its time, every interval spent below d_min, and the samples at which
MuJoCo's collision detection finds a contact at the same poses (plus the contacts the plant reported during
the run, when given). The FCL queries are `rlcr.sim.distances.BoxDistances`'.

Cross-check: MuJoCo's `mj_geomDistance` on the same poses must agree with FCL to `engine_tolerance` (1e-6 m)
wherever either engine sees the boxes apart. Both engines see the boxes of `rlcr.sim.mjcf` (footprint x
collision height). For separated boxes the two agree to about 1e-11 m. Where both report an overlap they
agree that it is a collision, and only that is required: penetration depths come from two EPA
implementations whose depths differ (by about 1e-5 m on sub-millimetre overlaps, by centimetres as the depth
approaches the box height). A disagreement raises `EngineDisagreement`.

`audit.json` (`Audit.write`) is strict JSON: `min_vehicle_vehicle` and `min_vehicle_obstacle` are null when
the scenario has no pair of that kind (one vehicle; no obstacles). `Audit.read` reads it back, checking every
field, and recomputes the derived figures (violations, contacts, ok) from the pairs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from rlcr.core.config import ConfigError
from rlcr.core.errors import RlcrError, RlcrFailure
from rlcr.core.trajectory import Trajectories, interpolate_states
from rlcr.core.userfiles import RunFileError, read_json, write_json
from rlcr.scenario import Scenario
from rlcr.sim.distances import BoxDistances
from rlcr.sim.mjcf import VehiclePhysics
from rlcr.sim.mujoco_plant import MujocoWorld

AUDIT_FILE = "audit.json"
MAX_AUDIT_SAMPLES = 2_000_000
"""Most samples one audit checks (after densifying): 20 000 s of driving at 10 samples per 0.1-s period, a
hundred times the longest closed loop rlcr runs by default; more means a corrupt control period or time axis,
and would take days."""


class EngineDisagreement(RlcrFailure):
    """FCL and MuJoCo disagree about a distance: one of them is wrong, the audit cannot be trusted."""


class AuditInputError(ValueError, RlcrError):
    """Trajectories that cannot be audited in the given scenario (names, shapes, sampling)."""


MAX_SAMPLES_PER_PERIOD = 1000
"""Most audit samples per control period (every 0.1 ms at the paper's tau): finer is no more exact."""


class AuditConfigError(ConfigError, AuditInputError):
    """Audit settings that cannot be used."""


@dataclass(frozen=True)
class AuditConfig:
    """How densely the audit samples and how closely its two engines must agree. The boxes' height is the
    plant's (`PlantConfig.collision_height`, passed to `audit` as `physics`)."""

    engine_tolerance: float = 1e-6
    """Largest allowed |FCL - MuJoCo| distance (m) where either engine sees the boxes apart: the engines agree
    to about 1e-11 m on separated boxes, so a larger gap means one of them is wrong."""
    min_samples_per_period: int = 10
    """Samples per control period the audit checks at least (every 10 ms at tau 0.1 s, as the plants report);
    coarser trajectories are interpolated."""
    distance_cap: float = 100.0
    """MuJoCo reports distances up to this (m), larger than any lot."""

    def __post_init__(self) -> None:
        if not (isinstance(self.min_samples_per_period, int)
                and 1 <= self.min_samples_per_period <= MAX_SAMPLES_PER_PERIOD):
            raise AuditConfigError(f"min_samples_per_period must be 1..{MAX_SAMPLES_PER_PERIOD}, got "
                                   f"{self.min_samples_per_period}")
        if not (0 <= self.engine_tolerance < math.inf and 0 < self.distance_cap < math.inf):
            raise AuditConfigError("engine_tolerance must be >= 0 and finite and distance_cap positive and "
                                   f"finite, got {self.engine_tolerance} and {self.distance_cap}")


@dataclass(frozen=True)
class Interval:
    """A stretch of samples below d_min: first and last sample times and the smallest distance in it."""

    start: float
    end: float
    min_distance: float


@dataclass(frozen=True)
class PairAudit:
    first: str  # a vehicle id
    second: str  # a vehicle id or an obstacle name
    kind: str  # "vehicle-vehicle" or "vehicle-obstacle"
    min_distance: float  # m, FCL signed distance
    time_of_min: float  # s
    below_d_min: tuple[Interval, ...]
    contact_samples: int  # samples at which MuJoCo detects a contact at the sampled poses
    plant_contacts: int  # contacts the plant reported during the run (MuJoCo: physics steps in contact)


@dataclass(frozen=True)
class Audit:
    scenario: str
    d_min: float
    n_samples: int
    max_sample_interval: float  # s
    engine_max_disagreement: float  # m, over the samples where agreement is required
    engine_tolerance: float
    pairs: tuple[PairAudit, ...] = field(default_factory=tuple)

    def _min(self, kind: str) -> float:
        values = [p.min_distance for p in self.pairs if p.kind == kind]
        return min(values) if values else math.inf

    @property
    def min_vehicle_vehicle(self) -> float:
        return self._min("vehicle-vehicle")

    @property
    def min_vehicle_obstacle(self) -> float:
        return self._min("vehicle-obstacle")

    @property
    def violations(self) -> int:
        """Number of intervals below d_min over all pairs."""
        return sum(len(p.below_d_min) for p in self.pairs)

    @property
    def contacts(self) -> int:
        return sum(p.contact_samples + p.plant_contacts for p in self.pairs)

    @property
    def ok(self) -> bool:
        return self.violations == 0 and self.contacts == 0

    def summary(self) -> str:
        def metres(d: float) -> str:
            return f"{d:.4f} m" if math.isfinite(d) else "- (no such pair)"

        lines = [(f"audit of {self.scenario}: {self.n_samples} samples (max interval "
                  f"{self.max_sample_interval:.4f} s), d_min {self.d_min} m, FCL vs MuJoCo max disagreement "
                  f"{self.engine_max_disagreement:.2e} m"),
                 (f"  min distance vehicle-vehicle {metres(self.min_vehicle_vehicle)}, vehicle-obstacle "
                  f"{metres(self.min_vehicle_obstacle)}, {self.violations} interval(s) below d_min, "
                  f"{self.contacts} contact(s)")]
        for p in self.pairs:
            if p.below_d_min or p.contact_samples or p.plant_contacts:
                spans = ", ".join(f"[{i.start:.2f}, {i.end:.2f}] s min {i.min_distance:.4f} m"
                                  for i in p.below_d_min)
                lines.append(f"  {p.first} / {p.second}: min {p.min_distance:.4f} m at {p.time_of_min:.2f} "
                             f"s; below d_min {spans or 'never'}; contacts {p.contact_samples} sampled, "
                             f"{p.plant_contacts} in plant")
        lines.append("  ok" if self.ok else "  NOT ok")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """The fields, plus the derived figures; a minimum over no pairs is None (null in JSON)."""
        data = asdict(self)
        data.update(min_vehicle_vehicle=_finite_or_none(self.min_vehicle_vehicle),
                    min_vehicle_obstacle=_finite_or_none(self.min_vehicle_obstacle),
                    violations=self.violations, contacts=self.contacts, ok=self.ok)
        return data

    @classmethod
    def from_dict(cls, data: Any, source: str = "audit") -> Audit:
        """The audit `to_dict` gave; every field is checked (RunFileError naming `source`), derived ones
        are recomputed."""
        problems: list[str] = []
        table = _fields_of(cls, data, "audit", problems, skip=("pairs",))
        raw_pairs = data.get("pairs") if isinstance(data, dict) else None
        if not isinstance(raw_pairs, list):
            problems.append("audit: pairs must be a list")
            raw_pairs = []
        pairs = []
        for k, raw in enumerate(raw_pairs):
            pair = _fields_of(PairAudit, raw, f"pairs[{k}]", problems, skip=("below_d_min",))
            spans = raw.get("below_d_min") if isinstance(raw, dict) else None
            if not isinstance(spans, list):
                problems.append(f"pairs[{k}]: below_d_min must be a list")
                spans = []
            intervals = [_fields_of(Interval, i, f"pairs[{k}].below_d_min[{j}]", problems)
                         for j, i in enumerate(spans)]
            if pair is not None and None not in intervals:
                pairs.append(PairAudit(**pair, below_d_min=tuple(Interval(**i) for i in intervals)))
        if problems or table is None:
            raise RunFileError(f"{source}: not an audit of rlcr's: {'; '.join(problems[:3])}"
                               f"{f' (and {len(problems) - 3} more)' if len(problems) > 3 else ''}")
        return cls(**table, pairs=tuple(pairs))

    def write(self, path: str | Path) -> Path:
        """Write the audit as strict JSON, atomically (see the module docstring for null)."""
        return write_json(self.to_dict(), path)

    @classmethod
    def read(cls, path: str | Path) -> Audit:
        return cls.from_dict(read_json(path, "audit"), str(path))


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


# JSON value types accepted for a field of each annotation, and how an error names them
_FIELD_TYPES = {"str": ((str,), "a string"), "float": ((int, float), "a finite number"),
                "int": ((int,), "an integer")}


def _fields_of(cls: type, data: Any, where: str, problems: list[str],
               skip: tuple[str, ...] = ()) -> dict | None:
    """The fields of dataclass `cls` (str, float, int) taken from the JSON object `data`, or None with the
    problems appended; floats must be finite."""
    if not isinstance(data, dict):
        problems.append(f"{where} must be an object")
        return None
    values, before = {}, len(problems)
    for f in fields(cls):
        if f.name in skip:
            continue
        value = data.get(f.name)
        kinds, described = _FIELD_TYPES[f.type]
        if (isinstance(value, bool) or not isinstance(value, kinds)
                or (f.type == "float" and not math.isfinite(value))):
            problems.append(f"{where}: {f.name} must be {described}, got {value!r:.40}")
            continue
        values[f.name] = float(value) if f.type == "float" else value
    return values if len(problems) == before else None


def densify(t: np.ndarray, states: np.ndarray, max_interval: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples (t, states (V, T, 5)) refined so that no interval exceeds max_interval; new poses are linear
    interpolations (heading unwrapped). Original samples are kept. More than MAX_AUDIT_SAMPLES samples in all
    raise AuditInputError."""
    t = np.asarray(t, dtype=float)
    pieces = np.maximum(1.0, np.ceil(np.diff(t) / max_interval - 1e-9))
    if not np.isfinite(pieces).all() or pieces.sum() + 1 > MAX_AUDIT_SAMPLES:
        raise AuditInputError(f"sampling {t[-1] - t[0]:.6g} s every {max_interval:.3g} s takes more than the "
                              f"{MAX_AUDIT_SAMPLES} samples an audit checks (is the control period right?)")
    pieces = pieces.astype(int)
    if np.all(pieces == 1):
        return t, states
    fine = np.concatenate([t[k] + (t[k + 1] - t[k]) * np.arange(n) / n for k, n in enumerate(pieces)]
                          + [t[-1:]])
    return fine, interpolate_states(t, states, fine)


def audit(t: np.ndarray, states: np.ndarray, vehicle_ids: tuple[str, ...], scenario: Scenario,
          control_period: float, plant_contacts: dict[tuple[str, str], int] | None = None,
          config: AuditConfig = AuditConfig(), physics: VehiclePhysics = VehiclePhysics()) -> Audit:
    """The audit of trajectories (t (T,), states (V, T, 5) for `vehicle_ids`) in the scenario's lot, with the
    collision boxes `physics.collision_height` tall (the plant's: `RunConfig.physics`).

    Trajectories that do not fit the scenario (unknown vehicles, shapes, contacts of unknown bodies, a
    sampling finer than MAX_AUDIT_SAMPLES allows) raise AuditInputError before any distance is computed."""
    t, states = np.asarray(t, dtype=float), np.asarray(states, dtype=float)
    vehicle_ids = tuple(vehicle_ids)
    if (t.ndim != 1 or states.ndim != 3 or states.shape[:2] != (len(vehicle_ids), t.shape[0])
            or states.shape[2] < 3):
        raise AuditInputError(f"states must have shape ({len(vehicle_ids)}, {t.shape[0]}, 5), got "
                              f"{states.shape}")
    unknown = [v for v in vehicle_ids if v not in scenario.vehicle_ids]
    if unknown or len(set(vehicle_ids)) != len(vehicle_ids) or not vehicle_ids:
        raise AuditInputError(f"the trajectories' vehicles {list(vehicle_ids)} are not distinct vehicles of "
                              f"scenario {scenario.name!r}, which has {', '.join(scenario.vehicle_ids)}")
    if not (control_period > 0 and math.isfinite(control_period)):
        raise AuditInputError(f"control_period must be > 0, got {control_period}")
    t, states = densify(t, states, control_period / config.min_samples_per_period)
    world = MujocoWorld(scenario.subset(vehicle_ids), physics)
    names = (*vehicle_ids, *world.obstacle_names)
    V = len(vehicle_ids)
    pairs = [(a, b) for a in range(V) for b in range(a + 1, len(names))]
    reported = plant_contacts or {}
    pair_index = {(names[a], names[b]): k for k, (a, b) in enumerate(pairs)}
    unknown_pairs = [p for p in reported if p not in pair_index and p[::-1] not in pair_index]
    if unknown_pairs:
        raise AuditInputError(f"plant contacts name unknown pairs {unknown_pairs[:3]}; bodies are "
                              f"{list(names)}")

    boxes = BoxDistances.of_scenario(scenario.subset(vehicle_ids), physics.collision_height)  # as `names`

    distances = np.empty((len(pairs), t.shape[0]))
    contact_samples = np.zeros(len(pairs), dtype=int)
    worst = 0.0
    m, d, geoms = world.model, world.data, world.collision_geoms
    for s in range(t.shape[0]):
        poses = states[:, s, :3]
        boxes.set_poses(poses)
        world.set_poses(poses)
        for k, (a, b) in enumerate(pairs):
            d_fcl = boxes.distance(a, b)
            d_mj = mujoco.mj_geomDistance(m, d, geoms[a], geoms[b], config.distance_cap, None)
            distances[k, s] = d_fcl
            if max(d_fcl, d_mj) >= 0:
                gap = abs(d_fcl - d_mj)
                worst = max(worst, gap)
                agree = gap <= config.engine_tolerance
            else:
                agree = True  # both see a collision; depths are not compared (see the module docstring)
            if not agree:
                raise EngineDisagreement(f"{names[a]} / {names[b]} at t = {t[s]:.4f} s: FCL says "
                                         f"{d_fcl:.9f} m, MuJoCo {d_mj:.9f} m (tolerance "
                                         f"{config.engine_tolerance} m)")
        for pair in world.contact_pairs():
            contact_samples[pair_index[pair]] += 1

    results = []
    for k, (a, b) in enumerate(pairs):
        row = distances[k]
        i = int(np.argmin(row))
        plant = reported.get((names[a], names[b]), 0) + reported.get((names[b], names[a]), 0)
        kind = "vehicle-vehicle" if b < V else "vehicle-obstacle"
        results.append(PairAudit(
            names[a], names[b], kind, float(row[i]), float(t[i]),
            _intervals_below(t, row, scenario.safety_distance), int(contact_samples[k]), int(plant)))
    return Audit(scenario.name, scenario.safety_distance, int(t.shape[0]), float(np.diff(t).max()), worst,
                 config.engine_tolerance, tuple(results))


def _intervals_below(t: np.ndarray, distance: np.ndarray, d_min: float) -> tuple[Interval, ...]:
    below = distance < d_min
    edges = np.diff(np.concatenate([[0], below.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return tuple(Interval(float(t[s]), float(t[e - 1]), float(distance[s:e].min()))
                 for s, e in zip(starts, ends))


def audit_trajectories(trajectories: Trajectories, scenario: Scenario, config: AuditConfig = AuditConfig(),
                       physics: VehiclePhysics = VehiclePhysics()) -> Audit:
    """`audit` of saved trajectories (`rlcr.core.trajectory.Trajectories`)."""
    return audit(trajectories.t, trajectories.states, trajectories.vehicles, scenario,
                 trajectories.control_period, trajectories.contacts, config, physics)
