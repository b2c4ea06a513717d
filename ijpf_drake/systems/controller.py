"""The inverse-Jacobian controller (the paper's Algorithm 2) as a Drake LeafSystem.

Until self-identification reports convergence the controller passes the
exploration goals through unchanged (it is also the command selector of the
Diagram). From then on, every control period it samples the POM, computes the
task-space error to the current waypoint and adds ``u = J+ @ error`` (Eq. 10),
scaled down so that no motor moves more than ``max_step`` in one step, to its
motor goals. A waypoint counts as reached when, after at least one step
towards it, the position error is below ``tolerance`` (1 mm in the paper); the
controller then moves on to the next one and reports ``done`` after the last.
With ``relaxed_tolerance`` set, a waypoint still not within ``tolerance``
after ``relaxed_after`` steps counts as reached once the error is below
``relaxed_tolerance`` (so a tight tolerance is tried first and the paper's 1
mm accepted when the grasp cannot do better); such a waypoint is marked
``relaxed`` in its :class:`WaypointResult`.

A tendon can only pull. When a motor is loosened until its tendon goes slack
the finger stops pushing on the object, that motor's moves do nothing until
it is wound back past the slack, and the grasp rests on two fingers (the
runs that lose their way in the writing experiment all do this). With
``min_tension`` set, the controller reads ``hand.position_measured`` and
treats a motor whose following error ``goal - measured`` (a position servo's
lag under the tendon's pull, rad) is below ``min_tension`` as being at a
lower limit for that step: it is not loosened further and the other motors
take over (as at any other limit, see
:func:`ijpf_drake.core.control.limited_command`). The count of
such steps is :attr:`ControllerState.tension_holds`.

A fault stops it: when the POM is farther than ``max_error`` from the current
waypoint (the object slipped or was dropped, or the estimate drives it away),
the controller holds its motor goals where they are, records the reason in
:attr:`ControllerState.fault`, logs it, and reports ``done`` (the path is then
not completed).

With ``refine: none`` the estimate stays as self-identification left it:
Algorithm 2 as printed. With ``refine`` set to one of the baseline
estimators of :mod:`ijpf_drake.core.estimators` (``"rls"``, the default of
:class:`~ijpf_drake.scenario.ControllerConfig` without the tempered filter,
``"kalman"`` or ``"broyden"``), every
control step also refines it from the move it just made: the estimator,
started from ``pinv(J+)``, fits the forward Jacobian ``chi_delta = J u``
(the exact motor move is the regressor and the noisy POM move the target, so
the noise does not shrink the estimate as it does when ``u`` is regressed on
``chi_delta``), and the next step uses ``pinv(J)``. A step whose POM move
misses the prediction by more than ``refine_max_innovation`` (a slip, a
contact that changed) is left out. This tracks a Jacobian that changes along
a path of several millimetres (the paper's closing remark: the filter is
fast enough to update itself as the system changes).

With ``refine: particle_filter`` (the default of a scenario that identifies
with the tempered filter) it is the identifying filter itself that
keeps learning: the controller copies the self-identification system's
posterior (``ijpf.posterior``, the tempered filter, ``filter.variant:
tempered``) when control starts, and before each step's move is folded in
it forgets the moves before by ``refine_options.forgetting`` (0.9 by
default: a memory of about ten moves,
:meth:`~ijpf_drake.core.tempered_filter.TemperedInverseJacobianFilter.forget`),
the transition of a Jacobian that drifts along the path; the same innovation
gate leaves out steps that miss the prediction. A control step's POM move is
the difference of two single POM samples, noisier than the averaged poses of
exploration the filter's ``chi_noise`` describes; it is folded in as a move of
that noise all the same (``refine_options.weight``, 1 by default, raises its
likelihood to a power: about ``1 / k`` would weigh it by its noise with ``k``
exploration samples, and then the refinement lags behind the simulated hand).

Re-identification (``reidentify.after`` > 0, with ``refine: particle_filter``,
where it is on by default after 2 failed steps;
:class:`~ijpf_drake.scenario.ReidentificationConfig`). A grasp can change in
the middle of a path (a push shifts the object, a tendon stretches) by more
than the refinement follows. A control step *fails* when the POM move it
made is outside the filter's posterior predictive (its statistic, about
chi-square with d degrees of freedom, above the ``reidentify.quantile`` of
that distribution, or outside the innovation gate) or when the error to the
waypoint grew by more than ``tolerance``. After ``reidentify.after`` failed
steps in a row the controller holds the path: it discounts the posterior's
evidence by ``reidentify.broaden`` (the filter's ``forget``) and makes
``reidentify.moves`` exploratory moves, each move out (the most informative
of 32 within ``reidentify.amplitude`` and the motor limits,
:func:`~ijpf_drake.core.exploration.choose_move`) followed by the move back,
a period apart, each POM move between two poses of ``reidentify.samples``
(10) averaged POM samples, folding every one into the filter without the
gate; it then takes
the filter's estimate and resumes the waypoint it was on (its step count
starts again). The moves are :class:`ControlStep` records of ``kind``
``"explore"``; each re-identification is recorded
(:attr:`ControllerState.re_identifications`: start and end time, waypoint,
failed steps and what failed them, ``reasons``, a count per ``"gate"``,
``"growth"`` and ``"predictive"``; moves folded in; at most
``reidentify.max_count`` per run). A
dropped object is still the ``max_error`` fault.

Waypoints are offsets (m, camera frame) from the POM position at the moment
control starts, so that a path is written around wherever the grasp settled.
With the ``pose`` task space the orientation target is the orientation at
that moment (the object keeps its attitude while the POM writes).

Every control step is recorded in the Context (:class:`ControlStep`), so the
per-step and per-waypoint errors of the paper's Tables can be computed from
the final context (see :mod:`ijpf_drake.core.metrics`).
"""

from __future__ import annotations

import copy
import dataclasses
import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ijpf_drake.core.control import AT_LIMIT, damped_inverse_jacobian, limited_command
from ijpf_drake.core.convergence import chi_square_quantile
from ijpf_drake.core.estimators import ESTIMATORS, InverseJacobianEstimator
from ijpf_drake.core.exploration import draw_move, keep_within
from ijpf_drake.core.pose import pose_delta, task_space_dimension
from ijpf_drake.core.seeds import derive_rng
from ijpf_drake.scenario import ControllerConfig, ResolveControllerConfig
from ijpf_drake.systems._records import deepcopy_sharing_records, read_only
from ijpf_drake.systems.particle_filter import Phase, _check_limits, collect_average

_logger = logging.getLogger(__name__)


REFINE_DEFAULTS: dict[str, dict[str, float]] = {
    "rls": dict(forgetting=0.9, initial_covariance=1.0, max_covariance=10.0),
    "kalman": dict(measurement_noise=3e-4),
    "particle_filter": dict(forgetting=0.9),
}
"""Options of the refining estimator that ``refine_options`` are merged over.

For ``"rls"`` (regressor: a motor move, at most ``max_step`` = 0.05 rad per
motor, ``|u|^2`` about 0.005 rad^2 for a typical step): ``initial_covariance``
1 rad^-2 weighs the identified estimate like a couple of hundred steps at
first, so the first steps barely move it; forgetting 0.9 then lets ``P``
grow by 1/0.9 a step until, after about 20 steps, it meets the bound of 10
rad^-2, which is below the steady state ``(1 - 0.9) / 0.005`` = 20 of a
direction the moves excite. From there the update has a constant gain of
about ``10 * 0.005`` = 5 % of a step's innovation (a memory of about 20
steps) in every direction, with no windup. Chosen on the writing
experiments: a faster refinement (``initial_covariance`` 10 and bound 100, a
memory of about ten steps) followed the moves of a grasp pushed to its edge
and lost the white cuboid's square even from its true inverse Jacobian. ``"kalman"`` needs ``initial_std`` (m/rad).
"""


class PosteriorRefiner:
    """The identifying filter, kept learning during control (``refine: particle_filter``).

    The refiner interface of the controller (``estimate()`` the forward Jacobian,
    ``update(chi_delta, u)``) over a copy of the self-identification system's
    filter: each update forgets the moves before by ``forgetting`` and folds in
    the control step's move, its likelihood raised to ``weight`` (1: a move of
    the filter's own noise model).
    """

    def __init__(self, posterior, *, forgetting: float = 0.9, weight: float = 1.0):
        if not callable(getattr(posterior, "forget", None)):
            raise ValueError(
                f"controller.refine 'particle_filter' needs a filter that can forget "
                f"(filter.variant 'tempered', TemperedInverseJacobianFilter); the "
                f"self-identification's estimator is {type(posterior).__name__}")
        if isinstance(forgetting, bool) or not (0.0 < forgetting <= 1.0):
            raise ValueError(f"refine_options.forgetting must be a number in (0, 1], got "
                             f"{forgetting!r}")
        self._filter = copy.deepcopy(posterior)
        self._forgetting = float(forgetting)
        if isinstance(weight, bool) or not (0.0 < weight <= 1.0):
            raise ValueError(f"refine_options.weight must be a number in (0, 1], got "
                             f"{weight!r}")
        self._weight = float(weight)

    @property
    def posterior(self):
        """The filter being updated."""
        return self._filter

    def estimate(self) -> np.ndarray:
        """The forward Jacobian ``(d, m)`` of the filter's estimate."""
        return np.linalg.pinv(self._filter.estimate())

    def update(self, chi_delta, u) -> None:
        self._filter.forget(self._forgetting)
        self._filter.update(np.asarray(u, dtype=float), np.asarray(chi_delta, dtype=float),
                            weight=self._weight)

    def predictive_statistic(self, u, chi_delta, *, extra_variance=0.0) -> float:
        """``(chi - mean)^T cov^-1 (chi - mean)`` of the POM move ``chi_delta`` of ``u``
        under the filter's posterior predictive, its covariance plus ``extra_variance``
        on the diagonal (about chi-square with d degrees of freedom when the filter is
        right)."""
        mean, cov = self._filter.predictive(np.asarray(u, dtype=float))
        cov = cov + np.diag(np.broadcast_to(extra_variance, mean.shape))
        miss = np.asarray(chi_delta, dtype=float) - mean
        return float(miss @ np.linalg.solve(cov, miss))


def _check_reidentify(config, refine: str):
    """``config`` (a ReidentificationConfig) checked; raises ValueError in one line."""
    after = config.after
    if isinstance(after, bool) or not isinstance(after, int) or after < 0:
        raise ValueError(f"reidentify.after must be an integer >= 0 (0: off), got {after!r}")
    if after and refine != "particle_filter":
        raise ValueError(f"reidentify.after {after!r} needs refine 'particle_filter' (the "
                         f"filter that re-explores), got refine {refine!r}")
    if not (0.5 < config.quantile <= 1.0):
        raise ValueError(f"reidentify.quantile must be in (0.5, 1] (1: no predictive check), "
                         f"got {config.quantile!r}")
    if not (0.0 < config.broaden <= 1.0):
        raise ValueError(f"reidentify.broaden must be in (0, 1], got {config.broaden!r}")
    if isinstance(config.moves, bool) or not isinstance(config.moves, int) or (
            config.moves < 2 or config.moves % 2):
        raise ValueError(f"reidentify.moves must be an even integer >= 2, got "
                         f"{config.moves!r}")
    if not (np.isfinite(config.amplitude) and config.amplitude > 0):
        raise ValueError(f"reidentify.amplitude must be a positive number of radians, got "
                         f"{config.amplitude!r}")
    if isinstance(config.max_count, bool) or not isinstance(config.max_count, int) or (
            config.max_count < 1):
        raise ValueError(f"reidentify.max_count must be an integer >= 1, got "
                         f"{config.max_count!r}")
    if isinstance(config.samples, bool) or not isinstance(config.samples, int) or (
            config.samples < 1):
        raise ValueError(f"reidentify.samples must be an integer >= 1, got {config.samples!r}")
    return config


@dataclasses.dataclass(frozen=True)
class ControlStep:
    """One control step: when, towards which waypoint, from where, what was sent."""

    time: float
    waypoint_index: int
    target: np.ndarray  # (3,) absolute waypoint position, m
    position: np.ndarray  # (3,) POM position when the step was computed, m
    command: np.ndarray  # (m,) motor delta sent, rad
    saturated: bool
    pose: np.ndarray | None = None  # (7,) the whole POM pose the step was computed from
    kind: str = "control"  # or "explore": a move of a re-identification
    inverse_jacobian: np.ndarray | None = None  # (m, d) the estimate the step was made with
    # The posterior-predictive statistic of the previous step's POM move (refine
    # particle_filter; NaN otherwise or when the move was too small to use).
    predictive: float = float("nan")

    def __post_init__(self):
        for name in ("target", "position", "command", "pose", "inverse_jacobian"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, read_only(getattr(self, name)))


@dataclasses.dataclass(frozen=True)
class WaypointResult:
    """A waypoint reached: the residual error when it was declared reached.

    Its arrays, like :class:`ControlStep`'s, are read-only copies of what it
    was made from.
    """

    time: float
    waypoint_index: int
    error: np.ndarray  # (3,) target - position, m
    steps: int
    relaxed: bool = False  # reached within relaxed_tolerance, not tolerance

    def __post_init__(self):
        object.__setattr__(self, "error", read_only(self.error))


@dataclasses.dataclass
class ControllerState:
    phase: Phase
    goals: np.ndarray | None = None
    anchor: np.ndarray | None = None  # pose (7,) when control started
    inverse_jacobian: np.ndarray | None = None  # (m, d): the estimate when control started
    refiner: InverseJacobianEstimator | None = None  # refines it from the control steps
    refinements: int = 0
    refinements_rejected: int = 0  # steps the innovation gate left out
    waypoint_index: int = 0
    steps_on_waypoint: int = 0
    next_step_time: float = 0.0
    clipped_goals: int = 0
    tension_holds: int = 0  # steps in which a slack tendon's motor was held (min_tension)
    failures: int = 0  # control steps in a row the estimate failed (reidentify.after)
    failure_reasons: dict = dataclasses.field(default_factory=dict)  # of those steps, by kind
    last_error: float = float("nan")  # error to the waypoint at the previous step (m)
    last_predictive: float = float("nan")
    last_rejected: bool = False  # the innovation gate left the last step's move out
    reidentifying: dict | None = None  # the re-identification under way
    re_identifications: list = dataclasses.field(default_factory=list)  # finished ones
    rng: np.random.Generator | None = None  # the re-identification's moves
    fault: str | None = None  # why control stopped early (see max_error)
    steps: list = dataclasses.field(default_factory=list)  # ControlStep records
    waypoints: list = dataclasses.field(default_factory=list)  # WaypointResult records

    def __deepcopy__(self, memo):
        return deepcopy_sharing_records(self, memo, ("steps", "waypoints"))


class InverseJacobianController(LeafSystem):
    """Moves the POM through waypoints with the identified inverse Jacobian.

    .. pydrake_system::

        name: InverseJacobianController
        input_ports:
        - pom.pose
        - pom.valid
        - ijpf.inverse_jacobian
        - ijpf.converged
        - ijpf.motor_goals
        - hand.position_measured
        - ijpf.posterior (only with ``refine: particle_filter``)
        output_ports:
        - controller.motor_goals
        - controller.waypoint_index
        - controller.target
        - controller.done
        - controller.phase

    ``controller.motor_goals`` are the goals for ``hand.position``: the
    exploration goals until ``ijpf.converged``, then the controller's own.
    ``controller.target`` is the current waypoint (absolute, camera frame; NaN
    before control starts); ``controller.phase`` is a :class:`Phase` value.

    Args:
        waypoints: (k, 3) offsets of the path from the POM position at the
            start of control (m).
        task_space: ``"position"`` or ``"pose"``; must match the estimate.
        n_motors: number of motors m.
        motor_lower, motor_upper: goal limits (rad); goals never leave them
            (a clipped goal is logged and counted).
        config: the :class:`~ijpf_drake.scenario.ControllerConfig` (the
            scenario's ``controller``, resolved for it by
            :func:`~ijpf_drake.scenario.ResolvedControllerConfig`; its defaults
            when None). A ``refine`` or ``reidentify.after`` left None resolves
            as for a run without the tempered filter: ``"rls"``, and off.

    The fields of ``config``:

        tolerance: a waypoint is reached below this position error (m).
        relaxed_tolerance, relaxed_after: after ``relaxed_after`` steps on a
            waypoint it is reached below ``relaxed_tolerance`` (m) too; NaN
            never relaxes.
        max_step: largest motor move of one step (rad); a larger command is
            scaled down along its direction.
        period: time between control steps (s): one move and its settling.
        max_steps_per_waypoint: steps after which a waypoint is abandoned
            (logged; the run then reports it as not reached).
        max_error: position error (m) beyond which control stops with a
            fault and holds the goals (see the module doc); ``inf`` never.
        at_limit: ``"redistribute"`` (the other motors take over from one at
            its limit) or ``"clip"`` (the goal is only clipped); see
            :func:`ijpf_drake.core.control.limited_command`.
        refine: ``"none"`` (the estimate is kept), the name of a
            :data:`~ijpf_drake.core.estimators.ESTIMATORS` entry that refines
            it from each control step, or ``"particle_filter"`` (the
            identifying filter keeps learning; see the module doc).
        refine_options: keyword arguments of that estimator, merged over
            :data:`REFINE_DEFAULTS` (for ``"rls"``: ``forgetting``,
            ``initial_covariance`` and ``max_covariance`` in rad^-2;
            ``"particle_filter"``: ``forgetting`` per step, in (0, 1];
            ``"kalman"``: ``initial_std``, ``process_noise`` in m/rad,
            ``measurement_noise`` in m).
        refine_min_move: a step whose POM moved by at most this (m) is left
            out of the refinement.
        refine_max_innovation: a step whose POM move differs from the
            estimate's prediction by more than this (m) is left out too (an
            innovation gate against slips and contact changes).
        min_tension: a motor whose following error (goal minus
            ``hand.position_measured``, rad) is below this is not loosened
            (see the module doc); 0 never reads the measured angles.
        reidentify: when and how to re-identify a grasp that changed (see the
            module doc; ``after`` 0 is off).
        damping: the steps use
            :func:`~ijpf_drake.core.control.damped_inverse_jacobian` of the
            estimate with this damping (m/rad for position, >= 0; 0 is the
            paper's plain ``J+``).

    ``random_seed`` seeds the re-identification's moves (the
    ``"reidentification"`` stream of :mod:`ijpf_drake.core.seeds`).
    ``step_noise`` (d,) is the std of a control step's POM-move noise per entry
    (one POM sample before the step and one after; the filter's own noise
    model is that of the averaged exploration samples), added to the
    posterior predictive that tells a failed step; zeros when None.
    """

    def __init__(
        self,
        *,
        waypoints,
        task_space: str = "position",
        n_motors: int = 3,
        motor_lower,
        motor_upper,
        config: ControllerConfig | None = None,
        random_seed: int = 0,
        step_noise=None,
    ):
        super().__init__()
        config = ControllerConfig() if config is None else config
        if not isinstance(config, ControllerConfig):
            raise ValueError(f"config must be ControllerConfig(...), got {config!r}")
        # The Diagram hands over its scenario's resolved config; on its own the
        # controller has no identifying filter to refine with.
        config = ResolveControllerConfig(config, tempered_filter=False)
        tolerance, max_step, period = config.tolerance, config.max_step, config.period
        relaxed_tolerance = (None if np.isnan(config.relaxed_tolerance)
                             else config.relaxed_tolerance)
        relaxed_after, max_error = config.relaxed_after, config.max_error
        max_steps_per_waypoint, at_limit = config.max_steps_per_waypoint, config.at_limit
        refine, refine_options = config.refine, config.refine_options
        refine_min_move, refine_max_innovation = (config.refine_min_move,
                                                  config.refine_max_innovation)
        min_tension, damping = config.min_tension, config.damping
        waypoints = np.asarray(waypoints, dtype=float)
        if waypoints.ndim != 2 or waypoints.shape[1] != 3 or waypoints.shape[0] < 1:
            raise ValueError(f"waypoints must have shape (k, 3) with k >= 1, got {waypoints.shape!r}")
        if not np.all(np.isfinite(waypoints)):
            raise ValueError("waypoints contain non-finite values")
        self._n_task = task_space_dimension(task_space)
        self._task_space = task_space
        self._n_motors = int(n_motors)
        self._lower, self._upper = _check_limits(motor_lower, motor_upper, self._n_motors)
        for name, value in (("tolerance", tolerance), ("max_step", max_step), ("period", period)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if relaxed_tolerance is not None and not (
                np.isfinite(relaxed_tolerance) and relaxed_tolerance >= tolerance):
            raise ValueError(f"relaxed_tolerance must be None or a number of metres >= tolerance "
                             f"({tolerance!r}), got {relaxed_tolerance!r}")
        if int(relaxed_after) < 1:
            raise ValueError(f"relaxed_after must be >= 1 step, got {relaxed_after!r}")
        self._relaxed_tolerance = None if relaxed_tolerance is None else float(relaxed_tolerance)
        self._relaxed_after = int(relaxed_after)
        if int(max_steps_per_waypoint) < 1:
            raise ValueError(
                f"max_steps_per_waypoint must be >= 1, got {max_steps_per_waypoint!r}")
        if not (isinstance(max_error, (int, float, np.floating)) and max_error > tolerance):
            raise ValueError(
                f"max_error must be a number of metres larger than tolerance ({tolerance!r}), "
                f"got {max_error!r}")
        self._max_error = float(max_error)
        if at_limit not in AT_LIMIT:
            raise ValueError(f"at_limit must be one of {AT_LIMIT!r}, got {at_limit!r}")
        self._at_limit = at_limit
        if refine not in ("none", "particle_filter") and refine not in ESTIMATORS:
            raise ValueError(f"refine must be 'none', 'particle_filter' or one of "
                             f"{sorted(ESTIMATORS)!r}, got {refine!r}")
        self._refine = refine
        self._refine_options = {**REFINE_DEFAULTS.get(refine, {}), **(refine_options or {})}
        if not (np.isfinite(refine_min_move) and refine_min_move >= 0):
            raise ValueError(f"refine_min_move must be a number >= 0, got {refine_min_move!r}")
        self._refine_min_move = float(refine_min_move)
        if not (refine_max_innovation > 0):
            raise ValueError(
                f"refine_max_innovation must be a positive number of metres (or inf), got "
                f"{refine_max_innovation!r}")
        self._refine_max_innovation = float(refine_max_innovation)
        if not (np.isfinite(min_tension) and min_tension >= 0):
            raise ValueError(f"min_tension must be a number of radians >= 0, got {min_tension!r}")
        self._min_tension = float(min_tension)
        if not (np.isfinite(damping) and damping >= 0):
            raise ValueError(f"damping must be a number >= 0 (m/rad for position), got {damping!r}")
        self._damping = float(damping)
        if refine == "particle_filter":
            unknown = sorted(set(self._refine_options) - {"forgetting", "weight"})
            if unknown or any(isinstance(value, bool) or not (0.0 < value <= 1.0)
                              for value in self._refine_options.values()):
                raise ValueError(f"refine_options {self._refine_options!r} do not fit refine "
                                 f"'particle_filter': it takes forgetting and weight, "
                                 f"numbers in (0, 1]")
        elif refine != "none":  # a bad option fails here, not when control starts
            try:
                ESTIMATORS[refine](np.eye(self._n_task, self._n_motors), **self._refine_options)
            except TypeError as error:
                raise ValueError(f"refine_options {self._refine_options!r} do not fit the "
                                 f"{refine!r} estimator: {error}") from error
        self._reidentify = _check_reidentify(config.reidentify, refine)
        # The predictive statistic above which a step failed (inf: no predictive check).
        self._failure_threshold = (np.inf if self._reidentify.quantile >= 1.0 else
                                   chi_square_quantile(self._reidentify.quantile, self._n_task))
        step_noise = np.zeros(self._n_task) if step_noise is None else np.asarray(
            step_noise, dtype=float)
        if step_noise.shape != (self._n_task,) or not np.all(np.isfinite(step_noise)) or np.any(
                step_noise < 0):
            raise ValueError(f"step_noise must be {self._n_task} finite numbers >= 0 (the std "
                             f"of a control step's POM move noise), got {step_noise!r}")
        self._step_variance = step_noise ** 2
        self._random_seed = int(random_seed)
        self._waypoints = waypoints.copy()
        self._tolerance = float(tolerance)
        self._max_step = float(max_step)
        self._period = float(period)
        self._max_steps = int(max_steps_per_waypoint)
        self._tick_period = min(0.01, self._period)

        self._state_index = self.DeclareAbstractState(
            AbstractValue.Make(ControllerState(phase=Phase.EXPLORE)))
        self.DeclareVectorInputPort("pom.pose", 7)
        self.DeclareVectorInputPort("pom.valid", 1)
        self.DeclareVectorInputPort("ijpf.inverse_jacobian", self._n_motors * self._n_task)
        self.DeclareVectorInputPort("ijpf.converged", 1)
        self.DeclareVectorInputPort("ijpf.motor_goals", self._n_motors)
        self._measured_port = self.DeclareVectorInputPort("hand.position_measured",
                                                          self._n_motors)
        self._posterior_port = (
            self.DeclareAbstractInputPort("ijpf.posterior", AbstractValue.Make(object()))
            if refine == "particle_filter" else None)
        ticket = {self.abstract_state_ticket(self._state_index), self.all_input_ports_ticket()}
        self.DeclareVectorOutputPort("controller.motor_goals", self._n_motors, self._calc_goals,
                                     prerequisites_of_calc=ticket)
        state_ticket = {self.abstract_state_ticket(self._state_index)}
        self.DeclareVectorOutputPort("controller.waypoint_index", 1, self._calc_index,
                                     prerequisites_of_calc=state_ticket)
        self.DeclareVectorOutputPort("controller.target", 3, self._calc_target,
                                     prerequisites_of_calc=state_ticket)
        self.DeclareVectorOutputPort("controller.done", 1, self._calc_done,
                                     prerequisites_of_calc=state_ticket)
        self.DeclareVectorOutputPort("controller.phase", 1, self._calc_phase,
                                     prerequisites_of_calc=state_ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._tick_period, 0.0, self._tick)

    @property
    def waypoints(self) -> np.ndarray:
        return self._waypoints.copy()

    def get_state(self, context) -> ControllerState:
        return context.get_abstract_state(self._state_index).get_value()

    def _target(self, state: ControllerState) -> np.ndarray:
        index = min(state.waypoint_index, len(self._waypoints) - 1)
        return state.anchor[:3] + self._waypoints[index]

    def _tick(self, context, next_state):
        state: ControllerState = (
            next_state.get_mutable_abstract_state(self._state_index).get_mutable_value())
        time = context.get_time()
        if state.phase == Phase.DONE:
            return EventStatus.Succeeded()
        valid = self.get_input_port(1).Eval(context)[0] > 0.5
        pose = np.array(self.get_input_port(0).Eval(context), dtype=float)
        if state.phase != Phase.CONTROL:
            if self.get_input_port(3).Eval(context)[0] < 0.5 or not valid:
                return EventStatus.Succeeded()
            estimate = np.array(self.get_input_port(2).Eval(context), dtype=float)
            if not np.all(np.isfinite(estimate)):
                raise ValueError(f"ijpf.inverse_jacobian is not finite: {estimate!r}")
            state.phase = Phase.CONTROL
            state.goals = np.array(self.get_input_port(4).Eval(context), dtype=float)
            state.anchor = pose.copy()
            state.inverse_jacobian = estimate.reshape(self._n_motors, self._n_task)
            if self._refine == "particle_filter":
                state.refiner = PosteriorRefiner(self._posterior_port.Eval(context),
                                                 **self._refine_options)
            elif self._refine != "none":
                state.refiner = ESTIMATORS[self._refine](
                    np.linalg.pinv(state.inverse_jacobian), **self._refine_options)
            state.next_step_time = time
            state.rng = derive_rng(self._random_seed, "reidentification")
        if time + 1e-9 < state.next_step_time or not valid:
            return EventStatus.Succeeded()
        if not np.all(np.isfinite(pose)):
            raise ValueError(f"pom.pose is not finite while pom.valid is set: {pose!r}")

        position = pose[:3]
        # A control step just ended (a re-identification folds its own moves, on averaged
        # poses, in _reidentify_step).
        after_control = (bool(state.steps) and state.steps[-1].kind == "control"
                         and state.reidentifying is None)
        if after_control and state.refiner is not None:
            self._refine_from_last_step(state, pose)
        error = self._target(state) - position
        if after_control:
            grew = (state.steps_on_waypoint > 0 and np.isfinite(state.last_error)
                    and np.linalg.norm(error) > state.last_error + self._tolerance)
            reasons = [name for name, failed in (
                ("gate", state.last_rejected), ("growth", grew),
                ("predictive", state.last_predictive > self._failure_threshold)) if failed]
            if reasons:
                state.failures += 1
                for name in reasons:
                    state.failure_reasons[name] = state.failure_reasons.get(name, 0) + 1
            else:
                state.failures = 0
                state.failure_reasons = {}
            state.last_rejected = False
        if np.linalg.norm(error) > self._max_error:
            state.fault = (f"the POM is {1e3 * np.linalg.norm(error):.1f} mm from waypoint "
                           f"{state.waypoint_index} (more than max_error "
                           f"{1e3 * self._max_error:.1f} mm): object slipped or dropped, or a "
                           "wrong inverse Jacobian; motor goals held")
            _logger.warning("control stopped at t = %.2f s: %s", time, state.fault)
            state.phase = Phase.DONE
            return EventStatus.Succeeded()
        if state.reidentifying is not None or (
                self._reidentify.after and state.failures >= self._reidentify.after
                and len(state.re_identifications) < self._reidentify.max_count):
            if self._reidentify_step(state, pose, time):
                return EventStatus.Succeeded()
            error = self._target(state) - position
        while state.steps_on_waypoint > 0 and (
                np.linalg.norm(error) < self._tolerance or self._relaxed(state, error)):
            state.waypoints.append(WaypointResult(
                time=time, waypoint_index=state.waypoint_index, error=error,
                steps=state.steps_on_waypoint,
                relaxed=bool(np.linalg.norm(error) >= self._tolerance)))
            self._advance(state)
            if state.phase == Phase.DONE:
                return EventStatus.Succeeded()
            error = self._target(state) - position
        if state.steps_on_waypoint >= self._max_steps:
            _logger.warning("waypoint %d not reached after %d steps (error %.3f mm); moving on",
                            state.waypoint_index, state.steps_on_waypoint,
                            1e3 * np.linalg.norm(error))
            self._advance(state)
            if state.phase == Phase.DONE:
                return EventStatus.Succeeded()
            error = self._target(state) - position

        state.last_error = float(np.linalg.norm(error))  # to the waypoint this step is for
        target_pose = np.concatenate([self._target(state), state.anchor[3:]])
        delta = pose_delta(pose, target_pose, task_space=self._task_space)
        command, saturated, limited = limited_command(
            damped_inverse_jacobian(state.inverse_jacobian, self._damping), delta, state.goals,
            self._step_lower(context, state, time), self._upper, self._max_step,
            at_limit=self._at_limit)
        goals = np.clip(state.goals + command, self._lower, self._upper)
        if limited:
            state.clipped_goals += 1
            _logger.info("control step at t = %.2f s: a motor at its limit (goals %r)", time,
                         goals)
        state.steps.append(ControlStep(
            time=time, waypoint_index=state.waypoint_index, target=self._target(state),
            position=position, command=goals - state.goals, saturated=saturated, pose=pose,
            inverse_jacobian=state.inverse_jacobian, predictive=state.last_predictive))
        state.last_predictive = float("nan")
        state.goals = goals
        state.steps_on_waypoint += 1
        state.next_step_time = time + self._period
        return EventStatus.Succeeded()

    def _relaxed(self, state: ControllerState, error: np.ndarray) -> bool:
        return (self._relaxed_tolerance is not None
                and state.steps_on_waypoint >= self._relaxed_after
                and np.linalg.norm(error) < self._relaxed_tolerance)

    def _step_lower(self, context, state: ControllerState, time: float) -> np.ndarray:
        """This step's lower goal limits: a motor whose tendon is slack is held."""
        if self._min_tension == 0.0:
            return self._lower
        measured = np.array(self._measured_port.Eval(context), dtype=float)
        if not np.all(np.isfinite(measured)):
            raise ValueError(f"hand.position_measured is not finite: {measured!r}")
        slack = (state.goals - measured) < self._min_tension
        if not slack.any():
            return self._lower
        state.tension_holds += 1
        _logger.info("control step at t = %.2f s: motors %s slack (following error %s rad, "
                     "below min_tension %.4f); not loosened", time, np.flatnonzero(slack).tolist(),
                     np.round(state.goals - measured, 4).tolist(), self._min_tension)
        return np.where(slack, np.maximum(self._lower, state.goals), self._lower)

    def _refine_from_last_step(self, state: ControllerState, pose: np.ndarray):
        """Folds the last step (its command and the POM move it made) into the estimate."""
        last = state.steps[-1]
        chi_delta = pose_delta(last.pose, pose, task_space=self._task_space)
        if (np.linalg.norm(chi_delta[:3]) <= self._refine_min_move
                or not np.any(last.command)):
            return
        predicted = state.refiner.estimate() @ last.command
        if self._refine == "particle_filter":
            state.last_predictive = state.refiner.predictive_statistic(
                last.command, chi_delta, extra_variance=self._step_variance)
        if np.linalg.norm((chi_delta - predicted)[:3]) > self._refine_max_innovation:
            state.refinements_rejected += 1  # a slip or a contact change, not the Jacobian
            state.last_rejected = True  # a failed step for reidentify.after
            return
        # The forward Jacobian, chi_delta = J u: the exact motor move is the
        # regressor, the noisy POM move the target (no errors-in-variables bias).
        state.refiner.update(chi_delta, last.command)
        state.inverse_jacobian = np.linalg.pinv(state.refiner.estimate())
        state.refinements += 1

    def _fold_exploration(self, state: ControllerState, pose: np.ndarray) -> None:
        """Folds a re-identification move (no innovation gate: the grasp changed), its POM
        move between two poses of ``reidentify.samples`` averaged samples."""
        last = state.steps[-1]
        chi_delta = pose_delta(last.pose, pose, task_space=self._task_space)
        if np.any(last.command):
            state.refiner.posterior.update(np.asarray(last.command, dtype=float), chi_delta)
            state.reidentifying["moves"] += 1

    def _averaged_pose(self, episode: dict, pose: np.ndarray, time: float):
        """Adds ``pose`` to the re-identification's samples if it is a new value; their
        average once there are ``reidentify.samples`` (or fewer after ``samples`` control
        periods of collecting), else None."""
        samples = episode.setdefault("samples", [])
        if not samples:
            episode["collecting_since"] = time
        count = self._reidentify.samples
        return collect_average(samples, pose, count=count,
                               collecting_for=time - episode["collecting_since"],
                               max_wait=count * self._period)

    def _reidentify_step(self, state: ControllerState, pose: np.ndarray, time: float) -> bool:
        """Starts, continues or ends a re-identification; True while it holds the path.

        It starts by discounting the posterior's evidence by ``reidentify.broaden``,
        then makes ``reidentify.moves`` exploratory moves (out, chosen by expected
        information gain, and back), each a period after the last and once
        ``reidentify.samples`` POM samples are averaged for the pose it starts from
        (the pose the last move ended at), and ends by taking the filter's estimate
        and resuming the waypoint it was on.
        """
        config = self._reidentify
        if state.reidentifying is None:
            posterior = state.refiner.posterior
            posterior.forget(config.broaden)
            state.reidentifying = dict(time=float(time), waypoint=int(state.waypoint_index),
                                       failures=int(state.failures),
                                       reasons=dict(state.failure_reasons), moves=0, made=0,
                                       origin=state.goals.copy())
            _logger.warning("control at t = %.2f s: the estimate failed %d steps in a row on "
                            "waypoint %d; re-identifying (%d moves)", time, state.failures,
                            state.waypoint_index, config.moves)
        episode = state.reidentifying
        averaged = self._averaged_pose(episode, pose, time)
        if averaged is None:  # still collecting: the motors hold
            state.next_step_time = time
            return True
        pose = averaged
        if episode["made"]:
            self._fold_exploration(state, pose)
        if episode["made"] < config.moves:
            origin = episode["origin"]
            if episode["made"] % 2:
                move = origin - state.goals  # back to where the moves are taken about
            else:
                posterior = state.refiner.posterior
                low = np.maximum(self._lower - state.goals, -config.amplitude)
                high = np.minimum(self._upper - state.goals, config.amplitude)
                move = draw_move(
                    "information", amplitude=config.amplitude, n_motors=self._n_motors,
                    rng=state.rng, feasible=lambda u: keep_within(u, low=low, high=high),
                    estimate=posterior.estimate(), row_covariance=posterior.row_covariance(),
                    noise_variance=posterior.noise_variance())
            goals = np.clip(state.goals + move, self._lower, self._upper)
            state.steps.append(ControlStep(
                time=time, waypoint_index=state.waypoint_index, target=self._target(state),
                position=pose[:3], command=goals - state.goals, saturated=False, pose=pose,
                kind="explore", inverse_jacobian=state.inverse_jacobian))
            state.last_predictive = float("nan")
            state.goals = goals
            episode["made"] += 1
            state.next_step_time = time + self._period
            return True
        state.inverse_jacobian = np.asarray(state.refiner.posterior.estimate(), dtype=float)
        state.re_identifications.append(dict(
            time=episode["time"], end_time=float(time), waypoint=episode["waypoint"],
            failures=episode["failures"], reasons=episode["reasons"], moves=episode["moves"]))
        state.reidentifying = None
        state.failures = 0
        state.failure_reasons = {}
        state.last_error = float("nan")
        state.steps_on_waypoint = 0
        _logger.warning("control at t = %.2f s: re-identified with %d moves; resuming waypoint "
                        "%d", time, episode["moves"], state.waypoint_index)
        return False

    def _advance(self, state: ControllerState):
        state.waypoint_index += 1
        state.steps_on_waypoint = 0
        if state.waypoint_index >= len(self._waypoints):
            state.waypoint_index = len(self._waypoints) - 1
            state.phase = Phase.DONE

    def _calc_goals(self, context, output: BasicVector):
        state = self.get_state(context)
        if state.goals is None:
            output.SetFromVector(self.get_input_port(4).Eval(context))
        else:
            output.SetFromVector(state.goals)

    def _calc_index(self, context, output: BasicVector):
        output.SetAtIndex(0, float(self.get_state(context).waypoint_index))

    def _calc_target(self, context, output: BasicVector):
        state = self.get_state(context)
        if state.anchor is None:
            output.SetFromVector(np.full(3, np.nan))
        else:
            output.SetFromVector(self._target(state))

    def _calc_done(self, context, output: BasicVector):
        output.SetAtIndex(0, 1.0 if self.get_state(context).phase == Phase.DONE else 0.0)

    def _calc_phase(self, context, output: BasicVector):
        output.SetAtIndex(0, float(int(self.get_state(context).phase)))
