"""rlcr: multi-vehicle conflict resolution in tight spaces.

The pipeline of Shen & Borrelli, one package per stage:
scenario -> grid world and policy -> strategy -> reference -> distributed MPC -> simulation, audit, rendering.

Importing rlcr registers its Gymnasium environments (`gymnasium.make("rlcr/ParkingGrid-v0")`, the grid world;
`gymnasium.make("rlcr/ParkingMujoco-v0")`, parking in the MuJoCo lot); their entry points are strings, so
nothing heavy is imported until an environment is made.
"""

import gymnasium

__version__ = "0.1.0"

GYMNASIUM_ENVS = {
    "rlcr/ParkingGrid-v0": "rlcr.grid.gym:ParkingGridEgoEnv",
    "rlcr/ParkingMujoco-v0": "rlcr.sim.parking_env:ParkingMujocoEnv",
}
"""Every Gymnasium id rlcr registers, with its entry point."""

for _env_id, _entry_point in GYMNASIUM_ENVS.items():
    if _env_id not in gymnasium.registry:  # importlib.reload must not register twice (Gymnasium warns)
        gymnasium.register(id=_env_id, entry_point=_entry_point)
