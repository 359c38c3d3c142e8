"""The base layer: what every stage shares and what depends on nothing else of rlcr.

Errors, reading a user's files within limits, polytope geometry and the vehicle's body, the vehicle's
spec, grid cells and placements with their metric pose, the bicycle dynamics, OBCA rows, trajectories, and the
Plant protocol. One geometry serves everyone: the planner's and the MPC's OBCA, the audit, the MJCF, the
pictures all take the body from here, so a change of vehicle size is one edit.
"""
