"""Small hand-made scenarios shared by the grid tests."""

from rlcr.scenario import Placement, Scenario, paper_lot, task_from_placements


def two_car_scenario() -> Scenario:
    """a reaches its goal in one step forward; b comes from the east along the aisle and runs into parked
    a."""
    lot = paper_lot()
    a = task_from_placements("a", lot, Placement((4, 6), (3, 6)), Placement((5, 6), (4, 6)))
    b = task_from_placements("b", lot, Placement((7, 6), (8, 6)), Placement((2, 7), (3, 7)))
    return Scenario("two-cars", lot, (a, b))
