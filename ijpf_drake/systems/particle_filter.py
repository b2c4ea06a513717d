"""Self-identification of the inverse Jacobian as a Drake LeafSystem.

The system runs the paper's Algorithm 1 against the hand: it samples the POM,
commands a small exploratory move of the finger motors (random, as in the
paper, or the most informative of a few candidates: ``strategy``), waits until
the hand has settled, samples the POM again and feeds the pair to the core
filter (:func:`ijpf_drake.core.filters.make_filter`: by default the tempered
resample-move filter, or the classic one, or Algorithm 1 as printed), until the filter has
converged by its own test. All numerics live in ``core/``; this module only
sequences them.

Recommended use (the Diagram of :mod:`ijpf_drake.diagram` does this)::

    from ijpf_drake.systems.particle_filter import SelfIdentificationSystem

    self_id = builder.AddNamedSystem("ijpf", SelfIdentificationSystem(
        prior=prior, filter_config=scenario.filter,
        exploration_config=scenario.exploration, estimator_config=scenario.estimator,
        motor_lower=lower, motor_upper=upper, initial_goals=goals,
        random_seed=scenario.random_seed, derived_chi_noise=derived_chi_noise(scenario)))

The phases (output ``ijpf.phase``, values of :class:`Phase`) are::

    EXPLORE -> WAIT -> UPDATE -> EXPLORE -> ... -> UPDATE -> CONVERGED
                                                        \\-> GAVE_UP (max iterations)

``EXPLORE`` samples the POM and commands the move, ``WAIT`` lasts at least the
dwell time and until the POM has stopped moving (or the longest wait has
passed), ``UPDATE`` samples the POM again and updates the filter. While
``pom.valid`` is false the system holds its motor goals and waits in the phase
it is in: a stale pose is never fed to the filter.

State (one abstract value, :class:`SelfIdentificationState`) lives in the
Context, including the filter itself and the exploration random generator, so
that cloned contexts evolve independently and a run is repeatable for a seed.
"""

from __future__ import annotations

import dataclasses
import enum
import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ijpf_drake.core.estimators import ESTIMATORS, make_estimator
from ijpf_drake.core.exploration import (
    check_candidates,
    check_pattern,
    check_strategy,
    draw_move,
    next_block,
)
from ijpf_drake.core.filters import make_filter
from ijpf_drake.core.pose import average_poses, pose_delta, task_space_dimension
from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.core.seeds import derive_rng
from ijpf_drake.scenario import (
    EstimatorConfig,
    ExplorationConfig,
    FilterConfig,
    baseline_estimator_options,
    filter_options,
)
from ijpf_drake.systems._records import deepcopy_sharing_records, read_only

_logger = logging.getLogger(__name__)


class Phase(enum.IntEnum):
    """Phases of self-identification and control, as reported on ``*.phase`` ports."""

    EXPLORE = 0
    WAIT = 1
    UPDATE = 2
    CONVERGED = 3
    GAVE_UP = 4
    CONTROL = 5
    DONE = 6


@dataclasses.dataclass
class SelfIdentificationState:
    """Everything the self-identification system remembers between ticks."""

    phase: Phase
    filter: object  # the particle filter, or a baseline of core/estimators.py
    rng: np.random.Generator
    goals: np.ndarray | None  # None until latched from hand.position_measured
    origin: np.ndarray | None  # the goals exploration stays around
    pose_before: np.ndarray | None = None
    last_pose: np.ndarray | None = None
    move: np.ndarray | None = None
    # When the current phase began (s); None until the first tick, so that a
    # Diagram that starts late (after a grasp) times its first phase from then.
    phase_start_time: float | None = None
    iterations: int = 0
    estimate: np.ndarray | None = None
    # One dict per filter update (time, move, chi_delta, record), never changed.
    history: list = dataclasses.field(default_factory=list)
    samples: list = dataclasses.field(default_factory=list)  # POM samples being averaged
    # The averaged settled POM: the pose after the last move (UPDATE) and
    # before the next (EXPLORE).
    pose_held: np.ndarray | None = None
    settle_time: float | None = None  # when WAIT found the POM settled (None: not yet)
    vertices: int = 0  # pattern "cycle": vertices visited since the goals left the origin
    # strategy "orthogonal": the moves of the current block (offsets from where
    # each was drawn from: the goals, or for "return" and "cycle" the origin)
    block: list = dataclasses.field(default_factory=list)

    def __deepcopy__(self, memo):
        return deepcopy_sharing_records(self, memo, ("history",))


def collect_average(samples: list, pose: np.ndarray, *, count: int, collecting_for: float,
                    max_wait: float):
    """Adds ``pose`` to ``samples`` if it is a new value; their average once complete.

    Complete: ``count`` distinct samples, or fewer once ``collecting_for`` (s) has
    reached ``max_wait``. ``samples`` is then cleared; None while incomplete.
    """
    if not samples or not np.array_equal(pose, samples[-1]):
        samples.append(pose.copy())
    if len(samples) < count and collecting_for < max_wait - 1e-9:
        return None
    averaged = average_poses(np.array(samples))
    samples.clear()
    return averaged


def _check_limits(lower, upper, n_motors):
    lower = np.asarray(lower, dtype=float).reshape(-1)
    upper = np.asarray(upper, dtype=float).reshape(-1)
    if lower.shape != (n_motors,) or upper.shape != (n_motors,):
        raise ValueError(
            f"motor limits must have {n_motors} entries each, got lower={lower!r}, upper={upper!r}"
        )
    if not np.all(np.isfinite(lower)) or not np.all(np.isfinite(upper)) or np.any(lower >= upper):
        raise ValueError(f"motor limits must be finite with lower < upper, got {lower!r}, {upper!r}")
    return lower, upper


class SelfIdentificationSystem(LeafSystem):
    """Explores with small motor moves and identifies the inverse Jacobian.

    .. pydrake_system::

        name: SelfIdentificationSystem
        input_ports:
        - pom.pose
        - pom.valid
        - hand.position_measured
        output_ports:
        - ijpf.motor_goals
        - ijpf.inverse_jacobian
        - ijpf.converged
        - ijpf.iterations
        - ijpf.phase
        - ijpf.posterior

    ``pom.pose`` is ``[x, y, z, qw, qx, qy, qz]`` in the camera frame and
    ``pom.valid`` a 1-vector (1.0 when the tag is seen). ``ijpf.inverse_jacobian``
    is the current weighted-mean estimate, an (m, d) matrix flattened row by
    row (``np.reshape(value, (m, d))`` recovers it). Flags are 1-vectors of
    0.0 / 1.0 so that they can be logged with Drake's vector loggers.
    ``ijpf.posterior`` (abstract) is the estimator itself, the filter whose
    posterior the estimate is (the controller's ``refine: particle_filter``
    copies it at the hand-over and keeps updating it).

    Args:
        prior: the :class:`InverseJacobianPrior` the particles are drawn from;
            it fixes m (motors) and d (task-space dimension).
        filter_config: the :class:`~ijpf_drake.scenario.FilterConfig` of the
            particle filter (its ``variant`` and that variant's options,
            turned into the core filter's arguments by
            :func:`~ijpf_drake.scenario.filter_options`).
        exploration_config: the :class:`~ijpf_drake.scenario.ExplorationConfig`
            of the state machine (see below).
        estimator_config: the :class:`~ijpf_drake.scenario.EstimatorConfig`:
            ``"particle_filter"`` (the paper's, default) or one of the classic
            baselines of :mod:`ijpf_drake.core.estimators` (``"broyden"``,
            ``"rls"``, ``"kalman"``), started from the prior mean, with the
            same exploration and the filter's noise model
            (:func:`~ijpf_drake.scenario.baseline_estimator_options`).
        motor_lower, motor_upper: goal limits per motor (rad); every goal
            this system outputs lies inside them.
        initial_goals: the motor goals that hold the settled grasp (rad). If
            None they are latched from ``hand.position_measured`` at the first
            tick (the hardware path: the hand does not jump).
        random_seed: seeds the filter and the exploratory moves (their
            streams ``"filter"`` and ``"exploration"`` of
            :func:`ijpf_drake.core.seeds.derive_rng`).
        derived_chi_noise: the std per entry of a POM delta's noise derived
            from the POM source (:func:`~ijpf_drake.scenario.derived_chi_noise`),
            used where ``filter_config.chi_noise`` is None by the ``"tempered"``
            filter and the baselines; None: the ``"tempered"`` filter then needs
            ``chi_noise`` set, and a baseline takes 0.

    The fields of ``exploration_config``:

        amplitude: half-width of the uniform exploratory move per motor (rad),
            the largest ``|component|`` of an ``"information"`` one.
        max_excursion: exploration stays within this distance of the initial
            goals per motor (a component that would leave it is reflected).
        period: tick of the state machine (s).
        dwell: shortest wait after a move (s).
        settle_threshold: the POM counts as settled when it moves less than
            this between two ticks (m).
        max_wait: longest wait after a move before sampling anyway (s).
        max_iterations: updates after which identification gives up.
        average_samples: POM samples averaged for each pose the filter sees
            (1: one sample, as in the paper). With k > 1 the system collects
            k distinct ``pom.pose`` values once the hand has settled (the
            pose after a move, which is also the pose before the next one;
            the first "before" pose is collected in the first ``EXPLORE``)
            and averages them (:func:`ijpf_drake.core.pose.average_poses`),
            which divides the noise on a POM delta by about sqrt(k). It
            stops collecting after ``max_wait`` with the samples it has (a
            POM source that repeats its value, such as a rendered camera of
            a scene at rest, gives fewer distinct ones).
        strategy: how exploratory moves are chosen (:mod:`ijpf_drake.core.exploration`):
            ``"random"`` (the paper's, default: uniform in
            ``[-amplitude, amplitude]`` per motor), ``"orthogonal"`` (at full
            amplitude, each block of ``n_motors`` moves out in orthogonal
            random directions) or ``"information"`` (of
            ``candidates`` moves at full amplitude, the one the estimator's
            posterior is least sure about relative to the noise: the largest
            expected information gain). ``"information"`` needs an estimator
            with ``row_covariance()`` and ``noise_variance()``.
        candidates: moves scored per exploratory move by ``"information"``, >= 1.
        pattern: where each move starts (:data:`~ijpf_drake.core.exploration.PATTERNS`):
            ``"return"`` (the scenario's default: odd moves go out from the
            initial goals by the strategy's move, even moves bring the goals
            back to them; the filter sees both), ``"cycle"`` (``n_motors``
            moves from vertex to vertex about the initial goals, each vertex
            the strategy's move from them, then the move back) or ``"walk"``
            (the paper's: from the goals the last move left).
    """

    def __init__(
        self,
        *,
        prior: InverseJacobianPrior,
        filter_config: FilterConfig | None = None,
        exploration_config: ExplorationConfig | None = None,
        estimator_config: EstimatorConfig | None = None,
        motor_lower,
        motor_upper,
        initial_goals=None,
        random_seed: int = 0,
        derived_chi_noise=None,
    ):
        super().__init__()
        filter_config = FilterConfig() if filter_config is None else filter_config
        exploration = ExplorationConfig() if exploration_config is None else exploration_config
        estimator_config = EstimatorConfig() if estimator_config is None else estimator_config
        for name, value, kind in (("filter_config", filter_config, FilterConfig),
                                  ("exploration_config", exploration, ExplorationConfig),
                                  ("estimator_config", estimator_config, EstimatorConfig)):
            if not isinstance(value, kind):
                raise ValueError(f"{name} must be {kind.__name__}(...), got {value!r}")
        amplitude, max_excursion = exploration.amplitude, exploration.max_excursion
        period, dwell, max_wait = exploration.period, exploration.dwell, exploration.max_wait
        settle_threshold = exploration.settle_threshold
        max_iterations, average_samples = exploration.max_iterations, exploration.average_samples
        if not isinstance(prior, InverseJacobianPrior):
            raise ValueError(f"prior must be an InverseJacobianPrior, got {type(prior).__name__!r}")
        self._n_motors, self._n_task = prior.shape
        self._task_space = prior.task_space
        task_space_dimension(self._task_space)
        self._lower, self._upper = _check_limits(motor_lower, motor_upper, self._n_motors)
        for name, value in (("amplitude", amplitude), ("max_excursion", max_excursion),
                            ("period", period), ("max_wait", max_wait)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not (0 <= dwell <= max_wait):
            raise ValueError(f"dwell must lie in [0, max_wait={max_wait!r}], got {dwell!r}")
        if settle_threshold < 0:
            raise ValueError(f"settle_threshold must be >= 0, got {settle_threshold!r}")
        if int(max_iterations) < 1:
            raise ValueError(f"max_iterations must be >= 1, got {max_iterations!r}")
        if isinstance(average_samples, bool) or int(average_samples) != average_samples or (
                average_samples < 1):
            raise ValueError(f"average_samples must be an integer >= 1, got {average_samples!r}")
        self._average_samples = int(average_samples)
        self._strategy = check_strategy(exploration.strategy)
        self._candidates = check_candidates(exploration.candidates)
        self._pattern = check_pattern(exploration.pattern)
        if initial_goals is not None:
            initial_goals = np.asarray(initial_goals, dtype=float).reshape(-1)
            if initial_goals.shape != (self._n_motors,):
                raise ValueError(
                    f"initial_goals must have {self._n_motors} entries, got {initial_goals!r}"
                )
            self._check_goals(initial_goals, "initial_goals")
        self._initial_goals = initial_goals
        self._amplitude = float(amplitude)
        self._max_excursion = float(max_excursion)
        self._period = float(period)
        self._dwell = float(dwell)
        self._settle_threshold = float(settle_threshold)
        self._max_wait = float(max_wait)
        self._max_iterations = int(max_iterations)

        estimator = estimator_config.name
        if estimator == "particle_filter":
            options = filter_options(filter_config, derived_chi_noise=derived_chi_noise)
            variant = options.pop("variant")
            particle_filter = make_filter(variant, prior,
                                          rng=derive_rng(int(random_seed), "filter"), **options)
        elif estimator in ESTIMATORS:
            particle_filter = make_estimator(estimator, prior, **baseline_estimator_options(
                filter_config, options=estimator_config.options,
                derived_chi_noise=derived_chi_noise))
        else:
            raise ValueError(f"unknown estimator {estimator!r}; expected 'particle_filter' or "
                             f"one of {sorted(ESTIMATORS)!r}")
        if self._strategy == "information":
            missing = [name for name in ("estimate", "row_covariance", "noise_variance")
                       if not callable(getattr(particle_filter, name, None))]
            if missing:
                raise ValueError(
                    f"strategy 'information' needs an estimator with estimate(), "
                    f"row_covariance() and noise_variance(); estimator {estimator!r} "
                    f"({type(particle_filter).__name__}) lacks {missing!r}")
        initial_state = SelfIdentificationState(
            phase=Phase.EXPLORE,
            filter=particle_filter,
            rng=derive_rng(int(random_seed), "exploration"),
            goals=None if initial_goals is None else initial_goals.copy(),
            origin=None if initial_goals is None else initial_goals.copy(),
            estimate=particle_filter.estimate(),
        )
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial_state))

        self.DeclareVectorInputPort("pom.pose", 7)
        self.DeclareVectorInputPort("pom.valid", 1)
        self.DeclareVectorInputPort("hand.position_measured", self._n_motors)
        self.DeclareVectorOutputPort(
            "ijpf.motor_goals", self._n_motors, self._calc_goals,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})
        self.DeclareVectorOutputPort(
            "ijpf.inverse_jacobian", self._n_motors * self._n_task, self._calc_estimate,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})
        self.DeclareAbstractOutputPort(
            "ijpf.posterior", lambda: AbstractValue.Make(object()), self._calc_posterior,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})
        for name, calc in (("ijpf.converged", self._calc_converged),
                           ("ijpf.iterations", self._calc_iterations),
                           ("ijpf.phase", self._calc_phase)):
            self.DeclareVectorOutputPort(
                name, 1, calc, prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._tick)

    # ----------------------------------------------------------------- helpers
    @property
    def shape(self) -> tuple[int, int]:
        """(m, d) of the identified inverse Jacobian."""
        return self._n_motors, self._n_task

    @property
    def motor_limits(self) -> tuple[np.ndarray, np.ndarray]:
        return self._lower.copy(), self._upper.copy()

    def get_state(self, context) -> SelfIdentificationState:
        """The (read-only) state of this system in ``context``."""
        return context.get_abstract_state(self._state_index).get_value()

    def _check_goals(self, goals, what):
        if np.any(goals < self._lower) or np.any(goals > self._upper):
            raise ValueError(
                f"{what} {goals!r} lie outside the motor limits [{self._lower!r}, {self._upper!r}]"
            )

    def _held_goals(self, state, context):
        if state.goals is not None:
            return state.goals
        measured = self.get_input_port(2).Eval(context)
        return np.clip(measured, self._lower, self._upper)

    def _draw_move(self, state: SelfIdentificationState) -> np.ndarray:
        """The strategy's move, kept with the goals inside the excursion box and limits.

        ``"random"``: one uniform draw of ``state.rng`` (the paper's move);
        ``"information"``: the most informative of ``candidates`` moves
        (:func:`~ijpf_drake.core.exploration.choose_move`) for the filter's
        current posterior, each candidate kept inside the same way. With
        ``pattern="return"``, a move that follows one out is the move back to
        ``state.origin`` (no draw). With ``pattern="cycle"``, the draw is the
        next vertex's offset from ``state.origin`` and the move goes there from
        the current goals; after ``n_motors`` vertices the move is back to
        ``state.origin``.
        """
        if self._pattern == "return" and not np.array_equal(state.goals, state.origin):
            return state.origin - state.goals  # back to the pose every move is taken about
        if self._pattern == "cycle" and state.vertices >= self._n_motors:
            state.vertices = 0
            return state.origin - state.goals
        low = np.maximum(self._lower, state.origin - self._max_excursion)
        high = np.minimum(self._upper, state.origin + self._max_excursion)
        # The draw is a move from `start`: the current goals, or for "cycle"
        # the origin (a vertex's offset); the move returned starts at the goals.
        cycle = self._pattern == "cycle"
        start = state.origin if cycle else state.goals
        if cycle:
            state.vertices += 1

        def keep_inside(move, log=True):
            move = np.array(move, dtype=float)
            target = start + move
            outside = (target < low) | (target > high)
            move[outside] = -move[outside]  # reflect back towards the centre
            target = start + move
            if np.any(target < low) or np.any(target > high):
                clipped = np.clip(target, low, high)
                if log:
                    _logger.info("exploratory move %r clipped to stay within %r..%r",
                                 move, low, high)
                move = clipped - start
            return start + move - state.goals if cycle else move

        if self._strategy == "random":
            return draw_move("random", amplitude=self._amplitude, n_motors=self._n_motors,
                             rng=state.rng, feasible=keep_inside)
        if self._strategy == "orthogonal":
            move = draw_move("orthogonal", amplitude=self._amplitude, n_motors=self._n_motors,
                             rng=state.rng, feasible=keep_inside, previous=state.block)
            state.block = next_block(state.block, state.goals + move - start, self._n_motors)
            return move
        estimator = state.filter
        return draw_move(
            "information", amplitude=self._amplitude, n_motors=self._n_motors, rng=state.rng,
            feasible=lambda move: keep_inside(move, log=False), estimate=estimator.estimate(),
            row_covariance=estimator.row_covariance(),
            noise_variance=estimator.noise_variance(), candidates=self._candidates)

    # -------------------------------------------------------------- the tick
    def _tick(self, context, next_state):
        # Drake hands an unrestricted update a copy of the current state
        # (abstract values are deep-copied), so it is mutated in place here.
        state: SelfIdentificationState = (
            next_state.get_mutable_abstract_state(self._state_index).get_mutable_value())
        time = context.get_time()
        if state.phase_start_time is None:
            state.phase_start_time = time
        if state.goals is None:
            state.goals = self._held_goals(state, context).copy()
            state.origin = state.goals.copy()
        valid = self.get_input_port(1).Eval(context)[0] > 0.5
        pose = np.array(self.get_input_port(0).Eval(context), dtype=float)
        if valid and not np.all(np.isfinite(pose)):
            raise ValueError(f"pom.pose is not finite while pom.valid is set: {pose!r}")
        previous_pose = state.last_pose
        state.last_pose = pose.copy() if valid else None

        if state.phase in (Phase.CONVERGED, Phase.GAVE_UP) or not valid:
            return EventStatus.Succeeded()

        if state.phase == Phase.EXPLORE:
            if self._average_samples == 1:
                state.pose_before = pose.copy()
            elif state.pose_held is not None:
                state.pose_before = state.pose_held
            else:
                averaged = self._collect(state, pose, time - state.phase_start_time)
                if averaged is None:
                    return EventStatus.Succeeded()
                state.pose_before = averaged
            state.move = self._draw_move(state)
            state.goals = state.goals + state.move
            state.settle_time = None
            self._enter(state, Phase.WAIT, time)
        elif state.phase == Phase.WAIT:
            waited = time - state.phase_start_time
            settled = (
                previous_pose is not None
                and np.linalg.norm(pose[:3] - previous_pose[:3]) <= self._settle_threshold
            )
            if state.settle_time is not None or waited >= self._max_wait - 1e-9 or (
                    waited >= self._dwell - 1e-9 and settled):
                if self._average_samples == 1:
                    self._enter(state, Phase.UPDATE, time)
                else:
                    if state.settle_time is None:
                        state.settle_time = time
                        state.samples = []
                    averaged = self._collect(state, pose, time - state.settle_time)
                    if averaged is not None:
                        state.pose_held = averaged
                        self._enter(state, Phase.UPDATE, time)
        elif state.phase == Phase.UPDATE:
            if self._average_samples > 1:
                pose = state.pose_held
            chi_delta = pose_delta(state.pose_before, pose, task_space=self._task_space)
            record = state.filter.update(state.move, chi_delta)
            state.iterations += 1
            state.estimate = state.filter.estimate()
            state.history.append(
                dict(time=time, move=read_only(state.move), chi_delta=read_only(chi_delta),
                     record=record))
            if state.filter.converged:
                self._enter(state, Phase.CONVERGED, time)
            elif state.iterations >= self._max_iterations:
                _logger.warning(
                    "self-identification gave up after %d updates without converging",
                    state.iterations)
                self._enter(state, Phase.GAVE_UP, time)
            else:
                self._enter(state, Phase.EXPLORE, time)
        return EventStatus.Succeeded()

    def _collect(self, state, pose, collecting_for: float):
        """:func:`collect_average` of ``average_samples`` into the state's samples."""
        return collect_average(state.samples, pose, count=self._average_samples,
                               collecting_for=collecting_for, max_wait=self._max_wait)

    @staticmethod
    def _enter(state, phase, time):
        state.phase = phase
        state.phase_start_time = time

    # -------------------------------------------------------------- outputs
    def _calc_goals(self, context, output: BasicVector):
        output.SetFromVector(self._held_goals(self.get_state(context), context))

    def _calc_posterior(self, context, output) -> None:
        # The estimator itself (not a copy): a consumer that changes it copies it first.
        output.set_value(self.get_state(context).filter)

    def _calc_estimate(self, context, output: BasicVector):
        output.SetFromVector(np.asarray(self.get_state(context).estimate).reshape(-1))

    def _calc_converged(self, context, output: BasicVector):
        output.SetAtIndex(0, 1.0 if self.get_state(context).phase == Phase.CONVERGED else 0.0)

    def _calc_iterations(self, context, output: BasicVector):
        output.SetAtIndex(0, float(self.get_state(context).iterations))

    def _calc_phase(self, context, output: BasicVector):
        output.SetAtIndex(0, float(int(self.get_state(context).phase)))
