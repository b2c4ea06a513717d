"""Run a scenario: grasp, self-identify, write the path; log, plot and summarise.

``ijpf run diagrams/simulation.yaml --scenario write_I_cylinder_truth --out out/I`` or,
from Python::

    from ijpf_drake.run import run
    from ijpf_drake.scenario import LoadScenario
    result = run(scenario=LoadScenario(filename="diagrams/simulation.yaml",
                                       scenario_name="write_I_cylinder_truth"),
                 out_dir="out/I")
    print(result.summary["waypoint_error_mm_mean"])

On the simulated hand the run first acquires the grasp (on its own copy of
the station, cached per simulation config within a process), copies the
settled state into the full Diagram, and starts self-identification from the
goals that hold the grasp. On hardware the Diagram runs in real time from the
measured motor angles.

What the output folder receives:

- ``summary.json``: ``converged``, ``iterations``, the last update's
  ``posterior_relative_spread``, ``posterior_predictive`` and
  ``posterior_step_motor_std_rad`` (the posterior std of the motor error of a
  1 mm step; :mod:`ijpf_drake.core.convergence`; null for an estimator that
  does not compute them), ``min_effective_sample_size``, ``waypoints_reached``,
  ``waypoints_total``, ``waypoint_error_mm_mean`` / ``_std``,
  ``step_error_mm_mean`` / ``_std`` (x, y, z), ``sim_seconds``,
  ``wall_seconds``, and more (see :func:`summarise`);
- ``log.npz``: every signal of :data:`ijpf_drake.diagram.LOGGED_SIGNALS`
  against time; ``steps.csv`` (one row per control step), ``waypoints.csv``
  (one row per reached waypoint), ``filter.csv`` (one row per filter update),
  ``estimate.json`` (the identified inverse Jacobian);
- ``path.png``: goal path (red) against the POM's path (green), in mm;
- ``replay.html`` (``replay=True``, ``ijpf run``'s default): the run in
  Meshcat, one self-contained page (:mod:`ijpf_drake.replay`).

The per-step error of a control step is ``|target - POM|`` per axis, with
the POM measured at the next step, i.e. once the commanded move has
settled: how well each step reached the goal it was computed for (the
paper's Table II). The waypoint error is the L2 residual when a waypoint is
declared reached (Section IV-D).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import logging
import sys
import time as wall_clock
import traceback
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from ijpf_drake.core import metrics
from ijpf_drake.diagram import BuildHandDiagram, HandDiagram
from ijpf_drake.replay import RecordReplay
from ijpf_drake.scenario import Scenario, SimulationStation, station_name
from ijpf_drake.systems.particle_filter import Phase

_logger = logging.getLogger(__name__)

EXIT_DONE = 0
EXIT_NOT_COMPLETE = 1
EXIT_FAULT = 3


@dataclasses.dataclass
class RunResult:
    """What :func:`run` returns: the summary, the handles and the final context.

    ``handles`` and ``simulator`` are ``None`` when a hardware run failed to
    start (``summary["started"]`` is false).
    """

    summary: dict
    handles: HandDiagram | None
    simulator: Simulator | None
    out_dir: Path | None


def exit_code(summary: dict) -> int:
    """The exit status of a run with ``summary`` (module docstring)."""
    if summary.get("fault") or summary.get("torque_on_at_exit"):
        return EXIT_FAULT
    return EXIT_DONE if summary.get("completed") else EXIT_NOT_COMPLETE


def ReportRun(result: RunResult, stream=None) -> int:
    """Print a run's fault and torque lines and the files written; return :func:`exit_code`."""
    stream = sys.stderr if stream is None else stream
    summary = result.summary
    if summary.get("fault"):
        print(f"ijpf run: FAULT ({summary.get('fault_kind')}): {summary['fault']}", file=stream)
    torque_on = summary.get("torque_on_at_exit") or []
    if torque_on:
        port = (summary.get("fault_detail") or {}).get("port") or "the bus"
        print(f"ijpf run: TORQUE STILL ON for motor id(s) {', '.join(map(str, torque_on))} on "
              f"{port}: the shutdown could not switch it off; switch off the motor power",
              file=stream)
    if summary.get("interrupted"):
        print(f"ijpf run: stopped by {summary['interrupted']}", file=stream)
    if result.out_dir is not None:
        written = [name for name in ("summary.json", "log.npz", "path.png", "replay.html")
                   if (result.out_dir / name).exists()]
        print(f"wrote {', '.join(f'{result.out_dir}/{name}' for name in written)}", file=stream)
    return exit_code(summary)


@functools.lru_cache(maxsize=4)
def _settled_grasp(simulation_yaml: str, scenario_yaml: str):
    """(grasp station, its settled context, GraspReport) for one simulation config."""
    from pydrake.common.yaml import yaml_load_typed

    from ijpf_drake.sim.grasp import AcquireGrasp
    from ijpf_drake.sim.pom import CheckTagInView
    from ijpf_drake.station import MakeHandStation

    scenario = yaml_load_typed(schema=Scenario, data=scenario_yaml)
    station = MakeHandStation(scenario)
    simulator = Simulator(station)
    report = AcquireGrasp(simulator, station.scene, config=scenario.station)
    if not report.closed:
        raise RuntimeError(f"the hand did not close on {scenario.station.object_name!r} "
                           f"(tendon tensions {report.tendon_tensions!r} N)")
    CheckTagInView(station.scene, simulator.get_context())
    return station, simulator, report


def AcquireSettledGrasp(scenario: Scenario):
    """The settled grasp of ``scenario.station`` (a ``SimulationStation``): (station,
    simulator, GraspReport)."""
    if not isinstance(scenario.station, SimulationStation):
        raise ValueError(f"a settled grasp needs station: !SimulationStation, got "
                         f"{scenario.station!r}")
    return _settled_grasp(yaml_dump_typed(scenario.station),
                          yaml_dump_typed(Scenario(station=scenario.station)))


def CopyStationState(source, source_context, target, target_root_context) -> None:
    """Copies the grasp from one simulated station into another built from the same
    configuration: every subsystem's discrete state (plant positions and velocities,
    servo setpoints, the support force's ramp) and the plant's constraint switches.

    Abstract states and the SceneGraph are left alone: they hold geometry ids, which
    are unique to each instance. ``source_context`` is the root context of ``source``;
    ``target_root_context`` the root context of the Diagram that contains ``target``.
    """
    source_systems, target_systems = source.GetSystems(), target.GetSystems()
    if [s.get_name() for s in source_systems] != [s.get_name() for s in target_systems]:
        raise ValueError("the two stations were not built from the same configuration")
    for source_system, target_system in zip(source_systems, target_systems):
        from_context = source_system.GetMyContextFromRoot(source_context)
        to_context = target_system.GetMyMutableContextFromRoot(target_root_context)
        for group in range(from_context.num_discrete_state_groups()):
            to_context.SetDiscreteState(group, from_context.get_discrete_state(group).value())
    source_plant, target_plant = source.scene.plant, target.scene.plant
    source_plant_context = source_plant.GetMyContextFromRoot(source_context)
    target_plant_context = target_plant.GetMyMutableContextFromRoot(target_root_context)
    # Constraint ids are unique to each plant too; both list them in build order.
    for source_id, target_id in zip(source_plant.GetConstraintIds(),
                                    target_plant.GetConstraintIds(), strict=True):
        target_plant.SetConstraintActiveStatus(
            target_plant_context, target_id,
            source_plant.GetConstraintActiveStatus(source_plant_context, source_id))


def run(*, scenario: Scenario, out_dir=None, meshcat=None, progress: bool = True,
        replay: bool = False) -> RunResult:
    """Builds and runs the Diagram of ``scenario`` (see the module docstring).

    ``replay=True`` (``ijpf run``'s default) also writes ``out_dir/replay.html``,
    the run's Meshcat recording (:mod:`ijpf_drake.replay`); a ``meshcat`` is
    drawn into live, by the same recorder.
    """
    hardware = station_name(scenario) == "hardware"
    if hardware:
        return _RunHardware(scenario, out_dir, meshcat, progress, replay)
    started = wall_clock.perf_counter()
    _, grasp_simulator, grasp = AcquireSettledGrasp(scenario)
    # No visualizer in the station: it must match the grasp's to take its state.
    handles = BuildHandDiagram(scenario, initial_goals=grasp.motor_goals)
    simulator = Simulator(handles.diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    context = simulator.get_mutable_context()
    if grasp is not None:
        context.SetTime(grasp_simulator.get_context().get_time())
        CopyStationState(grasp_simulator.get_system(), grasp_simulator.get_context(),
                         handles.station, context)
    start_time = context.get_time()
    try:
        with RecordReplay(handles=handles, simulator=simulator,
                          meshcat=None if hardware else meshcat,
                          filename=(Path(out_dir) / "replay.html"
                                    if replay and out_dir is not None else None)):
            _advance(handles, simulator, scenario, progress)
    finally:
        handles.station.close()
    wall_seconds = wall_clock.perf_counter() - started
    summary = summarise(handles, simulator.get_context(), start_time=start_time,
                        wall_seconds=wall_seconds)
    if grasp is not None:
        summary["grasp_motor_goals"] = grasp.motor_goals.tolist()
    out = None
    if out_dir is not None:
        out = Path(out_dir)
        write_outputs(handles, simulator.get_context(), summary, out)
    return RunResult(summary=summary, handles=handles, simulator=simulator, out_dir=out)


def _RunHardware(scenario: Scenario, out_dir, meshcat, progress: bool,
                 replay: bool) -> RunResult:
    """:func:`run` on the real (or emulated) hand: every way out switches the motors off."""
    from ijpf_drake.hardware.camera import CameraError
    from ijpf_drake.hardware.dynamixel import CloseAllDrivers
    from ijpf_drake.hardware.dynamixel_bus import DynamixelError
    from ijpf_drake.hardware.signals import StopOnSignals

    started = wall_clock.perf_counter()
    out = None if out_dir is None else Path(out_dir)
    with StopOnSignals() as stop:
        try:
            handles = BuildHandDiagram(scenario, meshcat=meshcat)
        except (DynamixelError, CameraError) as error:
            CloseAllDrivers()
            summary = _StartFaultSummary(scenario, error, stop.signal_name,
                                         wall_clock.perf_counter() - started)
            if out is not None:
                out.mkdir(parents=True, exist_ok=True)
                (out / "summary.json").write_text(json.dumps(summary, indent=2))
            return RunResult(summary=summary, handles=None, simulator=None, out_dir=out)
        except BaseException:
            CloseAllDrivers()
            raise
        driver = handles.station.hardware_parts["driver"]
        simulator = Simulator(handles.diagram)
        ApplySimulatorConfig(scenario.simulator_config, simulator)
        context = simulator.get_mutable_context()
        start_time = context.get_time()
        fault, trace = None, None
        try:
            if stop.signal_name is None:
                stop.armed = True
                with RecordReplay(handles=handles, simulator=simulator, meshcat=None,
                                  filename=(out / "replay.html"
                                            if replay and out is not None else None)):
                    _advance(handles, simulator, scenario, progress)
        except KeyboardInterrupt as interrupt:  # RunInterrupted, or SIGINT off the main thread
            if stop.signal_name is None:
                stop.received.append(getattr(interrupt, "signal_name", "SIGINT"))
        except Exception as error:
            fault, trace = error, traceback.format_exc()
        finally:
            stop.armed = False
            handles.station.close()
        summary = summarise(handles, simulator.get_context(), start_time=start_time,
                            wall_seconds=wall_clock.perf_counter() - started)
        summary.update(started=True, interrupted=stop.signal_name,
                       torque_on_at_exit=list(driver.torque_on_at_exit or []),
                       bus_faults=driver.fault_report(), **_FaultFields(fault))
        if fault is None and summary["fault"] is not None:
            summary["fault_kind"] = "control"
        if out is not None:
            write_outputs(handles, simulator.get_context(), summary, out)
            if trace is not None and summary["fault_kind"] == "exception":
                (out / "fault_traceback.txt").write_text(trace)
    return RunResult(summary=summary, handles=handles, simulator=simulator, out_dir=out)


def _FaultFields(error) -> dict:
    """``fault``, ``fault_kind`` and ``fault_detail`` of a hardware run's summary."""
    from ijpf_drake.hardware.camera import CameraError
    from ijpf_drake.hardware.dynamixel_bus import DynamixelError

    if error is None:
        return {"fault_kind": None, "fault_detail": None}
    if isinstance(error, DynamixelError):
        detail = {name: getattr(error, name) for name in
                  ("port", "motor_id", "operation", "sdk_message")}
        return {"fault": str(error), "fault_kind": "hardware", "fault_detail": detail}
    kind = "camera" if isinstance(error, CameraError) else "exception"
    text = " ".join(f"{type(error).__name__}: {error}".split())  # one line
    return {"fault": text, "fault_kind": kind, "fault_detail": None}


def _StartFaultSummary(scenario: Scenario, error, interrupted, wall_seconds: float) -> dict:
    """The summary of a hardware run whose motors or camera failed to start."""
    return {
        "station": station_name(scenario), "scenario_object": None, "path": scenario.path.name,
        "random_seed": scenario.random_seed, "started": False, "converged": False,
        "iterations": 0, "completed": False, "waypoints_reached": 0,
        "waypoints_total": None, "sim_seconds": 0.0, "wall_seconds": float(wall_seconds),
        **_FaultFields(error), "interrupted": interrupted,
        "torque_on_at_exit": list(getattr(error, "torque_on_at_exit", None) or []),
        "bus_faults": getattr(error, "bus_faults", None),
    }


def _advance(handles: HandDiagram, simulator: Simulator, scenario: Scenario, progress: bool):
    context = simulator.get_mutable_context()
    controller = handles.controller
    self_id = handles.self_identification
    end = context.get_time() + scenario.duration
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(handles.waypoints), unit="waypoint", leave=True)
    try:
        while context.get_time() < end - 1e-9:
            simulator.AdvanceTo(min(end, context.get_time() + 0.1))
            control = controller.get_state(controller.GetMyContextFromRoot(context))
            identification = self_id.get_state(self_id.GetMyContextFromRoot(context))
            if bar is not None:
                bar.n = len(control.waypoints)
                bar.set_postfix_str(
                    f"t={context.get_time():.1f}s phase={identification.phase.name.lower()}"
                    f"/{control.phase.name.lower()} iter={identification.iterations}")
                bar.refresh()
            if control.phase == Phase.DONE or identification.phase == Phase.GAVE_UP:
                break
    finally:
        if bar is not None:
            bar.close()


def _step_errors(steps) -> np.ndarray:
    """|target_k - position_(k+1)| for consecutive steps (see module docstring)."""
    if len(steps) < 2:
        return np.zeros((0, 3))
    targets = np.array([step.target for step in steps[:-1]])
    reached = np.array([step.position for step in steps[1:]])
    return metrics.step_errors(targets, reached)


def following_error_min(handles: HandDiagram, context, steps) -> list[float] | None:
    """Per motor, the smallest settled following error (goal - measured
    angle, rad) over the control ``steps`` (the controller's
    :class:`~ijpf_drake.systems.controller.ControlStep` records); None
    before the first step.

    Each step's lag is the last logged sample before the step, when the hand
    has settled from the step before (a servo still moving to a lowered goal
    lags by a negative amount, which says nothing about its tendon). A
    tendon-driven finger pulls while its servo lags its goal: 0 says that
    motor's tendon went slack (see the controller's ``min_tension``).
    """
    goals_log = handles.loggers["controller.motor_goals"].FindLog(context)
    measured_log = handles.loggers["hand.position_measured"].FindLog(context)
    times = goals_log.sample_times()
    step_times = np.array([step.time for step in steps])
    before = np.searchsorted(times, step_times, side="left") - 1
    before = before[before >= 0]
    if before.size == 0:
        return None
    measured = np.array([np.interp(times[before], measured_log.sample_times(), row)
                         for row in measured_log.data()])
    lag = goals_log.data()[:, before] - measured
    return [float(value) for value in lag.min(axis=1)]


def summarise(handles: HandDiagram, context, *, start_time: float, wall_seconds: float) -> dict:
    """The run's ``summary.json`` content (lengths in mm where the key says so)."""
    control = handles.controller.get_state(handles.controller.GetMyContextFromRoot(context))
    identification = handles.self_identification.get_state(
        handles.self_identification.GetMyContextFromRoot(context))
    converged = identification.phase == Phase.CONVERGED
    converged_time = (identification.phase_start_time if converged else None)
    step_error = _step_errors(control.steps)
    residuals = np.array([result.error for result in control.waypoints]).reshape(-1, 3)
    waypoint_error = metrics.waypoint_errors(residuals) if len(residuals) else np.zeros(0)
    step_mean, step_std = metrics.mean_std(step_error)
    waypoint_mean, waypoint_std = metrics.mean_std(waypoint_error)
    sim_seconds = context.get_time() - start_time

    def mm(values):
        return [float(v) * 1e3 for v in np.atleast_1d(values)]

    return {
        "station": station_name(handles.scenario),
        # The simulated object; on the real hand the object is whatever it holds.
        "scenario_object": (handles.scenario.station.object_name
                            if isinstance(handles.scenario.station, SimulationStation)
                            else None),
        "path": handles.scenario.path.name,
        "random_seed": handles.scenario.random_seed,
        "converged": bool(converged),
        "iterations": int(identification.iterations),
        "identification_seconds": (None if converged_time is None
                                   else float(converged_time - start_time)),
        **_last_posterior(identification),
        "waypoints_reached": len(control.waypoints),
        "waypoints_total": len(handles.waypoints),
        "waypoints_relaxed": int(sum(result.relaxed for result in control.waypoints)),
        "completed": bool(control.phase == Phase.DONE
                          and len(control.waypoints) == len(handles.waypoints)),
        "control_steps": len(control.steps),
        "saturated_steps": int(sum(step.saturated for step in control.steps)),
        "clipped_goals": int(control.clipped_goals),
        "tension_holds": int(control.tension_holds),
        "following_error_min_rad": following_error_min(handles, context, control.steps),
        "fault": control.fault,
        "waypoint_error_mm_mean": mm(waypoint_mean)[0],
        "waypoint_error_mm_std": mm(waypoint_std)[0],
        "step_error_mm_mean": mm(step_mean) if step_error.size else [float("nan")] * 3,
        "step_error_mm_std": mm(step_std) if step_error.size else [float("nan")] * 3,
        "inverse_jacobian": np.asarray(identification.estimate).tolist(),
        "refinements": int(control.refinements),
        "refinements_rejected": int(control.refinements_rejected),
        "inverse_jacobian_final": (None if control.inverse_jacobian is None
                                   else np.asarray(control.inverse_jacobian).tolist()),
        "sim_seconds": float(sim_seconds),
        "wall_seconds": float(wall_seconds),
        "realtime_rate": float(sim_seconds / wall_seconds) if wall_seconds > 0 else None,
    }


_POSTERIOR_COLUMNS = ("relative_spread", "predictive", "step_motor_std_rad", "stages",
                      "acceptance")
"""Columns of ``filter.csv`` from the shared convergence test and the tempering (empty
where the estimator does not compute them)."""


def _posterior_values(record) -> list:
    values = [getattr(record, name, None) for name in _POSTERIOR_COLUMNS]
    return ["" if value is None else value for value in values]


def _last_posterior(identification) -> dict:
    """The last update's posterior numbers for ``summary.json`` (null where not computed)."""
    record = identification.history[-1]["record"] if identification.history else None
    names = ("relative_spread", "predictive", "step_motor_std_rad")
    values = {name: getattr(record, name, None) for name in names}
    ess = [getattr(entry["record"], "effective_sample_size", None)
           for entry in identification.history]
    ess = [value for value in ess if value is not None]
    return {
        "posterior_relative_spread": values["relative_spread"],
        "posterior_predictive": values["predictive"],
        "posterior_step_motor_std_rad": values["step_motor_std_rad"],
        "min_effective_sample_size": float(min(ess)) if ess else None,
    }


def _write_csv(path: Path, header: list[str], rows):
    with open(path, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        writer.writerows(rows)


def write_outputs(handles: HandDiagram, context, summary: dict, out: Path) -> None:
    """Writes the files listed in the module docstring into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    logs = {}
    for name, logger in handles.loggers.items():
        log = logger.FindLog(context)
        logs[name.replace(".", "_")] = log.data().T.copy()
        logs[name.replace(".", "_") + "_time"] = log.sample_times().copy()
    np.savez_compressed(out / "log.npz", waypoints=handles.waypoints, **logs)
    control = handles.controller.get_state(handles.controller.GetMyContextFromRoot(context))
    identification = handles.self_identification.get_state(
        handles.self_identification.GetMyContextFromRoot(context))
    _write_csv(out / "steps.csv",
               ["time", "waypoint", "target_x", "target_y", "target_z", "pom_x", "pom_y",
                "pom_z"] + [f"command_{i}" for i in range(len(handles.station.motor_lower))]
               + ["saturated"],
               ([s.time, s.waypoint_index, *s.target, *s.position, *s.command, int(s.saturated)]
                for s in control.steps))
    _write_csv(out / "waypoints.csv", ["time", "waypoint", "error_x", "error_y", "error_z",
                                       "error_norm_mm", "steps", "relaxed"],
               ([w.time, w.waypoint_index, *w.error, 1e3 * np.linalg.norm(w.error), w.steps,
                 int(w.relaxed)]
                for w in control.waypoints))
    n_task = handles.prior.n_task
    _write_csv(out / "filter.csv",
               ["time", "iteration", "effective_sample_size", "spread", "prediction_error"]
               + list(_POSTERIOR_COLUMNS)
               + [f"u_{i}" for i in range(handles.prior.n_motors)]
               + [f"chi_delta_{i}" for i in range(n_task)],
               ([entry["time"], entry["record"].iteration,
                 # Baseline estimators have no particles, hence no sample size.
                 getattr(entry["record"], "effective_sample_size", float("nan")),
                 entry["record"].spread, entry["record"].prediction_error,
                 *_posterior_values(entry["record"]), *entry["move"],
                 *entry["chi_delta"]] for entry in identification.history))
    (out / "estimate.json").write_text(json.dumps({
        "inverse_jacobian": np.asarray(identification.estimate).tolist(),
        **{key: summary[key] for key in ("refinements", "refinements_rejected",
                                         "inverse_jacobian_final")},
        "task_space": handles.prior.task_space,
        "units": handles.prior.metadata.units}, indent=2))
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_path(handles, context, out / "path.png", title=(
        f"{summary['scenario_object'] or 'hand'}: {summary['path']} (goal red, POM green)"))


def plot_path(handles: HandDiagram, context, filename: Path, *, title: str = "") -> None:
    """Goal path (red) and the POM's path during control (green), in the path plane, mm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    control = handles.controller.get_state(handles.controller.GetMyContextFromRoot(context))
    axes_index = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[handles.scenario.path.plane]
    figure, axes = plt.subplots(figsize=(5, 5))
    if control.anchor is not None:
        goal = (control.anchor[:3] + handles.waypoints) * 1e3
        pose_log = handles.loggers["pom.pose"].FindLog(context)
        phase_log = handles.loggers["controller.phase"].FindLog(context)
        controlling = phase_log.data()[0] >= Phase.CONTROL
        actual = pose_log.data()[:3, controlling].T * 1e3
        a, b = axes_index
        axes.plot(goal[:, a], goal[:, b], "r.-", label="goal", linewidth=1)
        axes.plot(actual[:, a], actual[:, b], "g-", label="POM", linewidth=1)
        if handles.scenario.path.plane == "xy":
            axes.invert_yaxis()  # image y points down: show the path as the camera sees it
        axes.legend(loc="best")
    else:
        axes.text(0.5, 0.5, "no control phase in this run", ha="center",
                  va="center", transform=axes.transAxes)
    axes.set_xlabel(f"{'xyz'[axes_index[0]]} (mm, camera frame)")
    axes.set_ylabel(f"{'xyz'[axes_index[1]]} (mm, camera frame)")
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_title(title, fontsize=9)
    figure.tight_layout()
    figure.savefig(filename, dpi=120)
    plt.close(figure)
