"""The discrete grid world of the paper: mechanics (`world`), episodes, observations, pictures, and the
PettingZoo (`env.ParkingGridEnv`) and Gymnasium (`gym`) interfaces. Importing it registers `rlcr/ParkingGrid-v0`.
"""

import gymnasium

from rlcr.grid.gym import ENV_ID

# Guarded: registering an id twice makes Gymnasium warn, and importlib.reload would do just that.
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="rlcr.grid.gym:ParkingGridEgoEnv")
