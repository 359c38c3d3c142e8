"""The shipped paper-scenario model resolves paper-4v, paper-3v and paper-2v when rolled out greedily; the
policy evaluation reports both roll-outs of the generalist."""

import pytest
from conftest import load_eval_script

from rlcr.rl.policy import PAPER_MODEL, load_policy
from rlcr.scenario import load_scenario
from rlcr.strategy.replay import replay_strategy
from rlcr.strategy.rollout import rollout_for_vehicle, rollout_strategy

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses


@pytest.fixture(scope="module")
def paper_policy():
    return load_policy(PAPER_MODEL)


@pytest.mark.parametrize("name", ["paper-4v", "paper-3v", "paper-2v"])
def test_shipped_paper_model_resolves_the_paper_scenarios(paper_policy, name):
    scenario = load_scenario(name)
    strategy = rollout_strategy(scenario, paper_policy)  # raises StrategyError naming stuck vehicles
    strategy.check_against(scenario)  # every vehicle from its start to its goal
    replay_strategy(scenario, strategy)  # no wall hit, no bounce: conflict-free
    assert all(n >= 1 for n in strategy.lengths.values())


def test_each_vehicle_of_paper_4v_gets_the_shared_roll_out(paper_policy):
    scenario = load_scenario("paper-4v")
    shared = rollout_strategy(scenario, paper_policy)
    for vid in scenario.vehicle_ids:
        assert rollout_for_vehicle(scenario, paper_policy, vid) == shared.of(vid)


def test_eval_policy_reports_the_greedy_and_the_shielded_roll_out(capsys):
    import json

    module = load_eval_script("eval_policy")
    assert module.main(["--validation", "--n", "6", "--no-search"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(lines[-1])
    assert any("greedy roll-out: " in line for line in lines)
    assert any("shielded roll-out: " in line for line in lines)
    assert figures["n_scenarios"] == 6 and figures["seed_range"] == [30_000_000, 30_000_005]
    # on these six the greedy roll-out resolves one, the shield all
    assert figures["success_rate"] == pytest.approx(1 / 6) and figures["shielded"]["success_rate"] == 1.0
    assert module.main(["--first-seed", "40000000", "--n", "1", "--no-search"]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["seed_range"] == [40_000_000, 40_000_000]
    with pytest.raises(SystemExit):  # a range reaching the training seeds
        module.main(["--first-seed", "5", "--n", "1"])
