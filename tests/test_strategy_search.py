"""The exact joint-space search: known optima on hand-made cases, an independent brute-force check through
`resolve`, replays without bounce, determinism, and clear errors."""

from __future__ import annotations

import functools
import heapq
import itertools

import pytest

from rlcr.grid.world import N_ACTIONS, GridTask, resolve
from rlcr.scenario import Placement, Scenario, load_scenario, paper_lot, random_scenario, task_from_placements
from rlcr.strategy.core import Strategy, StrategyError, VehicleStrategy
from rlcr.strategy.replay import body_conflicts, joint_actions, replay_strategy
from rlcr.strategy.search import PlacementGraph, SearchConfig, search_strategy

P = Placement


def hand_made(name: str, *start_goal: tuple[Placement, Placement]) -> Scenario:
    lot = paper_lot()
    return Scenario(name, lot, tuple(task_from_placements(f"v{k}", lot, s, g)
                                     for k, (s, g) in enumerate(start_goal)))


def straight() -> Scenario:
    """One car driving east along the lower aisle row: five forward steps."""
    return hand_made("straight", (P((3, 6), (2, 6)), P((8, 6), (7, 6))))


def swap_rows() -> Scenario:
    """Two cars side by side, both east-facing, each must end in the other's row: one of them has to
    wait."""
    return hand_made("swap-rows", (P((4, 6), (3, 6)), P((9, 7), (8, 7))),
                     (P((4, 7), (3, 7)), P((9, 6), (8, 6))))


def head_on() -> Scenario:
    """Two cars head-on in the same aisle row: one swings into the other row to pass."""
    return hand_made("head-on", (P((3, 6), (2, 6)), P((10, 6), (9, 6))),
                     (P((10, 6), (11, 6)), P((3, 6), (4, 6))))


def brute_force_optimum(scenario: Scenario) -> tuple[int, int]:
    """(makespan, total) by plain A* over full joint states, every joint action stepped through `resolve`."""
    task = GridTask.from_scenario(scenario)
    graph = PlacementGraph.from_walls(task.walls)
    dist = [graph.distances_to(graph.index[g]) for g in task.goals]

    def h(state):
        d = [dist[i][graph.index[p]] for i, p in enumerate(state)]
        return max(d), sum(d)

    start, goals = tuple(task.starts), tuple(task.goals)
    best = {start: (0, 0)}
    tie = itertools.count()
    queue = [(h(start), next(tie), (0, 0), start)]
    while queue:
        _, _, g, state = heapq.heappop(queue)
        if best[state] != g:
            continue
        if state == goals:
            return g
        moving = [p != q for p, q in zip(state, goals)]
        movers = [i for i, m in enumerate(moving) if m]
        for choice in itertools.product(range(N_ACTIONS), repeat=len(movers)):
            actions = [0] * len(state)
            for i, a in zip(movers, choice):
                actions[i] = a
            after = resolve(task.walls, state, actions, moving).placements
            cost = (g[0] + 1, g[1] + len(movers))
            if after not in best or best[after] > cost:
                best[after] = cost
                hh = h(after)
                heapq.heappush(queue, ((cost[0] + hh[0], cost[1] + hh[1]), next(tie), cost, after))
    raise AssertionError("brute force found no strategy")


def test_single_vehicle_drives_straight_to_its_goal():
    strategy = search_strategy(straight()).strategy
    assert strategy.lengths == {"v0": 5}
    assert [p.front for p in strategy.of("v0").placements] == [(x, 6) for x in range(3, 9)]
    assert strategy.source == "search"


def test_side_by_side_swap_makes_exactly_one_vehicle_wait():
    strategy = search_strategy(swap_rows()).strategy
    # Alone each needs 5 steps (sum 10); both waiting would total 12 at the same makespan 6.
    assert (strategy.makespan, strategy.total_steps) == (6, 11)
    waits = {v.vehicle_id: sum(a == b for a, b in zip(v.placements, v.placements[1:]))
             for v in strategy.vehicles}
    assert sorted(waits.values()) == [0, 1]


def test_head_on_cars_pass_without_losing_a_step():
    strategy = search_strategy(head_on()).strategy
    assert strategy.lengths == {"v0": 7, "v1": 7}


def test_vehicle_starting_on_its_goal_has_an_empty_strategy():
    scenario = hand_made("parked", (P((4, 6), (3, 6)), P((4, 6), (3, 6))),
                         (P((8, 6), (7, 6)), P((10, 6), (9, 6))))
    strategy = search_strategy(scenario).strategy
    assert strategy.lengths == {"v0": 0, "v1": 2}


def test_paper_4v_optimum():
    strategy = search_strategy(load_scenario("paper-4v")).strategy
    assert [strategy.of(v).n_steps for v in ("v0", "v1", "v2", "v3")] == [7, 4, 6, 6]
    assert (strategy.makespan, strategy.total_steps) == (7, 23)


@pytest.mark.parametrize("make", [swap_rows, head_on, lambda: load_scenario("paper-2v"),
                                  lambda: load_scenario("paper-3v"), lambda: random_scenario(2, 1),
                                  lambda: random_scenario(3, 1)],
                         ids=["swap-rows", "head-on", "paper-2v", "paper-3v", "random-2v-1", "random-3v-1"])
def test_search_matches_brute_force_through_resolve(make):
    scenario = make()
    strategy = search_strategy(scenario).strategy
    assert (strategy.makespan, strategy.total_steps) == brute_force_optimum(scenario)


@pytest.mark.parametrize("make", [straight, swap_rows, head_on] + [
    (lambda name=name: load_scenario(name)) for name in ("paper-2v", "paper-3v", "paper-4v")] + [
    (lambda n=n, seed=seed: random_scenario(n, seed)) for n, seed in ((2, 3), (3, 0), (4, 1))])
def test_found_strategy_replays_through_resolve_without_bounce(make):
    scenario = make()
    strategy = search_strategy(scenario).strategy
    strategy.check_against(scenario)
    replay_strategy(scenario, strategy)


def test_search_is_deterministic():
    scenario = load_scenario("paper-4v")
    assert search_strategy(scenario).strategy == search_strategy(scenario).strategy


def test_too_small_step_budget_is_a_clear_error_naming_vehicles_and_budget():
    with pytest.raises(StrategyError, match=r"no conflict-free strategy exists for vehicles "
                                            r"\['v0', 'v1', 'v2', 'v3'\].*within 6 steps"):
        search_strategy(load_scenario("paper-4v"), SearchConfig(max_steps=6))


def test_exhausted_node_budget_is_a_clear_error_naming_vehicles_and_budget():
    with pytest.raises(StrategyError, match=r"vehicles \['v1', 'v2'\].*node budget of 3 expansions"):
        search_strategy(load_scenario("paper-2v"), SearchConfig(max_expansions=3))


def test_weighted_search_stands_in_when_the_node_budget_runs_out():
    """random-4v-seed16 takes the exact search 15 806 expansions; with a quarter of them the weighted
    fallback finds a strategy, labelled as such, whose makespan keeps its bound."""
    scenario = random_scenario(4, 16)
    exact = search_strategy(scenario, SearchConfig(fallback_weight=None))
    assert exact.weight == 1.0 and exact.label == "exact joint search"
    budget = exact.expanded // 4
    over_budget = f"node budget of {budget} expansions used up \\(max_steps 60\\)$"
    with pytest.raises(StrategyError, match=over_budget):
        search_strategy(scenario, SearchConfig(max_expansions=budget, fallback_weight=None))
    weighted = search_strategy(scenario, SearchConfig(max_expansions=budget, fallback_weight=2.0))
    assert weighted.weight == 2.0
    assert weighted.label.startswith("weighted joint search (w 2, makespan at most")
    assert budget < weighted.expanded <= 2 * budget
    assert weighted.generated >= weighted.expanded  # both searches' nodes: each expanded one was pushed first
    assert exact.strategy.makespan <= weighted.strategy.makespan <= 2 * exact.strategy.makespan
    weighted.strategy.check_against(scenario)
    replay_strategy(scenario, weighted.strategy)


def test_the_exact_search_within_its_budget_never_calls_on_the_fallback():
    scenario = load_scenario("paper-4v")
    assert search_strategy(scenario) == search_strategy(scenario, SearchConfig(fallback_weight=None))


@pytest.mark.parametrize("weight", [1.0, 0.5, float("inf"), True, "2"])
def test_search_config_rejects_a_fallback_weight_that_is_no_bound(weight):
    with pytest.raises(ValueError, match="fallback_weight must be None or a finite number > 1"):
        SearchConfig(fallback_weight=weight)


def test_vehicle_that_cannot_reach_its_goal_even_alone_is_named():
    # A car standing north-south in the 2-cell-wide aisle cannot turn: it is cut off from the rest.
    scenario = hand_made("stuck", (P((2, 7), (2, 6)), P((8, 6), (7, 6))),
                         (P((10, 6), (9, 6)), P((12, 6), (11, 6))))
    with pytest.raises(StrategyError, match=r"vehicles \['v0'\] cannot reach their goals"):
        search_strategy(scenario)


def test_conflicting_goals_are_rejected():
    scenario = hand_made("same-goal", (P((4, 6), (3, 6)), P((9, 6), (8, 6))),
                         (P((4, 7), (3, 7)), P((10, 6), (9, 6))))
    with pytest.raises(StrategyError, match="'v0' and 'v1' have conflicting goals"):
        search_strategy(scenario)


def test_placement_off_the_free_cells_is_rejected():
    scenario = hand_made("in-wall", (P((4, 5), (4, 6)), P((9, 6), (8, 6))))
    with pytest.raises(StrategyError, match="vehicle 'v0' grid_start .* not two adjacent free cells"):
        search_strategy(scenario)


# ---------------------------------------------------------------- replay checks


def _strategy(scenario: Scenario, *cells: list[Placement]) -> Strategy:
    return Strategy(scenario.name, "test", tuple(VehicleStrategy(vid, tuple(c)) for vid, c in
                                                 zip(scenario.vehicle_ids, cells)))


def test_joint_actions_of_the_straight_drive_are_all_forward():
    scenario = straight()
    assert joint_actions(scenario, search_strategy(scenario).strategy) == ((2,),) * 5


def test_replay_rejects_a_move_that_the_grid_world_bounces():
    # Both cars drive into the cell (6, 6) at the same step.
    scenario = hand_made("bounce", (P((5, 6), (4, 6)), P((6, 6), (5, 6))),
                         (P((7, 6), (8, 6)), P((6, 6), (7, 6))))
    bad = _strategy(scenario, [P((5, 6), (4, 6)), P((6, 6), (5, 6))], [P((7, 6), (8, 6)), P((6, 6), (7, 6))])
    with pytest.raises(StrategyError, match="step 0: action 2 is bounced back by a conflict"):
        replay_strategy(scenario, bad)


def test_replay_rejects_a_jump_that_is_no_grid_action():
    scenario = straight()
    bad = _strategy(scenario, [P((3, 6), (2, 6)), P((8, 6), (7, 6))])
    with pytest.raises(StrategyError, match="vehicle 'v0' step 0: .* is not one grid action"):
        replay_strategy(scenario, bad)


def test_replay_rejects_a_strategy_that_passes_over_its_goal():
    scenario = hand_made("over", (P((3, 6), (2, 6)), P((4, 6), (3, 6))))
    bad = _strategy(scenario, [P((3, 6), (2, 6)), P((4, 6), (3, 6)), P((5, 6), (4, 6)), P((4, 6), (3, 6))])
    with pytest.raises(StrategyError, match="on its goal at step 1, before its strategy ends"):
        replay_strategy(scenario, bad)


# ---------------------------------------------------------------- bodies, not cells

BODY_GAP = 0.3


def test_grid_optimum_of_paper_4v_lets_bodies_overlap_and_the_body_gap_search_does_not():
    scenario = load_scenario("paper-4v")
    grid_strategy = search_strategy(scenario).strategy
    overlaps = [c for c in body_conflicts(scenario, grid_strategy, BODY_GAP) if c.distance < 0]
    assert overlaps, "the grid rule alone admits overlapping bodies here; this test must see one"
    body_strategy = search_strategy(scenario, SearchConfig(body_gap=BODY_GAP)).strategy
    body_strategy.check_against(scenario)
    replay_strategy(scenario, body_strategy)  # still a valid grid-world strategy
    assert body_conflicts(scenario, body_strategy, BODY_GAP) == ()
    assert body_strategy.makespan >= grid_strategy.makespan


def brute_force_body_optimum(scenario: Scenario, gap: float) -> tuple[int, int]:
    """(makespan, total) by uniform-cost search over full joint states: every joint action applied at once,
    kept only if no wall is hit and no two vehicles' nominal bodies come closer than `gap` after the step or
    across it (or share a cell)."""
    from rlcr.core.cells import PlacementAnchor, placement_pose
    from rlcr.core.geometry import body_corners, polygon_distance
    from rlcr.grid.world import apply_action, in_conflict

    task = GridTask.from_scenario(scenario)
    free = set(scenario.lot.free_cells)
    spec, grid = scenario.vehicle, scenario.lot.grid

    @functools.cache
    def corners(p):
        return body_corners(placement_pose(p, grid, PlacementAnchor.CENTRED, spec.wheelbase)[None], spec)[0]

    @functools.cache
    def clash(p, q):
        return in_conflict(p, q) or polygon_distance(corners(p), corners(q)) < gap

    start, goals = tuple(task.starts), tuple(task.goals)
    best = {start: (0, 0)}
    tie = itertools.count()
    queue = [((0, 0), next(tie), start)]
    while queue:
        g, _, state = heapq.heappop(queue)
        if best[state] != g:
            continue
        if state == goals:
            return g
        movers = [i for i, (p, q) in enumerate(zip(state, goals)) if p != q]
        for choice in itertools.product(range(N_ACTIONS), repeat=len(movers)):
            after = list(state)
            for i, a in zip(movers, choice):
                after[i] = apply_action(state[i], a)
            if not all(p.front in free and p.back in free for p in after):
                continue
            n = len(after)
            if any(clash(after[i], after[j]) for i in range(n) for j in range(i + 1, n)):
                continue
            if any(clash(after[i], state[j]) for i in range(n) for j in range(n) if i != j):
                continue
            after = tuple(after)
            cost = (g[0] + 1, g[1] + len(movers))
            if after not in best or best[after] > cost:
                best[after] = cost
                heapq.heappush(queue, (cost, next(tie), after))
    raise AssertionError("brute force found no strategy")


@pytest.mark.slow
@pytest.mark.parametrize("make", [swap_rows, head_on, lambda: load_scenario("paper-2v"),
                                  lambda: random_scenario(2, 4)],
                         ids=["swap-rows", "head-on", "paper-2v", "random-2v-4"])
def test_body_gap_search_matches_brute_force_under_the_same_rule(make):
    scenario = make()
    strategy = search_strategy(scenario, SearchConfig(body_gap=BODY_GAP)).strategy
    assert body_conflicts(scenario, strategy, BODY_GAP) == ()
    assert (strategy.makespan, strategy.total_steps) == brute_force_body_optimum(scenario, BODY_GAP)


def test_starts_whose_bodies_are_too_close_are_named():
    # Side by side in the two aisle rows the bodies are 0.7 m apart: fine at 0.3 m, not at 1 m.
    with pytest.raises(StrategyError, match=r"'v0' and 'v1' start in conflict "
                                            r"\(cells shared or bodies closer than 1.0 m\)"):
        search_strategy(swap_rows(), SearchConfig(body_gap=1.0))


def test_search_config_rejects_a_negative_body_gap():
    with pytest.raises(ValueError, match="body_gap"):
        SearchConfig(body_gap=-0.1)
