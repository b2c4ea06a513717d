"""Run a scenario: grasp, self-identify, write the path (the running half of ``ijpf run``).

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
measured motor angles, and every way out (done, a fault, a signal, an
exception) switches the motors off; a fault ends the run with its kind and
detail in the summary instead of an exception.

What the run's summary holds and which files it writes into ``out_dir`` is
:mod:`ijpf_drake.report`'s (:func:`~ijpf_drake.report.summarise`,
:func:`~ijpf_drake.report.write_outputs`); :func:`exit_code` turns a summary
into the command's exit status: 0 done, 1 not complete, 3 fault.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import time as wall_clock
import traceback
from pathlib import Path

from pydrake.common.yaml import yaml_dump_typed
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from ijpf_drake.diagram import BuildHandDiagram, HandDiagram
from ijpf_drake.replay import RecordReplay
from ijpf_drake.report import summarise, write_outputs, write_summary
from ijpf_drake.scenario import Scenario, SimulationStation, station_name
from ijpf_drake.sim.disturbances import DisturbanceSchedule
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
    disturbances = DisturbanceSchedule(scenario.disturbances, handles.station)
    try:
        with RecordReplay(handles=handles, simulator=simulator,
                          meshcat=None if hardware else meshcat,
                          filename=(Path(out_dir) / "replay.html"
                                    if replay and out_dir is not None else None)):
            _advance(handles, simulator, scenario, progress, disturbances)
    finally:
        handles.station.close()
    wall_seconds = wall_clock.perf_counter() - started
    summary = summarise(handles, simulator.get_context(), start_time=start_time,
                        wall_seconds=wall_seconds)
    summary["disturbances"] = disturbances.applied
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
                write_summary(summary, out)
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
        summary.update(started=True, interrupted=stop.signal_name, disturbances=[],
                       torque_on_at_exit=list(driver.torque_on_at_exit or []),
                       bus_faults=driver.fault_report(), **_FaultFields(fault))
        if fault is None and summary["fault"] is not None:
            summary["fault_kind"] = "control"
        if fault is not None:
            summary["stop_reason"] = "fault"
        elif stop.signal_name is not None and not summary["completed"]:
            summary["stop_reason"] = "interrupted"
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
        "waypoints_total": None, "stop_reason": "fault", "re_identifications": 0,
        "re_identification_events": [], "disturbances": [], "sim_seconds": 0.0,
        "wall_seconds": float(wall_seconds), **_FaultFields(error), "interrupted": interrupted,
        "torque_on_at_exit": list(getattr(error, "torque_on_at_exit", None) or []),
        "bus_faults": getattr(error, "bus_faults", None),
    }


def _advance(handles: HandDiagram, simulator: Simulator, scenario: Scenario, progress: bool,
             disturbances: DisturbanceSchedule | None = None):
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
            if disturbances is not None:
                disturbances.Apply(context, waypoints_reached=len(control.waypoints),
                                   controlling=control.phase == Phase.CONTROL)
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
