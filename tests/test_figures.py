"""Run files of the figures (references.npz, solves.csv) and the paper's figures from a run folder.

The run folder comes from a short real pipeline on paper-2v: the exact search's strategy, references on a
coarse collocation, and two seconds of the distributed MPC on the kinematic plant.
"""

from dataclasses import replace

import matplotlib.image as mpimg
import numpy as np
import pytest
import tomli_w

from rlcr.control.closed_loop import ClosedLoopConfig, run_closed_loop
from rlcr.control.mpc_problem import MpcConfig
from rlcr.core.trajectory import Trajectories
from rlcr.core.userfiles import RunFileError
from rlcr.planning.reference import ReferenceConfig, solve_references
from rlcr.run.figures import (
    FIGURE_FILES,
    FIGURES_DIR,
    PAPER_COLOURS,
    plot_references,
    plot_snapshots,
    snapshot_times,
    tracking_errors,
    write_run_figures,
)
from rlcr.run.files import (
    REFERENCES_FILE,
    SOLVES_FILE,
    SolveEntry,
    load_references,
    load_solves,
    save_references,
    save_run_scenario,
    save_solve_records,
    save_solves,
    save_trajectories,
    solve_entries,
)
from rlcr.scenario import load_scenario
from rlcr.sim.kinematic import KinematicPlant
from rlcr.strategy.search import search_strategy

pytestmark = pytest.mark.slow  # seconds to minutes: closed loops, solves, training or subprocesses

REFERENCE_CONFIG = ReferenceConfig(elements_per_step=1, degree=3)  # coarse: about 0.2 s per vehicle
MPC = MpcConfig(horizon=10)
LOOP = ClosedLoopConfig(max_time=2.0)


@pytest.fixture(scope="module")
def pipeline():
    scenario = load_scenario("paper-2v")
    strategy = search_strategy(scenario).strategy
    references = {v: s.reference for v, s in solve_references(scenario, strategy, REFERENCE_CONFIG).items()}
    closed = run_closed_loop(scenario, references, MPC, LOOP, plant=KinematicPlant(scenario))
    trajectories = Trajectories(t=closed.sub_times, states=closed.sub_states, inputs=closed.sub_inputs,
                                vehicles=closed.vehicle_ids, control_period=MPC.tau)
    return scenario, strategy, references, closed, trajectories


@pytest.fixture(scope="module")
def run_dir(pipeline, tmp_path_factory):
    scenario, strategy, references, closed, trajectories = pipeline
    out = tmp_path_factory.mktemp("run")
    save_run_scenario(scenario, out)
    strategy.save(out / "strategy.json")
    save_references(references, out)
    save_trajectories(trajectories, out)
    save_solve_records(closed.records, out, MPC.tau)
    (out / "config.toml").write_text(tomli_w.dumps({"reference": {"shrink": REFERENCE_CONFIG.shrink}}))
    return out


# ---------------------------------------------------------------- references.npz


def test_references_round_trip_exactly(pipeline, tmp_path):
    references = pipeline[2]
    path = save_references(references, tmp_path)
    assert path == tmp_path / REFERENCES_FILE
    loaded = load_references(path)
    assert list(loaded) == list(references)
    times = np.random.default_rng(0).uniform(-1.0, 20.0, 200)
    for vid, ref in references.items():
        back = loaded[vid]
        assert back.vehicle_id == vid
        for a, b in ((ref.states, back.states), (ref.inputs, back.inputs)):
            for part in ("breaks", "nodes", "values"):
                assert np.array_equal(getattr(a, part), getattr(b, part))
        assert np.array_equal(ref.step_times, back.step_times)
        assert np.array_equal(ref.sample(times), back.sample(times))
        assert np.array_equal(ref.sample_inputs(times), back.sample_inputs(times))


def test_references_file_holds_a_dense_sampling(pipeline, tmp_path):
    references = pipeline[2]
    with np.load(save_references(references, tmp_path, dense_dt=0.1)) as data:
        t, dense, ids = data["t_dense"], data["states_dense"], list(data["vehicles"])
    assert ids == list(references)
    assert t[0] == 0.0 and t[-1] == pytest.approx(max(r.duration for r in references.values()))
    assert np.diff(t).max() <= 0.1 + 1e-12
    assert dense.shape == (len(ids), len(t), 5)
    for k, vid in enumerate(ids):
        np.testing.assert_array_equal(dense[k], references[vid].sample(t))


def test_reference_files_are_checked(pipeline, tmp_path):
    references = pipeline[2]
    with pytest.raises(RunFileError, match="no such file"):
        load_references(tmp_path / "none.npz")
    with pytest.raises(RunFileError, match="is vehicle 'v1'"):
        save_references({"v2": references["v1"]}, tmp_path / "swapped.npz")
    with pytest.raises(RunFileError, match="no references"):
        save_references({}, tmp_path / "empty.npz")
    path = save_references(references, tmp_path)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if k != "ref1_input_nodes"}
        broken = {**arrays, "ref1_input_nodes": data["ref1_input_nodes"],
                  "ref0_state_values": data["ref0_state_values"][:-1]}
    np.savez(tmp_path / "missing.npz", **arrays)
    with pytest.raises(RunFileError, match=r"vehicle 'v2' lacks arrays \['ref1_input_nodes'\]"):
        load_references(tmp_path / "missing.npz")
    np.savez(tmp_path / "broken.npz", **broken)
    with pytest.raises(RunFileError, match="vehicle 'v1': values must have shape"):
        load_references(tmp_path / "broken.npz")


# ---------------------------------------------------------------- solves.csv


def test_solve_records_round_trip_exactly(pipeline, tmp_path):
    closed = pipeline[3]
    path = save_solve_records(closed.records, tmp_path, MPC.tau)
    assert path == tmp_path / SOLVES_FILE
    loaded = load_solves(path)
    assert loaded == solve_entries(closed.records, MPC.tau)
    assert len(loaded) == len(closed.records) == len(closed.vehicle_ids) * (closed.times.size - 1)
    for entry, record in zip(loaded, closed.records):
        assert ((entry.vehicle, entry.step, entry.wall_time_s, entry.status)
                == (record.vehicle_id, record.step, record.wall_time, record.status))
        assert entry.time_s == record.step * MPC.tau


def test_solve_entries_keep_awkward_values(tmp_path):
    entries = (SolveEntry("v, 1", 0, 0.0, 1e-17, 0, 'status "quoted", with comma', True),
               SolveEntry("v2", 7, 0.1 + 0.2, 2.0 / 3.0, 150, "Maximum_Iterations_Exceeded", False),
               SolveEntry("v3", 8, 0.8, 0.01, 9, "Solve_Succeeded", False, "dmpc", 0.02, False, "",
                          "stuck 0.80 m behind, in a jam: yields to v0, backs off 2.0 s of its reference"))
    assert load_solves(save_solves(entries, tmp_path / "s.csv")) == entries


def test_solve_files_written_before_the_stuck_notes_still_load(tmp_path):
    header = ("vehicle,step,time_s,wall_time_s,iterations,status,fallback,controller,step_time_s,"
              "deadline_miss,fault")
    (tmp_path / "s.csv").write_text(f"{header}\nv1,4,0.4,0.01,3,Solve_Succeeded,0,dmpc,0.012,0,\n")
    (entry,) = load_solves(tmp_path / "s.csv")
    assert (entry.step, entry.controller, entry.step_time_s, entry.note) == (4, "dmpc", 0.012, "")


@pytest.mark.parametrize("text, message", [
    ("", "the header must be"),
    ("vehicle,step,time_s,wall_time_s,iterations,status,fallback\nv1,0,0.0,0.01,3,ok,yes\n",
     r"s.csv:2: fallback must be 0 or 1"),
    ("vehicle,step,time_s,wall_time_s,iterations,status,fallback\nv1,0,0.0,0.01,3,ok\n",
     r"s.csv:2: 6 fields"),
    ("vehicle,step,time_s,wall_time_s,iterations,status,fallback\nv1,zero,0.0,0.01,3,ok,0\n",
     "s.csv:2: invalid literal"),
])
def test_malformed_solve_files_name_the_line(tmp_path, text, message):
    (tmp_path / "s.csv").write_text(text)
    with pytest.raises(RunFileError, match=message):
        load_solves(tmp_path / "s.csv")


# ---------------------------------------------------------------- figures


def _near(picture: np.ndarray, colour: tuple[float, float, float], tol: float = 0.06) -> int:
    return int(np.all(np.abs(picture[..., :3] - np.asarray(colour)) < tol, axis=-1).sum())


def test_run_folder_figures_are_written_and_show_the_vehicles(run_dir):
    paths = write_run_figures(run_dir)
    assert set(paths) == set(FIGURE_FILES)
    for name, path in paths.items():
        assert path == run_dir / FIGURES_DIR / FIGURE_FILES[name] and path.exists()
        picture = mpimg.imread(path)
        height, width = picture.shape[:2]
        assert width >= 500 and height >= 400, (name, picture.shape)
        rgb = picture[..., :3].reshape(-1, 3)
        codes = np.round(rgb * 255).astype(np.int64) @ np.array([1 << 16, 1 << 8, 1])
        counts = np.bincount(codes)
        assert counts.max() < 0.9 * len(rgb), f"{name} is nearly one colour"
        assert rgb.std(axis=0).max() > 0.1, f"{name} has no contrast"
        if name != "fig5":  # the metric figures draw each vehicle in the paper's colours
            for colour in PAPER_COLOURS[:2]:
                assert _near(picture, colour) > 50, (name, colour)


def test_shrink_comes_from_the_config_or_the_caller(run_dir, tmp_path):
    (tmp_path / "scenario.toml").write_bytes((run_dir / "scenario.toml").read_bytes())
    for name in ("strategy.json", REFERENCES_FILE, "trajectories.npz", SOLVES_FILE):
        (tmp_path / name).write_bytes((run_dir / name).read_bytes())
    with pytest.raises(RunFileError, match="config.toml: no such file"):
        write_run_figures(tmp_path)
    (tmp_path / "config.toml").write_text("[reference]\nsteps = 3\n")
    with pytest.raises(RunFileError, match=r"cannot read \[reference\] shrink"):
        write_run_figures(tmp_path)
    assert write_run_figures(tmp_path, shrink=0.5)["fig6"].exists()


def test_missing_run_files_are_named(run_dir, tmp_path):
    (tmp_path / "scenario.toml").write_bytes((run_dir / "scenario.toml").read_bytes())
    with pytest.raises(RunFileError, match="strategy.json: no such file"):
        write_run_figures(tmp_path, shrink=0.25)
    (tmp_path / "strategy.json").write_bytes((run_dir / "strategy.json").read_bytes())
    with pytest.raises(RunFileError, match="references.npz: no such file"):
        write_run_figures(tmp_path, shrink=0.25)


def test_plots_take_in_memory_objects_and_check_them(pipeline, tmp_path):
    scenario, strategy, references, _, trajectories = pipeline
    assert plot_snapshots(scenario, trajectories, tmp_path / "s.png", times=[0.0, 1.0]).exists()
    with pytest.raises(ValueError, match=r"must lie in the run's \[0, 2\] s"):
        plot_snapshots(scenario, trajectories, tmp_path / "s.png", times=[0.0, 5.0])
    with pytest.raises(ValueError, match=r"the references are for vehicles \['v1'\]"):
        plot_references(scenario, strategy, {"v1": references["v1"]}, tmp_path / "r.png", 0.25)
    other = replace(trajectories, vehicles=("v1", "v9"))
    with pytest.raises(ValueError, match=r"the trajectories are for vehicles \['v1', 'v9'\]"):
        plot_snapshots(scenario, other, tmp_path / "s.png")


def test_snapshot_times_span_the_run_on_the_control_grid(pipeline):
    trajectories = pipeline[4]
    times = snapshot_times(trajectories, 4)
    assert times[0] == trajectories.t[0] and times[-1] == pytest.approx(trajectories.t[-1])
    np.testing.assert_allclose(times / trajectories.control_period,
                               np.round(times / trajectories.control_period), atol=1e-9)


def test_tracking_error_is_zero_on_the_reference_and_measures_an_offset(pipeline):
    references = pipeline[2]
    t = np.linspace(0.0, 6.0, 61)
    ids = tuple(references)
    states = np.stack([references[v].sample(t) for v in ids])
    exact = Trajectories(t=t, states=states, inputs=np.zeros((len(ids), t.size, 2)), vehicles=ids,
                         control_period=0.1)
    assert all(e.max() == 0.0 for e in tracking_errors(references, exact).values())
    shifted = replace(exact, states=states + np.array([0.3, 0.4, 0.0, 0.0, 0.0]))
    for e in tracking_errors(references, shifted).values():
        np.testing.assert_allclose(e, 0.5)
