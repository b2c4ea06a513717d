"""The whole Diagram on the simulated Model O: scenarios, build-time errors, end to end."""

import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from ijpf_drake.core.prior import InverseJacobianPrior, PriorMetadata
from ijpf_drake.core.records import dumps_strict
from ijpf_drake.diagram import BuildHandDiagram
from ijpf_drake.run import run
from ijpf_drake.scenario import (
    ApplyScenarioOverrides,
    LoadScenario,
    ResolvedControllerConfig,
    scenario_names,
)
from ijpf_drake.station import SIMULATION_ONLY_PORTS, STATION_PORTS, StationPortSizes

SIMULATION = "diagrams/simulation.yaml"


@pytest.mark.parametrize("name", scenario_names(SIMULATION))
def test_every_simulation_scenario_builds_and_simulates_briefly(name):
    scenario = LoadScenario(filename=SIMULATION, scenario_name=name)
    handles = BuildHandDiagram(scenario, initial_goals=np.zeros(3))
    simulator = Simulator(handles.diagram)
    simulator.AdvanceTo(0.05)
    pose = handles.pom.GetOutputPort("pom.pose").Eval(
        handles.pom.GetMyContextFromRoot(simulator.get_context()))
    assert np.all(np.isfinite(pose))


def test_station_exports_the_station_ports():
    scenario = LoadScenario(filename=SIMULATION, scenario_name="write_I_cylinder_truth")
    handles = BuildHandDiagram(scenario, initial_goals=np.zeros(3))
    sizes = StationPortSizes(handles.station)
    assert sizes["inputs"] == STATION_PORTS["inputs"]
    assert sizes["outputs"] == {**STATION_PORTS["outputs"], **SIMULATION_ONLY_PORTS}


@pytest.mark.parametrize("override, error, message", [
    ("{station: !SimulationStation {object_name: teapot}}", ValueError, "teapot"),
    ("{prior_file: /nonexistent/prior.npz}", FileNotFoundError, "nonexistent"),
    ("{path: {name: spiral}}", ValueError, "spiral"),
    ("{task_space: orientation}", ValueError, "orientation"),
    ("{filter: {variant: classic, resampling: lottery}}", ValueError, "lottery"),
    ("{filter: {chi_noise: -1.0e-5}}", ValueError, "chi_noise"),
    ("{controller: {refine: newton}}", ValueError, "newton"),
    ("{controller: {refine: rls, refine_options: {forgetting: 2.0}}}", ValueError,
     "forgetting"),
    ("{controller: {min_tension: -1.0e-3}}", ValueError, "min_tension"),
    ("{controller: {damping: -1.0e-3}}", ValueError, "damping"),
    ("{controller: {relaxed_tolerance: 1.0e-4}}", ValueError, "relaxed_tolerance"),
])
def test_bad_scenarios_fail_at_build_time(override, error, message):
    # LoadScenario refuses most of these already (ValidateScenario,
    # tests/test_scenario_validation.py); the Diagram checks what it is given too.
    scenario = ApplyScenarioOverrides(
        LoadScenario(filename=SIMULATION, scenario_name="write_I_cylinder_truth"), override)
    with pytest.raises(error, match=message):
        BuildHandDiagram(scenario, initial_goals=np.zeros(3))


def test_a_prior_of_the_wrong_shape_fails_at_build_time(tmp_path):
    metadata = PriorMetadata(hand="yale_model_o", task_space="pose", units="rad/m, rad/rad",
                             n_samples=0, perturbation_rad=0.0, method="test")
    path = tmp_path / "pose_prior.npz"
    InverseJacobianPrior(mean=np.ones((3, 6)), std=np.ones((3, 6)), metadata=metadata).save(path)
    scenario = LoadScenario(filename=SIMULATION, scenario_name="write_I_cylinder_truth",
                            scenario_text=f"{{prior_file: {path}}}")
    with pytest.raises(ValueError, match=r"\(3, 6\)"):
        BuildHandDiagram(scenario, initial_goals=np.zeros(3))


def test_unknown_scenario_name_and_yaml_errors_are_clear(tmp_path):
    with pytest.raises(ValueError, match="write_I_cylinder_truth"):
        LoadScenario(filename=SIMULATION, scenario_name="no_such_scenario")
    with pytest.raises(ValueError, match="schema"):
        LoadScenario(filename=SIMULATION, scenario_name="write_I_cylinder_truth",
                     scenario_text="{filter: {particles: 3}}")
    with pytest.raises(FileNotFoundError):
        LoadScenario(filename=tmp_path / "missing.yaml")


def test_the_station_union_picks_the_station():
    from ijpf_drake.scenario import HardwareStation, SimulationStation, station_name

    simulated = LoadScenario(filename=SIMULATION, scenario_name="write_I_cylinder_truth")
    assert isinstance(simulated.station, SimulationStation)
    assert simulated.station.object_name == "yellow_cylinder"
    assert station_name(simulated) == "simulation"
    # An untagged mapping merges into the simulation station; a tagged one switches.
    oval = LoadScenario(filename=SIMULATION, scenario_name="write_I_cylinder_truth",
                        scenario_text="{station: {object_name: blue_oval}}")
    assert oval.station.object_name == "blue_oval"
    assert oval.station.time_step == simulated.station.time_step
    hardware = LoadScenario(filename="diagrams/hardware.yaml")
    assert isinstance(hardware.station, HardwareStation)
    assert hardware.station.dynamixel.ids == [1, 2, 3, 4]
    assert station_name(hardware) == "hardware"
    moved = LoadScenario(filename="diagrams/hardware.yaml",
                         scenario_text="{station: !HardwareStation {dynamixel: {port: /dev/x}}}")
    assert moved.station.dynamixel.port == "/dev/x"
    assert moved.station.dynamixel.ids == hardware.station.dynamixel.ids


@pytest.mark.parametrize("override, message", [
    ("{simulation: {object_name: blue_oval}}", "'simulation' section is no longer read"),
    ("{hardware: {dynamixel: {port: /dev/x}}}", "'hardware' section is no longer read"),
    ("{station: hardware}", "station must be !SimulationStation"),
    ("{station: !WiredStation {}}", "WiredStation"),
])
def test_the_old_station_keys_are_refused(override, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        LoadScenario(filename=SIMULATION, scenario_name="write_I_cylinder_truth",
                     scenario_text=override)
    old = tmp_path / "old.yaml"
    old.write_text("old:\n  station: hardware\n  hardware: {}\n")
    with pytest.raises(ValueError, match="'hardware' section is no longer read"):
        LoadScenario(filename=old)


# The main job runs in the default suite (about 100 s); the blue oval's whole
# letter I through the rendered camera and AprilTag detection with
# `pytest -m slow tests/test_diagram.py`, and a short run of it below.
@pytest.mark.parametrize("name", [
    "write_I_cylinder_truth",
    pytest.param("write_I_oval_camera", marks=pytest.mark.slow)])
def test_end_to_end_identifies_and_writes(name, tmp_path):
    scenario = LoadScenario(filename=SIMULATION, scenario_name=name)
    result = run(scenario=scenario, out_dir=tmp_path, progress=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary == json.loads(dumps_strict(result.summary))
    assert summary["station"] == "simulation"
    assert summary["scenario_object"] == scenario.station.object_name
    assert summary["converged"]
    assert 3 <= summary["iterations"] <= 20
    assert summary["waypoints_reached"] == summary["waypoints_total"] > 5
    assert summary["completed"] and summary["fault"] is None and summary["stop_reason"] is None
    assert 0 <= summary["waypoints_relaxed"] <= summary["waypoints_reached"]
    # A servo lags its goal under its tendon's pull and never leads it; a
    # smallest lag near 0 means that tendon went slack on the way.
    assert len(summary["following_error_min_rad"]) == 3
    assert all(-1e-3 < lag < 0.2 for lag in summary["following_error_min_rad"])
    # Every waypoint is reached within the controller's 0.3 mm tolerance; the
    # paper's 1 mm tolerance gave it 0.453 +/- 0.242 mm.
    assert 0 < summary["waypoint_error_mm_mean"] < 0.3
    assert all(0 < value < 1.0 for value in summary["step_error_mm_mean"])
    # The scenarios' controller refines the estimate from its own steps, with the
    # identifying filter (the default with the tempered filter).
    assert ResolvedControllerConfig(scenario).refine == "particle_filter"
    # Each step is folded in at the next tick, the last one's too (when the
    # last waypoint is reached), unless its POM did not move.
    assert 0 < summary["refinements"] + summary["refinements_rejected"] <= summary["control_steps"]
    assert np.shape(summary["inverse_jacobian_final"]) == np.shape(summary["inverse_jacobian"])
    for name in ("log.npz", "steps.csv", "waypoints.csv", "filter.csv", "estimate.json",
                 "path.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_camera_pom_follows_the_tag_in_a_short_run(tmp_path):
    """The camera path on every commit: 1.5 s of the camera scenario after its grasp
    (the palm camera rendered, the AprilTag detected, a filter update from it), with
    500 particles and 10 frames a pose (the default 30 take a second each). The
    detected POM must match the simulation's true tag pose."""
    scenario = LoadScenario(filename=SIMULATION, scenario_name="write_I_oval_camera",
                            scenario_text="{duration: 1.5, filter: {n_particles: 500}, "
                                          "exploration: {average_samples: 10}}")
    result = run(scenario=scenario, out_dir=tmp_path, progress=False)
    assert result.summary["sim_seconds"] == pytest.approx(1.5, abs=0.05)
    log = np.load(tmp_path / "log.npz")
    valid = log["pom_valid"].ravel() > 0.5
    # The estimator's first sample comes at its first period; after that every
    # frame of the settled grasp shows the tag.
    assert valid[log["pom_valid_time"] > log["pom_valid_time"][0] + 0.1].all()
    # The filter made an update from the camera's poses.
    assert result.summary["iterations"] >= 1
    context = result.simulator.get_context()
    station, pom = result.handles.station, result.handles.pom
    truth = station.GetOutputPort("sim.pom_true_pose").Eval(
        station.GetMyContextFromRoot(context))
    estimate = pom.GetOutputPort("pom.pose").Eval(pom.GetMyContextFromRoot(context))
    assert pom.GetOutputPort("pom.valid").Eval(pom.GetMyContextFromRoot(context))[0] == 1.0
    # The grasp targets' tag error is 0.5 mm; the hand moves by far less than
    # that within the 1/30 s since the last frame.
    assert np.linalg.norm(estimate[:3] - truth[:3]) < 5e-4
    # The same rotation (q and -q are one): 0.02 rad is an order of magnitude
    # above the detector's rotation noise assumed for the camera POM (1e-3 rad).
    angle = 2.0 * np.arccos(min(1.0, abs(float(np.dot(estimate[3:], truth[3:])))))
    assert angle < 0.02


def test_diagram_command_writes_graphviz(tmp_path):
    from ijpf_drake.cli import main

    out = tmp_path / "diagram.dot"
    assert main(["diagram", SIMULATION, "--scenario", "write_I_cylinder_truth",
                 "--out", str(out)]) == 0
    text = out.read_text()
    for name in ("station", "pom", "ijpf", "controller"):
        assert name in text


class _Log:
    def __init__(self, times, data):
        self._times, self._data = np.asarray(times, float), np.atleast_2d(np.asarray(data, float))

    def sample_times(self):
        return self._times

    def data(self):
        return self._data


class _Logger:
    def __init__(self, log):
        self._log = log

    def FindLog(self, context):
        return self._log


def test_following_error_min_is_the_settled_lag_before_each_step():
    from types import SimpleNamespace

    from ijpf_drake.report import following_error_min
    from ijpf_drake.systems.controller import ControlStep

    times = [0.0, 0.01, 0.02, 0.03, 0.04]
    goals = [[1.0, 1.0, 0.9, 0.9, 0.9], [2.0, 2.0, 2.0, 2.0, 2.0]]
    # Motor 0 lags 0.03 before the step at t = 0.015, runs past its lowered
    # goal (lag -0.05, not counted), and has settled 0.01 short of it before
    # the step at t = 0.04; motor 1 lags 0.02 throughout.
    measured = [[0.97, 0.97, 0.95, 0.89, 0.89], [1.98, 1.98, 1.98, 1.98, 1.98]]

    def step(time):
        return ControlStep(time=time, waypoint_index=0, target=np.zeros(3),
                           position=np.zeros(3), command=np.zeros(2), saturated=False)

    handles = SimpleNamespace(loggers={
        "controller.motor_goals": _Logger(_Log(times, goals)),
        "hand.position_measured": _Logger(_Log(times, measured)),
    })
    assert np.allclose(following_error_min(handles, None, [step(0.015), step(0.04)]),
                       [0.01, 0.02])
    assert following_error_min(handles, None, []) is None


def test_control_step_errors_leave_out_exploration_and_the_approach_when_asked():
    from ijpf_drake.report import control_step_errors
    from ijpf_drake.systems.controller import ControlStep

    def step(waypoint, target_x, position_x, kind="control"):
        return ControlStep(time=0.0, waypoint_index=waypoint, target=np.array([target_x, 0, 0]),
                           position=np.array([position_x, 0.0, 0.0]), command=np.zeros(3),
                           saturated=False, kind=kind)

    # Two steps towards waypoint 0 (the approach), a re-identification move, then the path.
    steps = [step(0, 3.0, 0.0), step(0, 3.0, 2.0), step(1, 5.0, 2.9),
             step(1, 5.0, 3.0, kind="explore"), step(1, 5.0, 4.5), step(2, 6.0, 5.2)]
    every = control_step_errors(steps)[:, 0]
    assert np.allclose(every, [1.0, 0.1, 2.0, 0.2])  # |target - the next step's position|
    assert np.allclose(control_step_errors(steps, from_waypoint=1)[:, 0], [2.0, 0.2])
    assert control_step_errors(steps, from_waypoint=3).shape == (0, 3)
