"""Ground truth: the inverse Jacobian measured in the full contact simulation.

Recommended use::

    from ijpf_drake.prior_sampling.dynamic import (
        DynamicGrasp, DynamicSamplerConfig, measure_dynamic_jacobian, random_grasps)

    grasp = DynamicGrasp(object_name="white_cuboid", tension_scale=1.0)
    measurement = measure_dynamic_jacobian(grasp, config=DynamicSamplerConfig())
    measurement.jacobian            # (6, 3): d pose_delta / d motor goal
    measurement.inverse("position") # (3, 3) pinv of the position rows

What :func:`measure_dynamic_jacobian` does, on the scene of
:func:`ijpf_drake.sim.scene.AddModelOScene` (camera off):

1. :func:`ijpf_drake.sim.grasp.AcquireGrasp` with the scene's grasp tensions
   scaled by the grasp's factor, and its closing speed;
2. the exploratory motor moves (``DynamicGrasp.exploration``: goal offsets
   applied one after the other, each followed by ``exploration_settle_time``),
   which carry the object to another configuration, as the self-identification
   moves do;
3. for each motor: goal ``+h``, settle, sample the POM; ``-h``, settle,
   sample; back to the base goals, settle, sample. The POM is recorded as
   :func:`ijpf_drake.core.pose.pose_delta` from the base pose sampled before
   the motor's moves. Whatever the grasp creeps between the two base samples
   is removed as a linear drift in time, and the column is the central
   difference ``(y(+h) - y(-h) - drift (t(+h) - t(-h))) / (2 h)``.

The step ``h`` (``DynamicSamplerConfig.perturbation``) defaults to 5 mrad,
not the paper's 0.25 mrad: in the contact simulation a 0.25 mrad move moves
the POM by a few micrometres, the size of the contact's creep over a settling
time, so the larger step measures the same derivative with far less noise
(the quasi-static prior is insensitive to the step, see the tests).

:func:`random_grasps` draws a reproducible variety of grasps: the object
cycles through the eight objects, the grasp tension and closing speed are
uniform in ranges, and up to three random exploratory moves follow. (The
scene places each object at its fixed start pose, so the initial offset of the
object within the fingers is varied through the grasp tension and the
exploratory moves, not directly.)
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ijpf_drake.core.pose import pose_delta, task_space_dimension


@dataclasses.dataclass(frozen=True)
class DynamicGrasp:
    """One simulated grasp to measure.

    Args:
        object_name: one of :data:`ijpf_drake.sim.objects.OBJECT_NAMES`.
        tension_scale: the grasp tensions are the scene's default ones
            (``HandSimulationConfig``) times this factor.
        close_speed: goal ramp speed while closing (rad/s).
        exploration: motor goal offsets (rad), each a 3-tuple
            ``[right, left, thumb]``, applied in turn after the grasp.
    """

    object_name: str
    tension_scale: float = 1.0
    close_speed: float = 2.0
    exploration: tuple = ()

    def __post_init__(self) -> None:
        from ijpf_drake.sim.objects import OBJECT_NAMES

        if self.object_name not in OBJECT_NAMES:
            raise ValueError(
                f"unknown object {self.object_name!r}; expected one of {list(OBJECT_NAMES)!r}")
        if not self.tension_scale > 0.0:
            raise ValueError(f"tension_scale must be > 0, got {self.tension_scale!r}")
        if not self.close_speed > 0.0:
            raise ValueError(f"close_speed must be > 0 (rad/s), got {self.close_speed!r}")
        moves = tuple(tuple(float(value) for value in move) for move in self.exploration)
        if any(len(move) != 3 for move in moves):
            raise ValueError(
                f"exploration must be 3-vectors of motor offsets (rad), got {self.exploration!r}")
        object.__setattr__(self, "exploration", moves)


@dataclasses.dataclass(frozen=True)
class DynamicSamplerConfig:
    """How the Jacobian is measured in simulation.

    Args:
        perturbation: the motor step h (rad, > 0).
        settle_time: simulated time after each step before the POM is sampled (s).
        exploration_settle_time: simulated time after each exploratory move (s).
        time_step: the plant's step (s); None keeps the scene's default.
        pad_stiction: measure with the stiction contact model
            (``HandSimulationConfig.pad_stiction``; default on, as the
            scene's).
    """

    perturbation: float = 0.005
    settle_time: float = 0.3
    exploration_settle_time: float = 0.5
    time_step: float | None = None
    pad_stiction: bool = True

    def __post_init__(self) -> None:
        from ijpf_drake.prior_sampling.quasi_static_jacobians import check_perturbation

        check_perturbation(self.perturbation)
        if not self.settle_time > 0.0:
            raise ValueError(f"settle_time must be > 0 (s), got {self.settle_time!r}")
        if not self.exploration_settle_time > 0.0:
            raise ValueError(
                f"exploration_settle_time must be > 0 (s), got {self.exploration_settle_time!r}")
        if self.time_step is not None and not self.time_step > 0.0:
            raise ValueError(f"time_step must be > 0 (s) or None, got {self.time_step!r}")


@dataclasses.dataclass
class DynamicMeasurement:
    """A measured Jacobian.

    Args:
        grasp: what was simulated.
        jacobian: ``(6, 3)`` d pose_delta / d motor goal (m/rad, rad/rad).
        pom_pose: the base POM pose in the camera frame (7-vector).
        motor_goals: the base goals (rad).
        tendon_tensions: the grasp's tensions after the grasp (N).
        joint_angles: ``(3, 2)`` finger joint angles at the base (rad).
        drift: ``(6,)`` the largest removed drift rate (per s).
        closed: the grasp reached its tension on every finger.
        held: the object was still between the fingers at the end.
    """

    grasp: DynamicGrasp
    jacobian: np.ndarray
    pom_pose: np.ndarray
    motor_goals: np.ndarray
    tendon_tensions: np.ndarray
    joint_angles: np.ndarray
    drift: np.ndarray
    closed: bool
    held: bool

    def inverse(self, task_space: str) -> np.ndarray:
        """``pinv`` of the rows of ``task_space``: ``(3, d)``."""
        return np.linalg.pinv(self.jacobian[:task_space_dimension(task_space)])


def measure_dynamic_jacobian(grasp: DynamicGrasp, *,
                             config: DynamicSamplerConfig) -> DynamicMeasurement:
    """Grasps, explores, and measures the Jacobian by central differences (module doc)."""
    from ijpf_drake.sim import (
        MOTOR_GOAL_LOWER,
        MOTOR_GOAL_UPPER,
        BuildGraspedScene,
        CalcPomPoseInCamera,
        HandSimulationConfig,
    )

    settings = {"object_name": grasp.object_name, "camera_enabled": False,
                "close_speed": grasp.close_speed, "pad_stiction": config.pad_stiction}
    defaults = HandSimulationConfig()
    # The scene's grasp tension field(s), scaled (it follows the scene's tuning).
    for name in ("grasp_tensions", "grasp_tension"):
        if hasattr(defaults, name):
            settings[name] = (np.asarray(getattr(defaults, name), dtype=float)
                              * grasp.tension_scale).tolist()
    if config.time_step is not None:
        settings["time_step"] = config.time_step
    simulation = HandSimulationConfig(**settings)
    grasped = BuildGraspedScene(simulation)
    scene, diagram, simulator, report = (grasped.scene, grasped.diagram, grasped.simulator,
                                         grasped.report)
    context = simulator.get_mutable_context()
    port = diagram.GetInputPort("hand.position")
    plant_context = scene.plant.GetMyContextFromRoot(context)

    def command(goals: np.ndarray, duration: float) -> np.ndarray:
        port.FixValue(context, goals)
        simulator.AdvanceTo(context.get_time() + duration)
        return CalcPomPoseInCamera(scene, context)

    goals = np.array(report.motor_goals, dtype=float)
    for move in grasp.exploration:
        goals = np.clip(goals + np.asarray(move), MOTOR_GOAL_LOWER + config.perturbation,
                        MOTOR_GOAL_UPPER - config.perturbation)
        command(goals, config.exploration_settle_time)
    base_pose = command(goals, config.settle_time)
    joint_angles = np.array([[joint.get_angle(plant_context) for joint in scene.finger_joints[name]]
                             for name in scene.finger_joints])
    h = config.perturbation
    jacobian = np.empty((6, 3))
    drift = np.zeros(6)
    for motor in range(3):
        start = context.get_time()
        reference = CalcPomPoseInCamera(scene, context)
        samples = []
        for offset in (h, -h, 0.0):
            step = goals.copy()
            step[motor] += offset
            pose = command(step, config.settle_time)
            samples.append((context.get_time() - start,
                            pose_delta(reference, pose, task_space="pose")))
        (t_plus, y_plus), (t_minus, y_minus), (t_back, y_back) = samples
        rate = y_back / t_back
        jacobian[:, motor] = (y_plus - y_minus - rate * (t_plus - t_minus)) / (2.0 * h)
        drift = np.where(np.abs(rate) > np.abs(drift), rate, drift)
    final = CalcPomPoseInCamera(scene, context)
    held = bool(np.linalg.norm(final[:3] - base_pose[:3]) < 0.01)
    return DynamicMeasurement(
        grasp=grasp, jacobian=jacobian, pom_pose=base_pose, motor_goals=goals,
        tendon_tensions=np.asarray(report.tendon_tensions), joint_angles=joint_angles,
        drift=drift, closed=bool(report.closed), held=held)


def random_grasps(n: int, *, seed: int, tension_scale_range=(0.6, 1.4),
                  close_speed_range=(1.0, 3.0), max_explorations: int = 3,
                  exploration_scale: float = 0.08,
                  objects: tuple[str, ...] | None = None) -> list[DynamicGrasp]:
    """``n`` reproducible grasps over the eight objects (see the module doc).

    Args:
        n: how many (>= 1); grasp ``i`` of the sequence uses object ``i mod 8``.
        seed: the root seed; grasp ``i`` draws from ``SeedSequence(seed, spawn_key=(i,))``.
        tension_scale_range, close_speed_range: uniform ranges (-, rad/s).
        max_explorations: up to this many exploratory moves (uniform count 0..max).
        exploration_scale: each move's offsets are uniform in +/- this (rad).
        objects: only grasps of these objects: the first ``n`` of the same
            sequence whose object is one of them (so they are the grasps the
            whole sequence holds of those objects; None: every object).
    """
    from ijpf_drake.sim.objects import OBJECT_NAMES

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if objects is None:
        indices = range(n)
    else:
        objects = tuple(objects)
        unknown = [name for name in objects if name not in OBJECT_NAMES]
        if not objects or unknown:
            raise ValueError(f"objects must name one or more of {list(OBJECT_NAMES)}, "
                             f"got {list(objects)!r}")
        wanted = [i for i, name in enumerate(OBJECT_NAMES) if name in objects]
        per_cycle = len(wanted)
        indices = [len(OBJECT_NAMES) * (k // per_cycle) + wanted[k % per_cycle]
                   for k in range(n)]
    grasps = []
    for index in indices:
        rng = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(index,)))
        count = int(rng.integers(0, max_explorations + 1))
        grasps.append(DynamicGrasp(
            object_name=OBJECT_NAMES[index % len(OBJECT_NAMES)],
            tension_scale=float(rng.uniform(*tension_scale_range)),
            close_speed=float(rng.uniform(*close_speed_range)),
            exploration=tuple(tuple(rng.uniform(-exploration_scale, exploration_scale, 3))
                              for _ in range(count))))
    return grasps
