"""MJCF (MuJoCo XML) of a scenario: the lot, the parked cars and the controlled vehicles.

Collision geometry is exactly the planning geometry: one box per vehicle with the footprint of
`VehicleSpec` (3.9 x 1.8 m, from `rear_overhang` behind to `front_length` ahead of the rear axle) and one box
per obstacle rectangle of the lot. All collision boxes span the same height [0, collision_height], so the
3-D distance between two of them equals the planar distance of their footprints (while the penetration is
shallower than that height). Collision boxes sit in geom group 3, hidden in renders; what one sees are
visual-only geoms (contype = conaffinity = 0): car-shaped bodies, wheels, parking lines.

Contact filtering (MuJoCo collides two geoms when contype1 & conaffinity2 or contype2 & conaffinity1):
vehicles have contype 1, conaffinity 1 | 2; obstacles contype 2, conaffinity 0. So vehicle-vehicle and
vehicle-obstacle pairs collide, obstacle-obstacle pairs and all visual geoms never do.

A vehicle is a jointed body (not mocap: mocap bodies get no contacts with static geoms). Its frame is the
rear axle. Its joints slide along world x and y and turn about z, with `ref` set to the start pose, so the
model loads with every vehicle at its start and qpos reads (x, y, psi) in world coordinates. A child body at
the front axle turns on the steering hinge (qpos = delta); the two visible front wheels turn with it through
joint equalities. How the actuators make the body a no-slip kinematic bicycle is explained in
`rlcr.sim.mujoco_plant`.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from rlcr.core.config import ConfigError
from rlcr.core.errors import RlcrError
from rlcr.core.geometry import Polytope
from rlcr.scenario import Scenario, VehicleSpec

RGBA = tuple[float, float, float, float]

# The paper's colours for vehicles 0..3, then more for larger scenarios (cycled beyond).
VEHICLE_COLORS: tuple[RGBA, ...] = (
    (1.0, 0.55, 0.0, 1.0),  # orange
    (0.0, 0.8, 0.9, 1.0),  # cyan
    (0.55, 0.55, 0.55, 1.0),  # grey
    (0.9, 0.1, 0.8, 1.0),  # magenta
    (0.2, 0.75, 0.2, 1.0),  # green
    (0.95, 0.9, 0.1, 1.0),  # yellow
    (0.25, 0.35, 0.95, 1.0),  # blue
    (0.9, 0.15, 0.15, 1.0),  # red
)

GRAVITY = 9.81
VEHICLE_CONTYPE, VEHICLE_CONAFFINITY = 1, 1 | 2
OBSTACLE_CONTYPE, OBSTACLE_CONAFFINITY = 2, 0
COLLISION_GROUP = 3  # hidden by default in MuJoCo's renderer
# Wheel centres sit high enough that the wheel tops poke out of the car's shell: seen from above, the front
# wheels show the steering angle. (No vertical dynamics, so this changes nothing physical.)
WHEEL_HEIGHT = 0.55


class MjcfError(ValueError, RlcrError):
    """A scenario that cannot be turned into MJCF."""


@dataclass(frozen=True)
class VehiclePhysics:
    """Mass, actuator stiffness and collision-box height of the MuJoCo vehicles (see `rlcr.sim.mujoco_plant`
    for their roles); the plant's settings (`rlcr.sim.config.PlantConfig`) hold them."""

    mass: float = 1500.0
    """Mass of every vehicle (kg), a compact car's."""
    collision_height: float = 1.5
    """Height of every collision box, vehicles and obstacles alike (m): a car's, and the same for all boxes so
    that the 3-D distance of two boxes is the planar distance of their footprints (also in the audit)."""
    drive_time_constant: float = 0.005
    """Time constant of the speed servo (s; kv = mass / this): one physics step, so v' = a up to a lag far
    below the 0.1-s control period."""
    grip_time_constant: float = 1e-4
    """Time constant of the lateral no-slip dampers at both axles (s; kv = mass / this): tyres of a huge
    cornering stiffness; the implicitfast integrator keeps them stable."""
    steer_time_constant: float = 1e-3
    """Time constant of the steering-rate servo (s; kv = steer_inertia / this), a fifth of a physics step."""
    steer_inertia: float = 1.0
    """Inertia about the steering axis (kg m^2, the joint's armature)."""
    friction_coefficient: float = 1.0
    """Tyre-road friction mu (dry asphalt): the drive and each axle's lateral force are capped at mu m g."""
    timestep: float = 0.005
    """Physics step (s) of the implicitfast integrator: 20 steps per 0.1-s control period."""

    def __post_init__(self) -> None:
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.type == "float"}
        bad = [f"{name} must be a positive finite number, got {value}" for name, value in values.items()
               if not (value > 0 and math.isfinite(value))]
        if bad:
            raise ConfigError("; ".join(bad))

    @property
    def traction_limit(self) -> float:
        return self.friction_coefficient * self.mass * GRAVITY


@dataclass(frozen=True)
class Rectangle:
    """A rectangle by centre, half sizes along its own axes, and the angle of its first axis."""

    center: tuple[float, float]
    half_size: tuple[float, float]
    angle: float


def polytope_rectangle(polytope: Polytope, what: str) -> Rectangle:
    """The rectangle a polytope describes; MjcfError when it is not a rectangle (MJCF boxes only)."""
    v = polytope.vertices
    if len(v) != 4:
        raise MjcfError(f"{what}: only rectangular obstacles can be simulated, this one has {len(v)} "
                        "vertices")
    edges = np.roll(v, -1, axis=0) - v
    lengths = np.linalg.norm(edges, axis=1)
    cosines = [abs(edges[k] @ edges[(k + 1) % 4]) / (lengths[k] * lengths[(k + 1) % 4]) for k in range(4)]
    if max(cosines) > 1e-9:
        raise MjcfError(f"{what}: only rectangular obstacles can be simulated, this quadrilateral is not one")
    angle = math.atan2(edges[0][1], edges[0][0])
    center = v.mean(axis=0)
    return Rectangle((float(center[0]), float(center[1])), (lengths[0] / 2, lengths[1] / 2), angle)


def parked_car_slots(rect: Rectangle, spec: VehicleSpec,
                     spot_width: float) -> list[tuple[float, float, float]]:
    """Body-centre poses (x, y, yaw) of cars drawn in a row of parked cars.

    A row is `n` spots of `spot_width` side by side, each car `spec.width` wide in the middle of its spot, so
    the row's rectangle is n * spot_width - (spot_width - width) across. The cars point along the rectangle
    axis in which they fit and across which the spots tile best; a rectangle too small for a car gets none.
    """
    gap = spot_width - spec.width
    best = None
    for across in (0, 1):
        extent_across, depth = 2 * rect.half_size[across], 2 * rect.half_size[1 - across]
        n = max(1, round((extent_across + gap) / spot_width))
        residual = abs(n * spot_width - gap - extent_across)
        fits = depth + 1e-9 >= spec.length and extent_across + 1e-9 >= spec.width
        if fits and (best is None or residual < best[0]):
            best = (residual, across, n)
    if best is None:
        return []
    _, across, n = best
    angle_across = rect.angle + across * math.pi / 2
    axis_across = np.array([math.cos(angle_across), math.sin(angle_across)])
    yaw = rect.angle + (1 - across) * math.pi / 2  # cars point along the other axis
    centre = np.array(rect.center)
    pitch = (2 * rect.half_size[across] - spec.width) / (n - 1) if n > 1 else 0.0
    offsets = [-(n - 1) / 2 * pitch + k * pitch for k in range(n)]
    return [(*(centre + o * axis_across), yaw) for o in offsets]


def parking_line_offsets(rect: Rectangle, spec: VehicleSpec, spot_width: float) -> tuple[int, list[float]]:
    """(axis across the spots, offsets from the centre of the spot boundaries) of a row of parked cars."""
    slots = parked_car_slots(rect, spec, spot_width)
    if not slots:
        return 0, []
    car_yaw = slots[0][2]
    across = 0 if abs(math.cos(car_yaw - rect.angle)) < 0.5 else 1
    n = len(slots)
    half_row = rect.half_size[across] + (spot_width - spec.width) / 2
    return across, [-half_row + k * 2 * half_row / n for k in range(n + 1)]


def _fmt(*values: float) -> str:
    return " ".join(f"{float(v):.12g}" for v in values)


def _quat_z(angle: float) -> str:
    return _fmt(math.cos(angle / 2), 0, 0, math.sin(angle / 2))


def _sub(parent: ET.Element, tag: str, **attrs: object) -> ET.Element:
    return ET.SubElement(parent, tag, {k: str(v) for k, v in attrs.items()})


def collision_geom_name(body: str) -> str:
    """The collision geom of a vehicle or obstacle body."""
    return f"{body}/collision"


def vehicle_color(index: int) -> RGBA:
    return VEHICLE_COLORS[index % len(VEHICLE_COLORS)]


def _darker(color: RGBA, factor: float) -> RGBA:
    return (color[0] * factor, color[1] * factor, color[2] * factor, color[3])


def _car_visual(parent: ET.Element, name: str, center_x: float, color: RGBA, spec: VehicleSpec,
                alpha: float) -> None:
    """A car drawn around a body frame whose x axis points forward; `center_x` is the footprint centre."""
    body_rgba = (*color[:3], alpha)
    _sub(parent, "geom", name=f"{name}/shell", type="box", pos=_fmt(center_x, 0, 0.55),
         size=_fmt(spec.length / 2, spec.width / 2, 0.3), rgba=_fmt(*body_rgba), contype=0, conaffinity=0,
         group=1)
    _sub(parent, "geom", name=f"{name}/cabin", type="box", pos=_fmt(center_x - 0.15 * spec.length, 0, 1.1),
         size=_fmt(0.27 * spec.length, 0.42 * spec.width, 0.25), rgba=_fmt(*_darker(color, 0.6)),
         contype=0, conaffinity=0, group=1)
    windshield_x = center_x + 0.15 * spec.length
    _sub(parent, "geom", name=f"{name}/windshield", type="box", pos=_fmt(windshield_x, 0, 1.0),
         size=_fmt(0.04 * spec.length, 0.4 * spec.width, 0.15), rgba="0.15 0.2 0.3 1", contype=0,
         conaffinity=0, group=1)


def _wheel(parent: ET.Element, name: str, pos: tuple[float, float, float]) -> None:
    _sub(parent, "geom", name=name, type="cylinder", pos=_fmt(*pos), size="0.36 0.14",
         quat=_fmt(math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0), rgba="0.08 0.08 0.08 1",
         contype=0, conaffinity=0, group=1)


def _add_vehicle(world: ET.Element, actuators: ET.Element, equality: ET.Element, vid: str,
                 start: tuple[float, float, float], color: RGBA, spec: VehicleSpec,
                 physics: VehiclePhysics) -> None:
    x0, y0, psi0 = start
    h = physics.collision_height
    body = _sub(world, "body", name=vid, pos=_fmt(x0, y0, 0), quat=_quat_z(psi0))
    center_x = (spec.front_length - spec.rear_overhang) / 2
    length, width, m = spec.length, spec.width, physics.mass
    _sub(body, "inertial", pos=_fmt(center_x, 0, h / 2), mass=_fmt(m),
         diaginertia=_fmt(m * (width**2 + h**2) / 12, m * (length**2 + h**2) / 12,
                          m * (length**2 + width**2) / 12))
    # World axes expressed in the start-rotated body frame, so qpos is the world pose.
    c, s = math.cos(psi0), math.sin(psi0)
    _sub(body, "joint", name=f"{vid}/x", type="slide", axis=_fmt(c, -s, 0), ref=_fmt(x0))
    _sub(body, "joint", name=f"{vid}/y", type="slide", axis=_fmt(s, c, 0), ref=_fmt(y0))
    _sub(body, "joint", name=f"{vid}/yaw", type="hinge", axis="0 0 1", ref=_fmt(psi0))
    _sub(body, "geom", name=collision_geom_name(vid), type="box", pos=_fmt(center_x, 0, h / 2),
         size=_fmt(length / 2, width / 2, h / 2), contype=VEHICLE_CONTYPE, conaffinity=VEHICLE_CONAFFINITY,
         group=COLLISION_GROUP, rgba=_fmt(*color[:3], 0.4))
    _sub(body, "site", name=f"{vid}/rear_axle", pos=_fmt(0, 0, WHEEL_HEIGHT), size="0.08", rgba="0 0 0 0")
    _car_visual(body, vid, center_x, color, spec, alpha=0.45)  # wheels show through
    track = width / 2 - 0.14  # outer wheel faces flush with the body
    for side, y in (("rear_left", track), ("rear_right", -track)):
        _wheel(body, f"{vid}/wheel_{side}", (0.0, y, WHEEL_HEIGHT))
    steer_range = _fmt(-spec.delta_max, spec.delta_max)
    steer = _sub(body, "body", name=f"{vid}/steering", pos=_fmt(spec.wheelbase, 0, WHEEL_HEIGHT))
    _sub(steer, "inertial", pos="0 0 0", mass="1", diaginertia="0.01 0.01 0.01")
    _sub(steer, "joint", name=f"{vid}/steer", type="hinge", axis="0 0 1", range=steer_range, limited="true",
         armature=_fmt(physics.steer_inertia))
    _sub(steer, "site", name=f"{vid}/front_axle", pos="0 0 0", size="0.08", rgba="0 0 0 0")
    for side, y in (("front_left", track), ("front_right", -track)):
        wheel = _sub(body, "body", name=f"{vid}/{side}", pos=_fmt(spec.wheelbase, y, WHEEL_HEIGHT))
        _sub(wheel, "inertial", pos="0 0 0", mass="1", diaginertia="0.01 0.01 0.01")
        _sub(wheel, "joint", name=f"{vid}/steer_{side}", type="hinge", axis="0 0 1", range=steer_range,
             limited="true", armature="0.01")
        _wheel(wheel, f"{vid}/wheel_{side}", (0.0, 0.0, 0.0))
        _sub(equality, "joint", joint1=f"{vid}/steer_{side}", joint2=f"{vid}/steer", polycoef="0 1 0 0 0")
    limit = _fmt(-physics.traction_limit, physics.traction_limit)
    kv_drive = m / physics.drive_time_constant
    _sub(actuators, "general", name=f"{vid}/drive", site=f"{vid}/rear_axle", gear="1 0 0 0 0 0",
         dyntype="integrator", gaintype="fixed", gainprm=_fmt(kv_drive), biastype="affine",
         biasprm=_fmt(0, 0, -kv_drive), actlimited="true", actrange=_fmt(spec.v_min, spec.v_max),
         actearly="true", ctrllimited="true", ctrlrange=_fmt(-spec.a_max, spec.a_max), forcelimited="true",
         forcerange=limit)
    _sub(actuators, "velocity", name=f"{vid}/steer", joint=f"{vid}/steer",
         kv=_fmt(physics.steer_inertia / physics.steer_time_constant),
         ctrllimited="true", ctrlrange=_fmt(-spec.omega_max, spec.omega_max))
    kv_grip = m / physics.grip_time_constant
    for axle in ("rear", "front"):
        _sub(actuators, "velocity", name=f"{vid}/{axle}_grip", site=f"{vid}/{axle}_axle", gear="0 1 0 0 0 0",
             kv=_fmt(kv_grip))  # ctrl stays 0: zero lateral speed; no force cap (see mujoco_plant)


def _add_obstacle(world: ET.Element, name: str, rect: Rectangle, spec: VehicleSpec, spot_width: float,
                  h: float, index: int) -> None:
    body = _sub(world, "body", name=name, pos=_fmt(*rect.center, 0), quat=_quat_z(rect.angle))
    hx, hy = rect.half_size
    _sub(body, "geom", name=collision_geom_name(name), type="box", pos=_fmt(0, 0, h / 2),
         size=_fmt(hx, hy, h / 2), contype=OBSTACLE_CONTYPE, conaffinity=OBSTACLE_CONAFFINITY,
         group=COLLISION_GROUP, rgba="0.9 0.2 0.2 0.3")
    _sub(body, "geom", name=f"{name}/pad", type="box", pos="0 0 0.004", size=_fmt(hx, hy, 0.004),
         rgba="0.24 0.24 0.26 1", contype=0, conaffinity=0, group=1)
    across, offsets = parking_line_offsets(rect, spec, spot_width)
    half_depth = rect.half_size[1 - across]
    for k, o in enumerate(offsets):
        pos = (o, 0.0) if across == 0 else (0.0, o)
        size = (0.05, half_depth) if across == 0 else (half_depth, 0.05)
        _sub(body, "geom", name=f"{name}/line{k}", type="box", pos=_fmt(*pos, 0.009), size=_fmt(*size, 0.002),
             rgba="0.95 0.95 0.95 1", contype=0, conaffinity=0, group=1)
    greys = [(0.42, 0.45, 0.5), (0.55, 0.52, 0.5), (0.35, 0.38, 0.45), (0.6, 0.6, 0.62)]
    for k, (cx, cy, yaw) in enumerate(parked_car_slots(rect, spec, spot_width)):
        # Slots are in world coordinates; the car's frame is a child of the obstacle's (rotated) frame.
        c, s = math.cos(-rect.angle), math.sin(-rect.angle)
        dx, dy = cx - rect.center[0], cy - rect.center[1]
        car = _sub(body, "body", name=f"{name}/car{k}", pos=_fmt(c * dx - s * dy, s * dx + c * dy, 0),
                   quat=_quat_z(yaw - rect.angle))
        _car_visual(car, f"{name}/car{k}", 0.0, (*greys[(k + index) % len(greys)], 1.0), spec, alpha=1.0)


def scenario_mjcf(scenario: Scenario, physics: VehiclePhysics = VehiclePhysics()) -> str:
    """The MJCF text of a scenario, vehicles at their start poses."""
    spec, lot = scenario.vehicle, scenario.lot
    names = [o.name for o in lot.obstacles]
    clash = set(names) & set(scenario.vehicle_ids)
    if clash or len(set(names)) != len(names):
        raise MjcfError(f"body names must be unique: obstacle names {names} vs vehicle ids "
                        f"{list(scenario.vehicle_ids)}")
    fence = lot.geofence.vertices
    (x0, y0), (x1, y1) = fence.min(axis=0), fence.max(axis=0)
    cx, cy, half_w, half_h = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2

    root = ET.Element("mujoco", model=scenario.name)
    _sub(root, "compiler", angle="radian", autolimits="true")
    _sub(root, "option", timestep=_fmt(physics.timestep), integrator="implicitfast",
         gravity=_fmt(0, 0, -GRAVITY))
    visual = _sub(root, "visual")
    _sub(visual, "global", offwidth="1280", offheight="960")
    _sub(visual, "headlight", ambient="0.35 0.35 0.35", diffuse="0.45 0.45 0.45", specular="0.1 0.1 0.1")
    _sub(visual, "quality", shadowsize="2048")
    world = _sub(root, "worldbody")
    _sub(world, "light", name="sun", pos=_fmt(cx, cy, 40), dir="0.2 0.3 -1", directional="true",
         diffuse="0.35 0.35 0.35", castshadow="false")
    # Orthographic top-down view of the geofence with a margin, for a 4:3 image. MuJoCo's compiler rejects
    # fovy >= 180 even for orthographic cameras (where it is a length): larger lots get a cropped view in the
    # file, and the renderer refits the view to the lot and the image at run time anyway.
    _sub(world, "camera", name="top", pos=_fmt(cx, cy, 60), xyaxes="1 0 0 0 1 0", projection="orthographic",
         fovy=_fmt(min(1.08 * 2 * max(half_h, half_w * 3 / 4), 179.0)))
    _sub(world, "geom", name="ground", type="plane", pos=_fmt(cx, cy, 0),
         size=_fmt(2 * half_w, 2 * half_h, 1), rgba="0.25 0.42 0.25 1", contype=0, conaffinity=0, group=1)
    _sub(world, "geom", name="asphalt", type="box", pos=_fmt(cx, cy, 0.001), size=_fmt(half_w, half_h, 0.001),
         rgba="0.33 0.33 0.35 1", contype=0, conaffinity=0, group=1)
    for k, o in enumerate(lot.obstacles):
        rect = polytope_rectangle(o.polytope, f"obstacle {o.name!r}")
        _add_obstacle(world, o.name, rect, spec, lot.grid.cell_size, physics.collision_height, k)
    actuators, equality = ET.Element("actuator"), ET.Element("equality")
    for k, v in enumerate(scenario.vehicles):
        _add_vehicle(world, actuators, equality, v.id, (v.start.x, v.start.y, v.start.psi), vehicle_color(k),
                     spec, physics)
    root.append(equality)
    root.append(actuators)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def write_mjcf(scenario: Scenario, path: str | Path, physics: VehiclePhysics = VehiclePhysics()) -> Path:
    path = Path(path)
    path.write_text(scenario_mjcf(scenario, physics), encoding="utf-8")
    return path
