"""Simulation: plants (kinematic, MuJoCo) and their settings (`config.PlantConfig`), the MJCF world,
off-screen rendering."""

PLANTS = ("mujoco", "kinematic")  # the plants `rlcr run` can drive (kept here: cheap to import for the CLI)
