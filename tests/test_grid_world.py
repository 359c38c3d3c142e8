"""Grid-world mechanics (facts.md section 2): actions, walls, collisions, bounce-back chains, rewards."""

import math

import numpy as np
import pytest

from rlcr.grid.episode import GridEpisode
from rlcr.grid.world import (
    GridTask,
    Rewards,
    apply_action,
    in_conflict,
    resolve,
    step_rewards,
)
from rlcr.scenario import Placement, paper_lot

P = Placement
WALLS = paper_lot().walls
OPEN = np.zeros((10, 10), dtype=bool)  # a free 10 x 10 grid: only its border is "wall" (off the grid)

FACTS_FREE_CELLS = (
    {(x, y) for x in range(1, 13) for y in (6, 7)}
    | {(6, y) for y in (8, 9, 10)} | {(9, y) for y in (8, 9, 10)}
    | {(6, y) for y in (3, 4, 5)} | {(8, y) for y in (3, 4, 5)}
)


def step(walls, placements, actions, moving=None):
    return resolve(walls, placements, actions, moving or [True] * len(placements))


def test_facts_examples_backward_turns_from_a_north_facing_car():
    car = P((6, 8), (6, 7))
    assert apply_action(car, 4) == P((6, 7), (5, 6))
    assert apply_action(car, 6) == P((6, 7), (7, 6))
    # both are legal moves in the paper's lot: the back swings into the aisle
    for action, expected in ((4, P((6, 7), (5, 6))), (6, P((6, 7), (7, 6)))):
        t = step(WALLS, [car], [action])
        assert t.placements == (expected,) and t.wall_hit == (False,) and t.collided == (False,)


def test_every_action_from_a_north_facing_car():
    car = P((6, 8), (6, 7))
    expected = {0: car, 1: P((7, 9), (6, 8)), 2: P((6, 9), (6, 8)), 3: P((5, 9), (6, 8)),
                4: P((6, 7), (5, 6)), 5: P((6, 7), (6, 6)), 6: P((6, 7), (7, 6))}
    assert {a: apply_action(car, a) for a in range(7)} == expected


def test_diagonal_car_turns_by_pi_over_4():
    car = P((5, 5), (4, 4))  # heading north-east
    assert apply_action(car, 2) == P((6, 6), (5, 5))
    assert apply_action(car, 1) == P((6, 5), (5, 5))  # forward-right: heading east
    assert apply_action(car, 3) == P((5, 6), (5, 5))  # forward-left: heading north
    assert apply_action(car, 5) == P((4, 4), (3, 3))


def test_world_walls_are_the_36_free_cells_of_facts():
    free = {(int(x), int(y)) for x, y in zip(*np.nonzero(~WALLS))}
    assert len(free) == 36 and free == FACTS_FREE_CELLS


def test_grid_walls_agree_with_the_metric_obstacles():
    lot = paper_lot()
    for x in range(14):
        for y in range(14):
            centre = lot.grid.cell_center((x, y))
            blocked = (not lot.geofence.contains(centre)
                       or any(o.polytope.contains(centre) for o in lot.obstacles))
            assert WALLS[x, y] == blocked, (x, y)


@pytest.mark.parametrize("car, action", [
    (P((6, 10), (6, 9)), 2),  # nose into the back wall of the top spot
    (P((1, 7), (2, 7)), 2),  # out of the west exit lane
    (P((6, 8), (6, 7)), 1),  # forward-right from the spot's mouth into the parked cars
    (P((4, 7), (3, 7)), 3),  # forward-left from the aisle into the top row
])
def test_wall_hits_are_undone_and_penalised(car, action):
    t = step(WALLS, [car], [action])
    assert t.placements == (car,) and t.wall_hit == (True,) and t.collided == (False,)
    goal = P((12, 6), (11, 6))
    r, _ = step_rewards(Rewards(), t, [action], [goal], [True])
    assert r[0] == pytest.approx(-1 - 1000 - _distance(car, goal))


def _distance(p, goal):
    return math.dist(((p.front[0] + p.back[0]) / 2, (p.front[1] + p.back[1]) / 2),
                     ((goal.front[0] + goal.back[0]) / 2, (goal.front[1] + goal.back[1]) / 2))


def test_moving_off_the_grid_is_a_wall_hit():
    for car in (P((9, 4), (8, 4)), P((0, 4), (1, 4)), P((4, 9), (4, 8)), P((4, 0), (4, 1))):
        t = step(OPEN, [car], [2])
        assert t.placements == (car,) and t.wall_hit == (True,)


def test_head_on_collision_bounces_both():
    a, b = P((4, 6), (3, 6)), P((6, 6), (7, 6))  # facing each other, one free cell between
    t = step(WALLS, [a, b], [2, 2])
    assert t.placements == (a, b) and t.collided == (True, True) and t.wall_hit == (False, False)


def test_diagonal_crossing_is_a_collision():
    a, b = P((5, 6), (4, 6)), P((6, 6), (7, 6))  # nose to nose
    # a turns north-east, b north-west: they would end crossed, (5,6)-(6,7) against (6,6)-(5,7)
    assert apply_action(a, 3) == P((6, 7), (5, 6)) and apply_action(b, 1) == P((5, 7), (6, 6))
    assert in_conflict(apply_action(a, 3), apply_action(b, 1))
    t = step(WALLS, [a, b], [3, 1])
    assert t.placements == (a, b) and t.collided == (True, True)


def test_diagonal_neighbours_that_do_not_cross_are_fine():
    diagonal = P((6, 7), (5, 6))
    assert not in_conflict(diagonal, P((7, 6), (8, 6)))  # one off-diagonal cell free
    assert not in_conflict(diagonal, P((4, 7), (3, 7)))
    assert in_conflict(diagonal, P((6, 6), (5, 7)))
    assert in_conflict(P((6, 6), (5, 7)), diagonal)


def test_following_into_a_vacated_cell_is_allowed():
    a, b = P((4, 6), (3, 6)), P((2, 6), (1, 6))  # b drives right behind a
    t = step(WALLS, [a, b], [2, 2])
    assert t.placements == (P((5, 6), (4, 6)), P((3, 6), (2, 6))) and t.collided == (False, False)


def test_chain_of_bounce_backs():
    # a and c collide head-on; b followed a into a's old back cell, so a's bounce makes b bounce;
    # d followed b the same way; e is far away and moves freely.
    d, b, a = P((1, 0), (0, 0)), P((3, 0), (2, 0)), P((5, 0), (4, 0))
    c = P((7, 0), (8, 0))
    e = P((5, 5), (5, 4))
    t = step(OPEN, [a, b, c, d, e], [2, 2, 2, 2, 2])
    assert t.placements[:4] == (a, b, c, d)
    assert t.collided == (True, True, True, True, False)
    assert t.placements[4] == P((5, 6), (5, 5))


def test_stopped_and_parked_cars_block_without_penalty():
    a, b = P((5, 6), (4, 6)), P((7, 6), (6, 6))  # a drives into b's back
    for moving in ([True, True], [True, False]):  # b stops, or b is parked (not moving at all)
        t = step(WALLS, [a, b], [2, 0], moving)
        assert t.placements == (a, b) and t.collided == (True, False)


def test_wall_hit_car_is_not_pushed_by_a_collision_either():
    wall_hitter = P((6, 10), (6, 9))  # in the top spot, nose against the wall
    follower = P((6, 8), (6, 7))  # drives up into the wall hitter's back
    t = step(WALLS, [wall_hitter, follower], [2, 2])
    assert t.placements == (wall_hitter, follower)
    assert t.wall_hit == (True, False) and t.collided == (False, True)


def test_resolution_does_not_depend_on_vehicle_order():
    cars = [P((5, 6), (4, 6)), P((6, 6), (7, 6)), P((6, 8), (6, 7)), P((9, 7), (10, 7))]
    actions = [3, 1, 5, 3]
    forward = step(WALLS, cars, actions)
    backward = step(WALLS, cars[::-1], actions[::-1])
    assert forward.placements == backward.placements[::-1]
    assert forward.collided == backward.collided[::-1]


def test_each_reward_term():
    goal = P((12, 6), (11, 6))
    rw = Rewards()
    assert (rw.step, rw.stop, rw.collision, rw.goal, rw.distance_weight) == (-1, -10, -1000, 10000, 1)
    car = P((5, 6), (4, 6))
    d0 = _distance(car, goal)

    def reward(placements, actions, moving=None):
        t = step(WALLS, placements, actions, moving)
        return step_rewards(rw, t, actions, [goal] * len(placements), moving or [True] * len(placements))

    r, reached = reward([car], [0])  # stop: step, stop, distance
    assert r[0] == pytest.approx(-1 - 10 - d0) and not reached[0]
    r, _ = reward([car], [2])  # a free move: step, distance after the move
    assert r[0] == pytest.approx(-1 - (d0 - 1))
    r, _ = reward([car, P((7, 6), (6, 6))], [2, 0])  # collision: step, collision, distance
    assert r[0] == pytest.approx(-1 - 1000 - d0)
    r, reached = reward([P((11, 6), (10, 6))], [2])  # reaching the goal: step, goal, zero distance
    assert r[0] == pytest.approx(-1 + 10000) and reached[0]
    r, reached = reward([P((11, 6), (10, 6))], [2], [False])  # parked vehicles earn nothing
    assert r[0] == 0 and not reached[0]


def test_goal_needs_front_and_back_on_the_goal_cells():
    goal = P((12, 6), (11, 6))
    reversed_on_goal = P((11, 6), (12, 6))
    t = step(WALLS, [reversed_on_goal], [0])
    _, reached = step_rewards(Rewards(), t, [0], [goal], [True])
    assert not reached[0]


def test_episode_parks_a_vehicle_that_reached_its_goal():
    task = GridTask(WALLS, ("a", "b"), (P((4, 6), (3, 6)), P((7, 6), (8, 6))),
                    (P((5, 6), (4, 6)), P((2, 7), (3, 7))))
    ep = GridEpisode(task)
    first = ep.step([2, 2])  # a reaches its goal; b moves to (6,6)/(7,6)
    assert first.reached.tolist() == [True, False] and ep.driving == [False, True]
    second = ep.step([2, 2])  # b noses into parked a's front cell: bounced
    assert second.acted.tolist() == [False, True] and second.collided.tolist() == [False, True]
    assert ep.placements == [P((5, 6), (4, 6)), P((6, 6), (7, 6))]
    assert second.rewards[0] == 0 and ep.returns[0] == pytest.approx(first.rewards[0])


def test_episode_cap():
    task = GridTask(WALLS, ("a",), (P((4, 6), (3, 6)),), (P((12, 6), (11, 6)),))
    ep = GridEpisode(task, max_steps=3)
    results = [ep.step([0]) for _ in range(3)]
    assert [r.truncated for r in results] == [False, False, True] and ep.done and not ep.success
    with pytest.raises(RuntimeError, match="over"):
        ep.step([0])
    with pytest.raises(ValueError, match="max_steps"):
        GridEpisode(task, max_steps=0)


def test_episode_refuses_starts_that_break_the_invariants():
    goal = (P((12, 6), (11, 6)), P((2, 7), (3, 7)))
    for starts, message in (((P((5, 6), (4, 6)), P((6, 6), (5, 6))), "in conflict"),
                            ((P((6, 7), (5, 6)), P((5, 7), (6, 6))), "in conflict"),
                            ((P((5, 6), (4, 6)), P((5, 9), (5, 8))), "on a wall")):
        with pytest.raises(ValueError, match=message):
            GridEpisode(GridTask(WALLS, ("a", "b"), starts, goal))
