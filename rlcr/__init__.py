"""rlcr: multi-vehicle conflict resolution in tight spaces.

The pipeline of Shen & Borrelli, one package per stage:
scenario -> grid world and policy -> strategy -> reference -> distributed MPC -> simulation, audit, rendering.
"""

__version__ = "0.1.0"
