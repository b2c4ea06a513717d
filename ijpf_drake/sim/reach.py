"""The reach of a simulated grasp: drive the POM along rays until the grasp gives out.

Recommended use::

    from ijpf_drake.sim.reach import MeasureReach, ReachOptions
    from ijpf_drake.sim.scene import HandSimulationConfig

    reach = MeasureReach("white_cuboid", config=HandSimulationConfig(),
                         options=ReachOptions(max_mm=15.0, step_mm=0.5))
    reach.box_min_mm, reach.box_max_mm          # mm from the settled POM
    [(ray.ray, ray.extent_mm, ray.stop_reason) for ray in reach.rays]

:func:`MeasureReach` builds the scene of one object (a catalogue name or an
object file, as ``ijpf sim grasp --object`` takes it), acquires and settles
the grasp (:func:`ijpf_drake.sim.grasp.BuildGraspedScene`, the sequence a run
starts from; the tag must be in view and every tendon must have closed), and
then drives each ray of :func:`ijpf_drake.core.reach.ray_directions` (the
frame, the rays and the box are :mod:`ijpf_drake.core.reach`'s), each from a
copy of the settled grasp:

1. *Linearise*: the plant's own Jacobian at the current state, a central
   difference of the POM position (camera frame, mm) over motor goals
   ``+/- jacobian_step`` rad, each held ``jacobian_hold`` s from a copy of the
   current state (the state itself does not move). The settled grasp's
   Jacobian is shared by all rays; along a ray it is measured again every
   ``relinearise_mm`` of progress, at the first step of each excursion off the
   ray (farther than ``off_ray_mm``), and after the second step in a row
   without progress.
2. *Step*: the target is ``step_mm`` beyond the furthest point reached so
   far along the ray (no further than ``max_mm``), or, while the POM is more
   than half of ``off_ray_mm`` off the ray, that furthest point itself (back
   onto the ray first). The goal change is the Jacobian's pseudo-inverse times
   the gap from the POM to the target, scaled down so that no motor moves more
   than ``max_motor_step`` rad (the controller's ``max_step``); the goals are
   held ``hold_time`` s and the POM and the tendon tensions are read.
3. *Stop*, with one of :data:`ijpf_drake.core.reach.STOP_REASONS`:
   ``motor_limit`` instead of a step whose goal would leave
   ``[MOTOR_GOAL_LOWER, MOTOR_GOAL_UPPER]`` (the step is not taken);
   ``object_lost`` when the POM ends more than ``lost_mm`` from its target;
   ``tendon_slack`` when a tendon's tension
   (:func:`ijpf_drake.sim.scene.CalcTendonTensions`) is below
   ``slack_tension`` N; after ``stall_steps`` steps in a row without progress
   (each adding less than a quarter of ``step_mm``, or taken off the ray),
   ``off_ray`` when the POM is then off the ray and ``no_progress`` when it is
   not; ``max_distance`` once the progress is within a quarter step of
   ``max_mm``.

A ray's *extent* is the progress along it: the POM offset's component along
the ray (mm) at the last accepted step, one after which every tendon was
taut, every goal within its limits and the POM within ``off_ray_mm`` of the
ray; 0 when no step was accepted, and at most ``max_mm`` (a stick-slip jump can
carry the POM past it). Its end point is that step's POM offset.
The default ``off_ray_mm`` is the paper's 1 mm waypoint tolerance: the
simulated grasps move in stick-slip jumps of up to about 1 mm when a motor
moves by ``max_motor_step``, and a tighter tolerance stops rays on those
jumps rather than on what the grasp can reach.

The slack threshold: the settled grasps hold their tendons at about 80 N (the
thumb about 160 N, :attr:`HandSimulationConfig.grasp_tensions`);
``slack_tension`` 2 N is 2.5 % of a finger's, 0.07 mm of stretch of the
3e4 N/m tendon. On the rays that end slack the tension falls from tens of
newtons to nearly 0 within one step, so the extent barely depends on the
threshold. The controller's ``min_tension`` watches something else: the
motor's following error (``goal - measured``, rad), about 24 mrad in a
settled grasp at 80 N, i.e. roughly 0.3 mrad per newton; 2 N is about
0.6 mrad of following error.

What it costs: the grasp (about 3 s simulated), the settled Jacobian (six
holds of ``jacobian_hold``), then per ray one ``hold_time`` per step and six
``jacobian_hold`` per re-linearisation; ``ijpf sim reach`` prints the
simulated and wall-clock seconds of each object.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from ijpf_drake.core import reach as core_reach
from ijpf_drake.sim.grasp import BuildGraspedScene, FindMotorGoalPort, FixMotorGoal
from ijpf_drake.sim.pom import CalcPomPoseInCamera, CheckTagInView
from ijpf_drake.sim.scene import (
    MOTOR_GOAL_LOWER,
    MOTOR_GOAL_UPPER,
    CalcTendonTensions,
    HandSimulationConfig,
)


@dataclasses.dataclass(frozen=True)
class ReachOptions:
    """How :func:`MeasureReach` drives the rays (module docstring); lengths in mm,
    times in s, angles in rad, tension in N."""

    max_mm: float = 10.0
    step_mm: float = 0.5
    hold_time: float = 0.2
    jacobian_step: float = 0.02
    jacobian_hold: float = 0.2
    relinearise_mm: float = 5.0
    off_ray_mm: float = 1.0
    slack_tension: float = 2.0
    lost_mm: float = 5.0
    max_motor_step: float = 0.05
    stall_steps: int = 6
    plane: str = "xy"
    rays: tuple[str, ...] = ()  # () : every ray of core.reach.ray_directions(plane)


def CheckReachOptions(options: ReachOptions) -> ReachOptions:
    """``options`` if every value is usable, else ``ValueError`` naming the first bad one."""
    for name in ("max_mm", "step_mm", "hold_time", "jacobian_step", "jacobian_hold",
                 "relinearise_mm", "off_ray_mm", "lost_mm", "max_motor_step"):
        value = getattr(options, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number, got {value!r}")
    if not (math.isfinite(options.slack_tension) and options.slack_tension >= 0):
        raise ValueError(f"slack_tension must be >= 0 N, got {options.slack_tension!r}")
    if options.step_mm > options.max_mm:
        raise ValueError(f"step_mm {options.step_mm!r} must not exceed max_mm "
                         f"{options.max_mm!r}")
    if not (isinstance(options.stall_steps, int) and options.stall_steps >= 1):
        raise ValueError(f"stall_steps must be an integer >= 1, got {options.stall_steps!r}")
    if options.plane not in core_reach.PLANES:
        raise ValueError(f"plane must be one of {tuple(core_reach.PLANES)}, got "
                         f"{options.plane!r}")
    if options.rays:
        core_reach.check_ray_labels(options.rays, options.plane)
    return options


@dataclasses.dataclass
class RayReach:
    """One ray (module docstring): its label and unit ``direction`` (camera frame),
    ``extent_mm``, ``end_mm`` (the accepted POM offset, mm), ``stop_reason``
    (one of :data:`~ijpf_drake.core.reach.STOP_REASONS`), ``detail`` (what was
    measured when it stopped), ``steps`` taken, ``linearisations`` (besides the
    settled grasp's), and the state of the last accepted step:
    ``motor_goals_rad`` and ``tendon_tensions_n``."""

    ray: str
    direction: list[float]
    extent_mm: float
    end_mm: list[float]
    stop_reason: str
    detail: str
    steps: int
    linearisations: int
    motor_goals_rad: list[float]
    tendon_tensions_n: list[float]


@dataclasses.dataclass
class ReachMeasurement:
    """What :func:`MeasureReach` returns (units in the names).

    Attributes:
        object: the object's name; ``source`` its object file.
        settled_pom_mm: the settled POM position in the camera frame.
        motor_goals_rad: the goals that hold the settled grasp.
        motor_angles_rad: the measured motor angles there.
        motor_margin_lower_rad, motor_margin_upper_rad: goal minus the lower
            limit and upper limit minus goal, per motor.
        tendon_tensions_n: the tendons' tensions there.
        jacobian_mm_per_rad: the settled grasp's Jacobian (3 x 3).
        rays: one :class:`RayReach` per ray.
        box_min_mm, box_max_mm: :func:`ijpf_drake.core.reach.reach_box` of the
            axis rays (None unless all six were driven).
        options: the :class:`ReachOptions` used.
        sim_seconds: simulated time in all (grasp, rays, Jacobians).
        wall_seconds: wall-clock time of the whole measurement (a benchmark).
    """

    object: str
    source: str
    settled_pom_mm: list[float]
    motor_goals_rad: list[float]
    motor_angles_rad: list[float]
    motor_margin_lower_rad: list[float]
    motor_margin_upper_rad: list[float]
    tendon_tensions_n: list[float]
    jacobian_mm_per_rad: list[list[float]]
    rays: list[RayReach]
    box_min_mm: list[float] | None
    box_max_mm: list[float] | None
    options: ReachOptions
    sim_seconds: float
    wall_seconds: float

    @property
    def extents(self) -> dict[str, float]:
        """``{ray label: extent_mm}``."""
        return {ray.ray: ray.extent_mm for ray in self.rays}


class _Grasp:
    """The settled grasp and a way to read and branch it."""

    def __init__(self, config: HandSimulationConfig):
        grasped = BuildGraspedScene(config)
        self.scene, self.diagram = grasped.scene, grasped.diagram
        self.report = grasped.report
        self.simulator = grasped.simulator
        self.port = FindMotorGoalPort(grasped.simulator, grasped.scene)
        self.sim_seconds = float(grasped.simulator.get_context().get_time())

    def branch(self, context) -> Simulator:
        """A simulator on a copy of ``context``."""
        simulator = Simulator(self.diagram, context.Clone())
        simulator.Initialize()
        return simulator

    def hold(self, simulator: Simulator, goals, duration: float) -> None:
        context = simulator.get_mutable_context()
        FixMotorGoal(self.port, context, self.scene, np.asarray(goals, dtype=float))
        simulator.AdvanceTo(context.get_time() + duration)
        self.sim_seconds += duration

    def pom_mm(self, context) -> np.ndarray:
        return 1e3 * CalcPomPoseInCamera(self.scene, context)[:3]

    def tensions(self, context) -> np.ndarray:
        return CalcTendonTensions(self.scene, self.scene.plant.GetMyContextFromRoot(context))

    def motor_angles(self, context) -> np.ndarray:
        plant_context = self.scene.plant.GetMyContextFromRoot(context)
        return np.array([joint.get_angle(plant_context) for joint in self.scene.motor_joints])

    def jacobian(self, context, goals, *, step: float, hold: float) -> np.ndarray:
        """Central differences (mm/rad) of the POM over goals ``+/- step``, each held
        ``hold`` from a copy of ``context``; ``context`` itself is not advanced."""
        columns = []
        for motor in range(len(goals)):
            ends = {}
            for sign in (+1.0, -1.0):
                moved = np.array(goals, dtype=float)
                moved[motor] = np.clip(moved[motor] + sign * step, MOTOR_GOAL_LOWER[motor],
                                       MOTOR_GOAL_UPPER[motor])
                simulator = self.branch(context)
                self.hold(simulator, moved, hold)
                ends[sign] = (self.pom_mm(simulator.get_context()), moved[motor])
            (plus, up), (minus, down) = ends[+1.0], ends[-1.0]
            columns.append((plus - minus) / (up - down))
        return np.stack(columns, axis=1)


def DriveRay(grasp, label: str, direction, *, settled_context, goals0, pom0, jacobian0,
             options: ReachOptions, lower=MOTOR_GOAL_LOWER,
             upper=MOTOR_GOAL_UPPER) -> RayReach:
    """Drives one ray from a copy of the settled grasp (module docstring).

    Args:
        grasp: the plant, with the methods ``branch(context)`` (a simulator on a
            copy of ``context``: ``get_mutable_context()``), ``hold(simulator,
            goals, seconds)``, ``pom_mm(context)`` (the POM position, mm),
            ``tensions(context)`` (N) and ``jacobian(context, goals, step=, hold=)``
            (mm/rad, ``context`` left as it is); the simulated grasp's, or a
            model's in a test.
        label, direction: the ray (a unit vector in the POM's frame).
        settled_context: where the ray starts.
        goals0, pom0, jacobian0: the goals (rad), the POM (mm) and the Jacobian
            (mm/rad) there.
        options: how to drive it.
        lower, upper: the motor goal limits (rad).
    """
    simulator = grasp.branch(settled_context)
    context = simulator.get_mutable_context()
    direction = np.asarray(direction, dtype=float)
    pom0 = np.asarray(pom0, dtype=float)
    goals = np.array(goals0, dtype=float)
    jacobian = np.array(jacobian0, dtype=float)
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    progress, last_linearised = 0.0, 0.0
    end = np.zeros(3)
    accepted_goals, accepted_tensions = goals.copy(), grasp.tensions(context)
    steps = linearisations = stalls = 0

    def relinearise() -> None:
        nonlocal jacobian, linearisations, last_linearised
        jacobian = grasp.jacobian(context, goals, step=options.jacobian_step,
                                  hold=options.jacobian_hold)
        linearisations += 1
        last_linearised = progress

    reason, detail = "", ""
    pom = grasp.pom_mm(context)
    off, excursion = 0.0, False
    while not reason:
        # Off the ray by more than half the tolerance: step back onto it first.
        ahead = 0.0 if off > 0.5 * options.off_ray_mm else options.step_mm
        target = pom0 + min(progress + ahead, options.max_mm) * direction
        command = np.linalg.pinv(jacobian) @ (target - pom)  # rad/mm times mm
        largest = float(np.max(np.abs(command)))
        if largest > options.max_motor_step:
            command = command * (options.max_motor_step / largest)
        new_goals = goals + command
        if np.any(new_goals < lower) or np.any(new_goals > upper):
            motor = int(np.argmax(np.maximum(lower - new_goals, new_goals - upper)))
            reason = "motor_limit"
            detail = (f"motor {motor} goal {new_goals[motor]:.3f} rad outside "
                      f"[{lower[motor]:.3f}, {upper[motor]:.3f}] at {progress:.2f} mm")
            break
        goals = new_goals
        grasp.hold(simulator, goals, options.hold_time)
        steps += 1
        pom = grasp.pom_mm(context)
        tensions = grasp.tensions(context)
        offset = pom - pom0
        along = float(offset @ direction)
        off = float(np.linalg.norm(offset - along * direction))
        miss = float(np.linalg.norm(pom - target))
        if not (np.all(np.isfinite(pom)) and miss <= options.lost_mm):
            reason, detail = "object_lost", f"POM {miss:.2f} mm from its target"
            break
        if float(np.min(tensions)) < options.slack_tension:
            tendon = int(np.argmin(tensions))
            reason = "tendon_slack"
            detail = (f"tendon {tendon} at {tensions[tendon]:.2f} N at {along:.2f} mm "
                      f"(threshold {options.slack_tension:g} N)")
            break
        near_end = along >= options.max_mm - 0.25 * options.step_mm
        if off <= options.off_ray_mm and (along > progress + 0.25 * options.step_mm
                                          or (near_end and along > progress)):
            progress, end, stalls, excursion = along, offset, 0, False
            accepted_goals, accepted_tensions = goals.copy(), tensions
        else:
            stalls += 1
            if stalls >= options.stall_steps:
                if off > options.off_ray_mm:
                    reason = "off_ray"
                    detail = (f"POM {off:.2f} mm off the ray at {along:.2f} mm, no progress "
                              f"in {stalls} steps")
                else:
                    reason = "no_progress"
                    detail = f"{stalls} steps without progress at {along:.2f} mm"
                break
            # Re-linearise once per excursion off the ray, else once per stall.
            if off > options.off_ray_mm and not excursion:
                excursion = True
                relinearise()
                continue
            if stalls == 2 and not excursion:
                relinearise()
                continue
        if progress >= options.max_mm - 0.25 * options.step_mm:
            reason, detail = "max_distance", f"{progress:.2f} mm"
            break
        if progress - last_linearised >= options.relinearise_mm:
            relinearise()
    return RayReach(ray=label, direction=direction.tolist(),
                    extent_mm=float(min(progress, options.max_mm)),
                    end_mm=np.asarray(end, dtype=float).tolist(), stop_reason=reason,
                    detail=detail, steps=steps, linearisations=linearisations,
                    motor_goals_rad=accepted_goals.tolist(),
                    tendon_tensions_n=np.asarray(accepted_tensions).tolist())


def MeasureReach(object_name: str, *, config: HandSimulationConfig | None = None,
                 options: ReachOptions | None = None, progress=None) -> ReachMeasurement:
    """The reach of ``object_name``'s settled grasp (module docstring).

    Args:
        object_name: a catalogue name or an object file (``.yaml``).
        config: the plant (``ijpf sim`` plant options; its ``object_name`` is
            replaced); the defaults when None.
        options: how the rays are driven; the defaults when None.
        progress: called with each ray's label before it is driven (or None).

    Raises:
        ValueError: bad options or object; the tag not in view at the settled grasp
            (:class:`ijpf_drake.sim.pom.TagNotInViewError`).
        RuntimeError: the hand did not close on the object.
    """
    options = CheckReachOptions(options or ReachOptions())
    config = dataclasses.replace(config or HandSimulationConfig(), object_name=object_name,
                                 camera_enabled=True)
    started = time.perf_counter()
    grasp = _Grasp(config)
    settled = grasp.simulator.get_context()
    CheckTagInView(grasp.scene, settled)
    if not grasp.report.closed:
        raise RuntimeError(f"the hand did not close on {object_name!r} (tendon tensions "
                           f"{grasp.report.tendon_tensions!r} N)")
    goals0 = np.asarray(grasp.report.motor_goals, dtype=float)
    pom0 = grasp.pom_mm(settled)
    jacobian0 = grasp.jacobian(settled, goals0, step=options.jacobian_step,
                               hold=options.jacobian_hold)
    directions = core_reach.ray_directions(options.plane)
    labels = list(options.rays) or list(directions)
    rays = []
    for label in labels:
        if progress is not None:
            progress(label)
        rays.append(DriveRay(grasp, label, directions[label], settled_context=settled,
                               goals0=goals0, pom0=pom0, jacobian0=jacobian0, options=options))
    extents = {ray.ray: ray.extent_mm for ray in rays}
    if all(label in extents for label in core_reach.AXIS_RAYS):
        box_min, box_max = (side.tolist() for side in core_reach.reach_box(extents))
    else:
        box_min = box_max = None
    return ReachMeasurement(
        object=grasp.scene.object_spec.name,
        source=str(grasp.scene.object_spec.source),
        settled_pom_mm=pom0.tolist(),
        motor_goals_rad=goals0.tolist(),
        motor_angles_rad=grasp.motor_angles(settled).tolist(),
        motor_margin_lower_rad=(goals0 - MOTOR_GOAL_LOWER).tolist(),
        motor_margin_upper_rad=(MOTOR_GOAL_UPPER - goals0).tolist(),
        tendon_tensions_n=grasp.tensions(settled).tolist(),
        jacobian_mm_per_rad=jacobian0.tolist(),
        rays=rays, box_min_mm=box_min, box_max_mm=box_max, options=options,
        sim_seconds=grasp.sim_seconds, wall_seconds=time.perf_counter() - started)
