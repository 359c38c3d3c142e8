"""Simulation: plants (kinematic, MuJoCo) and their settings (`config.PlantConfig`), the MJCF world,
off-screen rendering, exact distances (`distances`), and the MuJoCo parking environments: the Gymnasium
`ParkingMujocoEnv` (`rlcr/ParkingMujoco-v0`) and the PettingZoo `ParkingMujocoParallelEnv`, imported only
when first used (`import rlcr.sim` stays cheap)."""

import importlib

PLANTS = ("mujoco", "kinematic")  # the plants `rlcr run` can drive (kept here: cheap to import for the CLI)

_LAZY = {
    "ParkingMujocoEnv": "rlcr.sim.parking_env",
    "ParkingMujocoParallelEnv": "rlcr.sim.parking_parallel",
}
"""Names this package exports, and the module each is imported from on first use."""


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'rlcr.sim' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])
