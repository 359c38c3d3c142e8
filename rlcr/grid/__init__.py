"""The discrete grid world of the paper: pure mechanics (`world`, `episode`), then observations and pictures
(`observe`, `render`), then the PettingZoo (`env.ParkingGridEnv`) and Gymnasium (`gym`) adapters.

Importing the mechanics loads neither PettingZoo nor the adapters; `import rlcr` registers the Gymnasium id.
"""
