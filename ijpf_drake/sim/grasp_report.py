"""Grasp quality of the simulated Model O (what ``ijpf sim grasp --object NAME`` prints).

For one object (a catalogue name or an object file, see
:mod:`ijpf_drake.sim.objects`; or ``--object all``, the catalogue) this builds
the scene, acquires the grasp (:func:`ijpf_drake.sim.grasp.AcquireGrasp`) and
measures, in this order:

- the tag: it must be in the camera's view
  (:func:`ijpf_drake.sim.pom.CheckTagInView` raises ``ValueError`` otherwise);
  the palm camera's image of the settled grasp is decoded with
  pupil-apriltags; ``tag_error_mm`` is the detected tag position against the
  plant's POM, ``tag_in_view`` whether the tag's black square
  plus a margin lies in the image;
- ``drift_mm_per_s``: the POM displacement over ``hold_time`` (10 s) at
  constant goals divided by that time; ``holds``: the object is still held
  at the end (POM within ``hold_tolerance_mm`` of where it settled, every
  tendon still taut); ``realtime_rate``: simulated over wall-clock time of
  that hold (camera not rendered), a benchmark;
- the Jacobian: for each motor a goal step of ``+step`` and ``-step`` (rad)
  from the settled goals, each held ``step_time`` (0.4 s, ``--step_time``)
  and then returned to the settled goals; column ``i`` of
  ``jacobian_mm_per_rad`` is the central difference
  ``(p(+) - p(-)) / (2 step)`` of the POM position (camera frame, mm);
  ``condition_number`` its 2-norm condition number;
  ``step_response_mm`` the POM displacement of each ``+step``;
  ``settling_time_s`` the longest time, over the six steps, after which the
  POM stays within 5 % of that step's displacement (at least 1 um) of its
  final value (``step_time`` when it creeps on to the end);
  ``rise_time_s`` the longest time to come within 10 % of the displacement
  reached at the end of the step (the fast part of the response, before
  the slow creep that ``ijpf sim step`` traces); ``return_error_mm`` the
  largest POM offset after a ``+step``/return cycle.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ijpf_drake.sim.grasp import BuildGraspedScene, FindMotorGoalPort, FixMotorGoal
from ijpf_drake.sim.objects import OBJECT_NAMES, get_object, is_object_file
from ijpf_drake.sim.pom import (
    CalcPomPoseInCamera,
    CheckTagInView,
    DetectTagPose,
    ProjectTagCorners,
)
from ijpf_drake.sim.scene import (
    CAMERA_INTRINSICS,
    CalcTendonTensions,
    HandSimulationConfig,
)

_SAMPLE_PERIOD = 0.004


@dataclasses.dataclass
class GraspQuality:
    """One object's measurements (see the module docstring); units in the names."""

    object: str
    holds: bool
    drift_mm_per_s: float
    jacobian_mm_per_rad: list
    condition_number: float
    step_response_mm: list
    return_error_mm: float
    settling_time_s: float
    rise_time_s: float
    tag_detected: bool
    tag_in_view: bool
    tag_error_mm: float | None
    realtime_rate: float
    motor_goals_rad: list
    tendon_tensions_n: list
    release_displacement_mm: float


def CalcPomPositionMm(scene, context) -> np.ndarray:
    """The POM's position in the camera frame (mm) at the root ``context``."""
    return 1e3 * CalcPomPoseInCamera(scene, context)[:3]


def _run_step(simulator, scene, port, context, goals, duration):
    """Holds ``goals`` for ``duration``; returns (times, POM positions in mm)."""
    FixMotorGoal(port, context, scene, goals)
    start = context.get_time()
    times, positions = [0.0], [CalcPomPositionMm(scene, context)]
    steps = int(round(duration / _SAMPLE_PERIOD))
    for k in range(1, steps + 1):
        simulator.AdvanceTo(start + k * _SAMPLE_PERIOD)
        times.append(k * _SAMPLE_PERIOD)
        positions.append(CalcPomPositionMm(scene, context))
    return np.array(times), np.array(positions)


def _settling_time(times: np.ndarray, positions: np.ndarray) -> float:
    final = positions[-1]
    size = np.linalg.norm(final - positions[0])
    band = max(0.05 * size, 1e-3)
    outside = np.nonzero(np.linalg.norm(positions - final, axis=1) > band)[0]
    return 0.0 if outside.size == 0 else float(times[min(outside[-1] + 1, len(times) - 1)])


def _rise_time(times: np.ndarray, positions: np.ndarray) -> float:
    final = positions[-1] - positions[0]
    reached = np.nonzero(
        np.linalg.norm(positions - positions[0] - final, axis=1) <= 0.1 * np.linalg.norm(final))[0]
    return float(times[reached[0]])


def CheckMeasurementTimes(*, hold_time: float, step: float, step_time: float) -> None:
    """Raises ValueError naming the first of ``hold_time`` (more than one 4 ms
    POM sample), ``step`` (positive) or ``step_time`` (more than two samples)
    that is too small or NaN."""
    for name, value, least in (("hold_time", hold_time, _SAMPLE_PERIOD),
                               ("step", step, 0.0),
                               ("step_time", step_time, 2 * _SAMPLE_PERIOD)):
        if not value > least:
            raise ValueError(f"{name} must be greater than {least:g}, got {value!r}")


def ObjectsToMeasure(name_or_path: str) -> tuple[str, ...]:
    """The objects ``--object`` names: ``"all"`` (the catalogue), a catalogue name or
    an object file holding one object (checked: ``ValueError`` names what is wrong)."""
    if name_or_path == "all":
        return OBJECT_NAMES
    if name_or_path not in OBJECT_NAMES and not is_object_file(name_or_path):
        raise ValueError(f"unknown object {name_or_path!r}; expected one of "
                         f"{list(OBJECT_NAMES) + ['all']} or an object file (a .yaml path)")
    get_object(name_or_path)
    return (name_or_path,)


def MeasureGraspQuality(object_name: str, *, config: HandSimulationConfig | None = None,
                        hold_time: float = 10.0, step: float = 0.02, step_time: float = 0.4,
                        hold_tolerance_mm: float = 5.0) -> GraspQuality:
    """Builds, grasps and measures ``object_name``, a catalogue name or an object
    file (see the module docstring); the result's ``object`` is the object's name."""
    CheckMeasurementTimes(hold_time=hold_time, step=step, step_time=step_time)
    if config is None:
        config = HandSimulationConfig()
    config = dataclasses.replace(config, object_name=object_name, camera_enabled=True)
    grasped = BuildGraspedScene(config)
    scene, simulator, grasp = grasped.scene, grasped.simulator, grasped.report
    context = simulator.get_mutable_context()
    port = FindMotorGoalPort(simulator, scene)
    goals = grasp.motor_goals

    # The tag in the settled grasp.
    CheckTagInView(scene, context)
    truth = CalcPomPoseInCamera(scene, context)
    image = scene.rgb_image_output.Eval(scene.camera.GetMyContextFromRoot(context))
    spec = scene.object_spec
    seen = DetectTagPose(image, tag_id=spec.tag_id, tag_size_m=spec.tag_size_m,
                         intrinsics=CAMERA_INTRINSICS)
    corners = ProjectTagCorners(
        truth, full_edge_m=spec.tag_size_m,
        intrinsics=CAMERA_INTRINSICS)
    margin = 10.0
    in_view = bool(np.all(corners[:, 0] > margin)
                   and np.all(corners[:, 0] < CAMERA_INTRINSICS.width - margin)
                   and np.all(corners[:, 1] > margin)
                   and np.all(corners[:, 1] < CAMERA_INTRINSICS.height - margin))
    tag_error = None if seen is None else 1e3 * float(np.linalg.norm(seen[:3] - truth[:3]))

    # Hold at constant goals.
    start = CalcPomPositionMm(scene, context)
    wall = time.perf_counter()
    simulator.AdvanceTo(context.get_time() + hold_time)
    wall = time.perf_counter() - wall
    end = CalcPomPositionMm(scene, context)
    drift = float(np.linalg.norm(end - start)) / hold_time
    plant_context = scene.plant.GetMyContextFromRoot(context)
    holds = bool(np.linalg.norm(end - start) < hold_tolerance_mm
                 and np.all(CalcTendonTensions(scene, plant_context) > 0.0))

    # Motor steps.
    num_motors = goals.size
    jacobian = np.zeros((3, num_motors))
    step_response = []
    settling, rise, returns = 0.0, 0.0, 0.0
    for motor in range(num_motors):
        delta = np.zeros(num_motors)
        delta[motor] = step
        ends = {}
        for sign in (+1.0, -1.0):
            base = CalcPomPositionMm(scene, context)
            times, positions = _run_step(simulator, scene, port, context,
                                         goals + sign * delta, step_time)
            ends[sign] = positions[-1]
            settling = max(settling, _settling_time(times, positions))
            rise = max(rise, _rise_time(times, positions))
            if sign > 0:
                step_response.append(float(np.linalg.norm(positions[-1] - base)))
            times, positions = _run_step(simulator, scene, port, context, goals, step_time)
            settling = max(settling, _settling_time(times, positions))
            if sign > 0:
                returns = max(returns, float(np.linalg.norm(positions[-1] - base)))
        jacobian[:, motor] = (ends[+1.0] - ends[-1.0]) / (2.0 * step)

    return GraspQuality(
        object=spec.name,
        holds=holds,
        drift_mm_per_s=drift,
        jacobian_mm_per_rad=jacobian.tolist(),
        condition_number=float(np.linalg.cond(jacobian)),
        step_response_mm=step_response,
        return_error_mm=returns,
        settling_time_s=settling,
        rise_time_s=rise,
        tag_detected=seen is not None,
        tag_in_view=in_view,
        tag_error_mm=tag_error,
        realtime_rate=hold_time / wall,
        motor_goals_rad=goals.tolist(),
        tendon_tensions_n=grasp.tendon_tensions.tolist(),
        release_displacement_mm=grasp.release_displacement_mm,
    )


def FormatTable(results: list[GraspQuality]) -> str:
    """A Markdown table of the results."""
    header = ("| object | holds | drift mm/s | cond | step mm (min-max) | return mm | "
              "settle s | rise s | tag err mm | RT rate |")
    lines = [header, "|" + " --- |" * 10]
    for r in results:
        tag = "not found" if r.tag_error_mm is None else f"{r.tag_error_mm:.3f}"
        lines.append(
            f"| {r.object} | {r.holds} | {r.drift_mm_per_s:.4f} | {r.condition_number:.1f} | "
            f"{min(r.step_response_mm):.3f}-{max(r.step_response_mm):.3f} | "
            f"{r.return_error_mm:.4f} | {r.settling_time_s:.3f} | {r.rise_time_s:.3f} | {tag} | "
            f"{r.realtime_rate:.2f} |")
    return "\n".join(lines)
