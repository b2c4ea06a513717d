"""The particle filter against the classic estimators, on the same grasps.

``ijpf experiment convergence`` (``--help`` lists the options)::

    ijpf experiment convergence --seeds 1 --out out/convergence        # the paper's pairs
    ijpf experiment convergence --objects white_cuboid --paths letter_I --seeds 3 \\
        --estimators particle_filter,rls --out out/convergence_cuboid

or from Python::

    from ijpf_drake.experiments import run_convergence
    results = run_convergence(objects="white_cuboid", paths="letter_I", seeds=2,
                              out="out/convergence")
    print(results.tables)

A *grasp* is an ``(object, path, seed)``: the object (its simulation
config) fixes the settled grasp, the seed the exploratory moves (the
self-identification system draws them from its own generator, whatever the
estimator) and the POM noise. Grasps of one seed therefore share their
moves and their noise sequence: their errors are not independent draws.
For every grasp:

1. **Truth, defined twice.** ``central`` (:func:`true_inverse_jacobian`):
   each motor goal perturbed by ``+/- truth_step`` (the paper's 0.00025 rad,
   :data:`PAPER_TRUTH_STEP`) from the settled grasp (each from a copy of the
   settled state), held for ``truth_settle_time`` (default: the control
   period, the time a control step has to land), the POM's true pose read
   (``sim.pom_true_pose``), central differences. ``secant``
   (:func:`secant_inverse_jacobian`): each motor moved by ``+/-`` the
   exploration amplitude from a copy of the settled grasp, settled as
   exploration settles (the dwell, then the true pose averaged over
   ``exploration.average_samples`` POM periods), central differences; the
   moves back give ``return_jacobian`` and ``return_offsets`` (hysteresis).
   Both are computed and reported (``grasps.json``: ``truths``;
   ``summary.json`` and ``curves.csv``: ``..._central``, ``..._secant``);
   ``truth`` (``--truth``) picks the one the targets use
   (``relative_error_curve``, ``relative_error_final``, ``moves_to_threshold``,
   the sweep and the tables): ``secant`` by default (:data:`DEFAULT_TRUTH`),
   because it is the response to a move of the size the estimators see, read
   the way they read it, and the plant's Jacobian depends on that size: on
   the eight grasps of docs/results/residuals.md the two differ by 0.0-6.5 %
   at the default 0.02 rad, but on the yellow cylinder at 0.04 rad by 110 %
   (the grasp slips). What makes the recorded moves differ from either is the
   POM noise (as modelled) and, on six of the eight grasps, the plant's
   history (moves that continue the previous one land 1.3-1.6 times further
   than the truth along x and y, and a drift of up to 42 µm per move along
   y), which no truth of a settled grasp has and no longer dwell removes.
2. **Recording.** One run whose particle filter is told never to converge
   (``epsilon`` 1e-300, ``patience`` 1e9) explores for ``record_moves`` moves; its
   ``(u, chi_delta)`` sequence is the grasp's exploration data.
3. **Replay.** Each estimator (``particle_filter`` with the scenario's filter
   options and the seed the Diagram gives it; ``broyden``, ``rls``,
   ``kalman`` from the prior, with ``estimator_options``) is fed the recorded
   moves offline, one at a time: the relative error
   ``||B_k - pinv(J)||_F / ||pinv(J)||_F`` and the motion error
   ``||B_k J - I||_F / sqrt(m)`` (how far one control step misses: 0 for a
   perfect model) after every move k, on identical data.
4. **Closed loop.** For each estimator, a full run (scenario
   ``estimator.name``): self-identify by that estimator's own convergence
   rule, then write the path with its estimate. The exploration of these
   runs is the recording's up to their convergence (checked:
   ``exploration_matches_recording``).

"Moves needed" is reported two ways, and a third on request: the moves
each estimator took to converge by its own rule in the closed-loop run (and
whether its controller then completed the path); from the replay, the moves
after which the relative error stays at or below ``error_threshold`` (20 %
by default); and with ``sweep_moves`` (``--sweep 1,3,5,10``), for each k the
controller is run with the estimate each estimator had after k recorded
moves, frozen: a prior file with that estimate as its mean and a negligible
std (1e-6 relative), a particle filter of 100 particles that declares
convergence after its first update (one exploratory move, the first of the
seed's sequence), then the path. The fewest k from which every larger k of
the sweep completes the path is "moves to a completing controller".

What ``out`` receives: ``summary.json`` (one record per grasp and estimator:
``object``, ``path``, ``seed``, ``estimator``, ``iterations``, ``converged``,
``completed``, ``waypoints_reached``, ``waypoints_total``,
``waypoint_error_mm_mean`` / ``_std``, ``step_error_mm_mean`` / ``_std``,
``relative_error_final`` (closed loop), ``relative_error_curve`` and
``motion_error_curve`` (replay, index k = after k moves; against the truth
``truth`` names), the same against each truth (``relative_error_final_central``,
``relative_error_curve_secant``, ...), ``moves_to_threshold``,
``replay_converged_at``, ``exploration_matches_recording``, ``error``);
``grasps.json`` (per grasp: the targets' Jacobian, true inverse Jacobian, its
condition number, ``truth`` (its kind), ``truths`` (both, with the secant's
return), the recorded exploration); ``curves.csv`` (the replay curves, long
format); ``runs.csv``; ``tables.md``; ``figures/convergence.png`` (relative
and motion error against moves, every grasp, every estimator) and one path
PNG per closed-loop run; ``runs/<run>/`` (each run's own outputs); with a
sweep, ``sweep.json`` (one record per grasp, estimator and k: the run's
record plus ``moves``, ``relative_error``, ``motion_error`` of the frozen
estimate) and ``sweep_priors/`` (the frozen estimates).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ijpf_drake.experiments import common
from ijpf_drake.experiments.writing import RunJob, execute_run, write_figures

#: The estimators compared, the paper's first.
ESTIMATOR_NAMES = ("particle_filter", "broyden", "rls", "kalman")

#: Display names.
ESTIMATOR_LABELS = {"particle_filter": "particle filter (paper)", "broyden": "Broyden",
                    "rls": "recursive least squares", "kalman": "Kalman filter"}


#: The kinds of truth (module docstring, "Truth, defined twice").
TRUTH_KINDS = ("central", "secant")

#: The paper's central-difference motor step (rad).
PAPER_TRUTH_STEP = 0.00025

#: The truth the targets use (``relative_error_curve``); the module docstring says why.
DEFAULT_TRUTH = "secant"


@dataclasses.dataclass(frozen=True)
class TrueJacobian:
    """A Jacobian of the simulated grasp around its settled state, and its inverse.

    Attributes:
        jacobian: (d, m), task-space change per motor radian (m/rad for position rows).
        inverse_jacobian: ``pinv(jacobian)``, (m, d).
        motor_goals: the settled grasp's goals (rad) the steps were taken from.
        step: the +/- goal step per motor (rad).
        settle_time: how long each step was held before the pose was read (s).
        kind: ``"central"`` (:func:`true_inverse_jacobian`) or ``"secant"``
            (:func:`secant_inverse_jacobian`).
        average_samples: true-pose samples averaged for each pose read (1 for
            ``"central"``).
        return_jacobian: ``"secant"`` only: the same central difference of
            the moves back to the settled goals (d, m); equal to ``jacobian``
            for a hand without hysteresis.
        return_offsets: ``"secant"`` only: (m, 2, d), the pose after moving
            motor ``i`` by ``+step`` (``[i, 0]``) or ``-step`` (``[i, 1]``)
            and back, less the pose before (m for position entries).
    """

    jacobian: np.ndarray
    inverse_jacobian: np.ndarray
    motor_goals: np.ndarray
    step: float
    settle_time: float
    kind: str = "central"
    average_samples: int = 1
    return_jacobian: np.ndarray | None = None
    return_offsets: np.ndarray | None = None

    @property
    def condition_number(self) -> float:
        """2-norm condition number of the Jacobian."""
        return float(np.linalg.cond(self.jacobian))

    def as_record(self) -> dict:
        """The JSON record of ``grasps.json`` (arrays as arrays)."""
        record = {"kind": self.kind, "jacobian": self.jacobian,
                  "inverse_jacobian": self.inverse_jacobian,
                  "condition_number": self.condition_number, "motor_goals": self.motor_goals,
                  "step": self.step, "settle_time": self.settle_time,
                  "average_samples": self.average_samples}
        if self.return_jacobian is not None:
            record.update(return_jacobian=self.return_jacobian,
                          return_offsets=self.return_offsets)
        return record


def _settled_branch(scenario):
    """(station, goals, a function that starts a simulator from a copy of the settled grasp)."""
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

    from ijpf_drake.run import AcquireSettledGrasp

    station, grasp_simulator, report = AcquireSettledGrasp(scenario)
    goals = np.asarray(report.motor_goals, dtype=float)

    def branch():
        simulator = Simulator(station, grasp_simulator.get_context().Clone())
        ApplySimulatorConfig(scenario.simulator_config, simulator)
        return simulator

    return station, goals, branch


def _check_steps(station, goals, step):
    lower, upper = np.asarray(station.motor_lower), np.asarray(station.motor_upper)
    if np.any(goals - step < lower) or np.any(goals + step > upper):
        raise ValueError(f"goals {goals!r} +/- step {step!r} leave the motor limits "
                         f"[{lower!r}, {upper!r}]")


def _hold_and_read(station, simulator, goals, *, hold: float, samples: int = 1,
                   period: float = 0.0) -> np.ndarray:
    """Holds ``goals`` for ``hold`` s, then averages ``samples`` true POM poses ``period`` apart."""
    from ijpf_drake.core.pose import average_poses

    context = simulator.get_mutable_context()
    station.GetInputPort("hand.position").FixValue(context, np.asarray(goals, dtype=float))
    pose_port = station.GetOutputPort("sim.pom_true_pose")
    start = context.get_time() + hold
    poses = []
    for sample in range(samples):
        simulator.AdvanceTo(start + sample * period)
        poses.append(np.array(pose_port.Eval(context), dtype=float))
    return poses[0] if samples == 1 else average_poses(np.array(poses))


def true_inverse_jacobian(scenario, *, step: float = PAPER_TRUTH_STEP,
                          settle_time: float | None = None) -> TrueJacobian:
    """Central differences of the POM's true pose around ``scenario``'s settled grasp.

    Uses :func:`ijpf_drake.run.AcquireSettledGrasp` (the same settled state a
    run starts from) and never changes it: each of the ``2 m`` steps starts
    from a copy of the settled context, holds ``goals +/- step`` on
    ``hand.position`` for ``settle_time`` and reads ``sim.pom_true_pose``;
    column ``i`` is ``pose_delta(p(-), p(+)) / (2 step)`` in the scenario's
    task space. A drift common to both steps cancels in the difference.
    The default step is the paper's, :data:`PAPER_TRUTH_STEP`.

    ``settle_time=None`` takes the scenario's control period
    (``controller.period``): the time one control step has to land, i.e. the
    Jacobian the controller is judged on. The simulated hand keeps creeping
    for seconds after a step, so a longer hold gives a somewhat larger
    Jacobian; the time used is recorded in the result.

    Raises:
        ValueError: ``step`` or ``settle_time`` not positive, or a step that
            leaves the motor goal limits.
    """
    from ijpf_drake.core.pose import pose_delta

    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"step must be a positive angle in radians, got {step!r}")
    if settle_time is None:
        settle_time = float(scenario.controller.period)
    if not (math.isfinite(settle_time) and settle_time > 0):
        raise ValueError(f"settle_time must be positive seconds, got {settle_time!r}")
    station, goals, branch = _settled_branch(scenario)
    _check_steps(station, goals, step)
    columns = []
    for motor in range(goals.size):
        poses = {}
        for sign in (+1.0, -1.0):
            moved = goals.copy()
            moved[motor] += sign * step
            poses[sign] = _hold_and_read(station, branch(), moved, hold=settle_time)
        columns.append(pose_delta(poses[-1.0], poses[+1.0], task_space=scenario.task_space)
                       / (2.0 * step))
    jacobian = np.stack(columns, axis=1)
    return TrueJacobian(jacobian=jacobian, inverse_jacobian=np.linalg.pinv(jacobian),
                        motor_goals=goals, step=float(step), settle_time=float(settle_time))


#: The motor step (rad) of the oracle prior's central differences (:func:`oracle_prior`).
ORACLE_STEP = 0.01

#: The oracle prior's std as a fraction of each entry (plus that of the largest).
ORACLE_STD_FRACTION = 1e-3


def oracle_prior(scenario, *, step: float = ORACLE_STEP,
                 std_fraction: float = ORACLE_STD_FRACTION, method: str = ""):
    """An "oracle" prior: ``scenario``'s settled grasp's own inverse Jacobian, nearly certain.

    A diagnostic that separates what identification gets wrong from what the
    grasp cannot reach: the mean is :func:`true_inverse_jacobian` with motor
    steps of ``step`` rad (held one control period), the std ``std_fraction``
    of each entry's magnitude plus that fraction of the largest one. Returns
    ``(prior, truth)``: an :class:`ijpf_drake.core.prior.InverseJacobianPrior`
    (``method`` is recorded in its metadata) and the :class:`TrueJacobian`.

    Raises:
        ValueError: a task space other than ``position``, a ``std_fraction``
            that is not a positive number, or a bad ``step``
            (:func:`true_inverse_jacobian`).
    """
    from ijpf_drake.core.prior import InverseJacobianPrior, PriorMetadata

    if scenario.task_space != "position":
        raise ValueError(f"the oracle prior is for task space 'position', the scenario has "
                         f"{scenario.task_space!r}")
    if not (math.isfinite(std_fraction) and std_fraction > 0):
        raise ValueError(f"std_fraction must be a positive number, got {std_fraction!r}")
    truth = true_inverse_jacobian(scenario, step=step)
    mean = truth.inverse_jacobian
    std = std_fraction * (np.abs(mean) + np.abs(mean).max())
    prior = InverseJacobianPrior(mean=mean, std=std, metadata=PriorMetadata(
        hand="yale_model_o", task_space="position", units="rad/m", n_samples=1,
        perturbation_rad=float(step),
        method=method or f"oracle: central differences of the settled "
                         f"{scenario.station.object_name} grasp"))
    return prior, truth


def secant_inverse_jacobian(scenario, *, amplitude: float | None = None,
                            dwell: float | None = None,
                            average_samples: int | None = None) -> TrueJacobian:
    """The secant Jacobian at the exploration amplitude, settled as exploration settles.

    For each motor ``i`` and sign ``s``, from a copy of the settled grasp
    (:func:`ijpf_drake.run.AcquireSettledGrasp`): the POM's true pose is
    averaged over ``average_samples`` samples one POM period apart at the
    settled goals (``p0``); motor ``i``'s goal moves by ``s * amplitude``,
    is held ``dwell`` s, and the pose is averaged again (``p1``); the goal
    returns to the settled one for another ``dwell`` and average (``p2``).
    Column ``i`` of ``jacobian`` is ``(delta(p0, p1 | +) - delta(p0, p1 | -))
    / (2 amplitude)``, of ``return_jacobian`` the same of the moves back
    (``delta(p1, p2)``, a move of ``-s * amplitude``), and
    ``return_offsets[i]`` holds ``delta(p0, p2)`` for both signs: where the
    POM is after moving and back (zero without hysteresis or creep).

    This is what one exploratory move of that size sees (the
    self-identification system waits ``exploration.dwell``, then averages
    ``exploration.average_samples`` POM samples), without the POM noise.
    The defaults are the scenario's: ``exploration.amplitude``,
    ``exploration.dwell``, ``exploration.average_samples`` and the POM's
    ``period``.

    Raises:
        ValueError: a non-positive amplitude, a negative dwell, fewer than one
            sample, or moves that leave the motor goal limits.
    """
    from ijpf_drake.core.pose import pose_delta

    exploration = scenario.exploration
    amplitude = float(exploration.amplitude if amplitude is None else amplitude)
    dwell = float(exploration.dwell if dwell is None else dwell)
    if average_samples is None:
        average_samples = exploration.average_samples
    if not (math.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"amplitude must be a positive angle in radians, got {amplitude!r}")
    if not (math.isfinite(dwell) and dwell >= 0):
        raise ValueError(f"dwell must be non-negative seconds, got {dwell!r}")
    if isinstance(average_samples, bool) or int(average_samples) != average_samples or (
            average_samples < 1):
        raise ValueError(f"average_samples must be an integer >= 1, got {average_samples!r}")
    average_samples = int(average_samples)
    period = float(getattr(scenario.pom, "period", 1.0 / 30.0))
    station, goals, branch = _settled_branch(scenario)
    _check_steps(station, goals, amplitude)
    task_space = scenario.task_space
    columns, back_columns, offsets = [], [], []
    for motor in range(goals.size):
        out, back, offset = {}, {}, []
        for sign in (+1.0, -1.0):
            simulator = branch()
            read = {"hold": dwell, "samples": average_samples, "period": period}
            before = _hold_and_read(station, simulator, goals, **{**read, "hold": 0.0})
            moved = goals.copy()
            moved[motor] += sign * amplitude
            after = _hold_and_read(station, simulator, moved, **read)
            returned = _hold_and_read(station, simulator, goals, **read)
            out[sign] = pose_delta(before, after, task_space=task_space)
            back[sign] = pose_delta(after, returned, task_space=task_space)
            offset.append(pose_delta(before, returned, task_space=task_space))
        columns.append((out[+1.0] - out[-1.0]) / (2.0 * amplitude))
        back_columns.append((back[-1.0] - back[+1.0]) / (2.0 * amplitude))
        offsets.append(offset)
    jacobian = np.stack(columns, axis=1)
    return TrueJacobian(jacobian=jacobian, inverse_jacobian=np.linalg.pinv(jacobian),
                        motor_goals=goals, step=amplitude, settle_time=dwell, kind="secant",
                        average_samples=average_samples,
                        return_jacobian=np.stack(back_columns, axis=1),
                        return_offsets=np.array(offsets))


def make_truth(kind: str, scenario, *, step: float = PAPER_TRUTH_STEP,
               settle_time: float | None = None) -> TrueJacobian:
    """The truth ``kind`` of :data:`TRUTH_KINDS` (``step``, ``settle_time``: the central one's)."""
    if kind == "central":
        return true_inverse_jacobian(scenario, step=step, settle_time=settle_time)
    if kind == "secant":
        return secant_inverse_jacobian(scenario)
    raise ValueError(f"unknown truth {kind!r}; expected one of {list(TRUTH_KINDS)!r}")


def motion_error(estimate, jacobian) -> float:
    """``||estimate @ jacobian - I||_F / sqrt(m)``: 0 when a control step lands exactly."""
    product = np.asarray(estimate, dtype=float) @ np.asarray(jacobian, dtype=float)
    return float(np.linalg.norm(product - np.eye(product.shape[0])) / math.sqrt(product.shape[0]))


def _never_converge(job) -> dict:
    """Filter overrides that keep the recording's filter from ever converging."""
    scenario = common.build_scenario(object_name=job.object_name, path_name=job.path_name,
                                     seed=job.seed, scenario_file=job.scenario_file,
                                     scenario_text=job.scenario_text)
    if scenario.filter.variant == "tempered":
        return {"tolerance": 1e-300, "patience": 1_000_000_000}
    return {"epsilon": 1e-300, "patience": 1_000_000_000}


def make_replay_estimator(name: str, scenario, prior, options: dict | None = None):
    """The estimator ``name`` exactly as the Diagram builds it for ``scenario``.

    ``particle_filter``: the scenario's filter options and the filter seed the
    self-identification system derives from ``scenario.random_seed``, so a
    replay of a run's moves reproduces the run's estimates. A baseline:
    :func:`ijpf_drake.core.estimators.make_estimator` with ``options``.
    """
    from ijpf_drake.core.estimators import ESTIMATORS, make_estimator
    from ijpf_drake.core.filters import make_filter
    from ijpf_drake.core.seeds import derive_rng
    from ijpf_drake.scenario import baseline_estimator_options, derived_chi_noise, filter_options

    if name == "particle_filter":
        options = filter_options(scenario.filter, derived_chi_noise=derived_chi_noise(scenario))
        variant = options.pop("variant")
        return make_filter(variant, prior, rng=derive_rng(int(scenario.random_seed), "filter"),
                           **options)
    if name in ESTIMATORS:
        # The filter's noise model, unless the options say otherwise: a fair comparison.
        return make_estimator(name, prior, **baseline_estimator_options(
            scenario.filter, options=options, derived_chi_noise=derived_chi_noise(scenario)))
    raise ValueError(f"unknown estimator {name!r}; expected one of {list(ESTIMATOR_NAMES)!r}")


def replay(estimator, moves: np.ndarray, chi_deltas: np.ndarray, truth: TrueJacobian,
           *, truths: dict | None = None) -> dict:
    """Feeds the moves one by one; the error curves (index k: after k moves) and more.

    ``relative_error_curve`` and ``motion_error_curve`` are against ``truth``;
    ``truths`` (``{kind: TrueJacobian}``) adds ``relative_error_curve_<kind>``
    and ``motion_error_curve_<kind>`` for each.
    """
    from ijpf_drake.core import metrics

    estimates = [estimator.estimate()]
    converged_at = None
    spreads = []
    for k in range(len(moves)):
        record = estimator.update(moves[k], chi_deltas[k])
        spreads.append(float(record.spread))
        estimates.append(estimator.estimate())
        if converged_at is None and estimator.converged:
            converged_at = k + 1
    return {
        "relative_error_curve": [metrics.relative_error(e, truth.inverse_jacobian)
                                 for e in estimates],
        "motion_error_curve": [motion_error(e, truth.jacobian) for e in estimates],
        "spread_curve": spreads,
        "replay_converged_at": converged_at,
        "estimates": estimates,
        **error_curves(estimates, truths or {}),
    }


def error_curves(estimates: Sequence[np.ndarray], truths: dict) -> dict:
    """``relative_error_curve_<kind>`` and ``motion_error_curve_<kind>`` of the estimates
    against each truth of ``truths`` (``{kind: TrueJacobian}``)."""
    from ijpf_drake.core import metrics

    curves = {}
    for kind, truth in truths.items():
        curves[f"relative_error_curve_{kind}"] = [
            metrics.relative_error(e, truth.inverse_jacobian) for e in estimates]
        curves[f"motion_error_curve_{kind}"] = [motion_error(e, truth.jacobian)
                                                for e in estimates]
    return curves


def moves_to_threshold(curve: Sequence[float], threshold: float) -> int | None:
    """The fewest moves k after which ``curve[j] <= threshold`` for every j >= k (None: never)."""
    curve = np.asarray(curve, dtype=float)
    above = np.nonzero(~(curve <= threshold))[0]
    if above.size == 0:
        return 0
    k = int(above[-1]) + 1
    return k if k < len(curve) else None


@dataclasses.dataclass(frozen=True)
class RecordJob:
    """The truth and the exploration recording of one grasp (picklable)."""

    object_name: str
    path_name: str
    seed: int
    record_moves: int
    truth_step: float
    truth_settle_time: float | None
    scenario_file: str | None = None
    scenario_text: str = "{}"
    run_dir: str | None = None
    truth: str = DEFAULT_TRUTH
    replay: bool = False


def record_grasp(job: RecordJob) -> dict:
    """Truth and recording of one grasp (module docstring, steps 1-2); errors are recorded."""
    import traceback

    result = {"object": job.object_name, "path": job.path_name, "seed": job.seed,
              "error": None}
    try:
        scenario = common.build_scenario(
            object_name=job.object_name, path_name=job.path_name, seed=job.seed,
            scenario_file=job.scenario_file, scenario_text=job.scenario_text)
        truths = {kind: make_truth(kind, scenario, step=job.truth_step,
                                   settle_time=job.truth_settle_time) for kind in TRUTH_KINDS}
    except Exception as error:
        result.update(error=f"truth: {type(error).__name__}: {error}",
                      traceback=traceback.format_exc(limit=8))
        return result
    result["truths"] = truths
    result["truth"] = truths[job.truth]
    recording = execute_run(RunJob(
        object_name=job.object_name, path_name=job.path_name, seed=job.seed,
        scenario_file=job.scenario_file, scenario_text=job.scenario_text,
        # Never converge: an exactly zero spread (a cloud collapsed onto one
        # particle) is below any epsilon, so patience is what rules it out.
        late_overrides={"filter": _never_converge(job),
                        "exploration": {"max_iterations": int(job.record_moves)}},
        run_dir=job.run_dir, tag="recording", replay=job.replay))
    if recording["record"]["error"]:
        result["error"] = "recording: " + recording["record"]["error"]
        return result
    result["moves"], result["chi_deltas"] = recording["exploration"]
    return result


def _estimator_overrides(name: str, options: dict) -> dict:
    if name == "particle_filter":
        return {"estimator": {"name": name}}
    return {"estimator": {"name": name, "options": {k: float(v) for k, v in options.items()}}}


def _matches(run: dict, grasp: dict) -> bool | None:
    moves, chi = run["exploration"]
    if "moves" not in grasp or len(moves) == 0:
        return None
    n = min(len(moves), len(grasp["moves"]))
    return bool(np.allclose(moves[:n], grasp["moves"][:n], rtol=0, atol=1e-12)
                and np.allclose(chi[:n], grasp["chi_deltas"][:n], rtol=0, atol=1e-12))


@dataclasses.dataclass
class ConvergenceResults:
    """What :func:`run_convergence` returns: ``records`` (``summary.json``), ``grasps``,
    ``aggregate`` (per estimator), ``tables`` (Markdown), ``out``, ``sweep``
    (``sweep.json``: one record per grasp, estimator and k), ``figures`` (the PNGs
    written: ``figures/convergence.png`` first, then one path per run), ``body`` (the
    tables without the title and the command: a results page's body)."""

    records: list[dict]
    grasps: list[dict]
    aggregate: list[dict]
    tables: str
    out: Path | None
    sweep: list[dict] = dataclasses.field(default_factory=list)
    figures: list[Path] = dataclasses.field(default_factory=list)
    body: str = ""


def _aggregate(records: list[dict], estimators: Sequence[str], checkpoints: Sequence[int],
               threshold: float) -> list[dict]:
    rows = []
    for name in estimators:
        mine = [r for r in records if r["estimator"] == name]
        ran = [r for r in mine if not r.get("error")]
        converged = [r for r in ran if r.get("converged")]
        steps = [r["step_error_mm_mean"] for r in ran if r.get("control_steps")]
        curves = [r["relative_error_curve"] for r in mine if r.get("relative_error_curve")]
        motion = [r["motion_error_curve"] for r in mine if r.get("motion_error_curve")]
        row = {
            "estimator": name, "grasps": len(mine), "runs_failed": len(mine) - len(ran),
            "converged": len(converged), "completed": sum(bool(r.get("completed")) for r in ran),
            "iterations": common.mean_std_or_nan([r["iterations"] for r in converged]),
            "waypoint_error_mm": common.mean_std_or_nan(
                [r["waypoint_error_mm_mean"] for r in ran]),
            "step_error_mm": [common.mean_std_or_nan([s[axis] for s in steps])
                              for axis in range(3)],
            "relative_error_final": common.mean_std_or_nan(
                [r.get("relative_error_final") for r in ran]),
            "moves_to_threshold": common.mean_std_or_nan(
                [r.get("moves_to_threshold") for r in mine]),
            "reached_threshold": sum(r.get("moves_to_threshold") is not None for r in mine
                                     if r.get("relative_error_curve")),
            "threshold": threshold,
            "relative_error_at": {k: common.mean_std_or_nan([c[k] for c in curves if len(c) > k])
                                  for k in checkpoints},
            "motion_error_at": {k: common.mean_std_or_nan([c[k] for c in motion if len(c) > k])
                                for k in checkpoints},
        }
        for kind in TRUTH_KINDS:
            for name in ("relative_error", "motion_error"):
                other = [r[f"{name}_curve_{kind}"] for r in mine
                         if r.get(f"{name}_curve_{kind}")]
                row[f"{name}_at_{kind}"] = {
                    k: common.mean_std_or_nan([c[k] for c in other if len(c) > k])
                    for k in checkpoints}
        rows.append(row)
    return rows


#: The title of ``tables.md`` and of the results page.
TITLE = "Convergence: particle filter against Broyden, RLS and Kalman (simulated)"


def format_tables(stats: list[dict], grasps: list[dict], *, command: str | None,
                  checkpoints: Sequence[int], threshold: float,
                  failures: Sequence[dict] = (), sweep: Sequence[dict] = (),
                  truth: str = DEFAULT_TRUTH) -> str:
    """The Markdown of ``tables.md`` (``failures``: run records that raised; ``sweep``:
    the sweep's statistics; ``truth``: the kind the targets use); ``command=None``:
    without the title and the command line (a results page has both)."""
    lines = [] if command is None else [f"# {TITLE}", "", f"Command: `{command}`", ""]
    lines += [f"{len(grasps)} grasps: "
             + ", ".join(f"{g['object']}/{g['path']}/seed {g['seed']}"
                         + (f" (failed: {g['error']})" if g.get("error") else
                            f" (cond(J) {g['condition_number']:.1f})")
                         for g in grasps) + ".", "",
             "## Closed loop: self-identify by the estimator's own rule, then write", "",
             "Iterations: exploratory moves until the estimator declared convergence "
             "(converged runs). Step error: per-step absolute error per axis, mean over runs "
             "of each run's mean. Relative error: `||B - J+||_F / ||J+||_F` of the estimate "
             f"the controller used, against the {_TRUTH_TEXT[truth]}.",
             ""]
    rows = []
    for row in stats:
        step = " / ".join(f"{m:.3f}" if np.isfinite(m) else "n/a" for m, _ in row["step_error_mm"])
        rows.append([ESTIMATOR_LABELS.get(row["estimator"], row["estimator"]),
                     f"{row['converged']}/{row['grasps']}",
                     common.format_pm(*row["iterations"], 2),
                     f"{row['completed']}/{row['grasps']}",
                     common.format_pm(*row["waypoint_error_mm"]), step,
                     common.format_pm(*row["relative_error_final"])])
    lines.append(common.markdown_table(
        ["estimator", "converged", "iterations", "completed path", "waypoint error mm",
         "step error mm (x / y / z)", "relative error"], rows))
    lines += ["", "## Replay: the same recorded moves fed to every estimator", "",
              f"Relative error after k moves (mean ± std over grasps; k = 0 is the prior "
              f"mean); moves to ≤ {threshold:.0%}: the fewest moves after which the "
              "relative error stays at or below it (grasps that reached it).", ""]
    rows = []
    for row in stats:
        rows.append([ESTIMATOR_LABELS.get(row["estimator"], row["estimator"])]
                    + [common.format_pm(*row["relative_error_at"][k]) for k in checkpoints]
                    + [f"{common.format_pm(*row['moves_to_threshold'], 1)} "
                       f"({row['reached_threshold']}/{row['grasps']})"])
    lines.append(common.markdown_table(
        ["estimator"] + [f"k = {k}" for k in checkpoints] + [f"moves to ≤ {threshold:.0%}"],
        rows))
    lines += ["", "Motion error `||B J - I||_F / sqrt(m)` after k moves (mean ± std):", ""]
    rows = [[ESTIMATOR_LABELS.get(row["estimator"], row["estimator"])]
            + [common.format_pm(*row["motion_error_at"][k]) for k in checkpoints]
            for row in stats]
    lines.append(common.markdown_table(["estimator"] + [f"k = {k}" for k in checkpoints], rows))
    for kind in TRUTH_KINDS:
        rows = [[ESTIMATOR_LABELS.get(row["estimator"], row["estimator"])]
                + [f"{common.format_pm(*row[f'relative_error_at_{kind}'][k])} / "
                   f"{common.format_pm(*row[f'motion_error_at_{kind}'][k])}"
                   for k in checkpoints]
                for row in stats if f"relative_error_at_{kind}" in row]
        if rows:
            lines += ["", f"Against the {_TRUTH_TEXT[kind]}: relative error / motion error "
                      "after k moves (mean ± std):", ""]
            lines.append(common.markdown_table(
                ["estimator"] + [f"k = {k}" for k in checkpoints], rows))
    if sweep:
        moves = sorted({k for row in sweep for k in row["by_moves"]})
        lines += ["", "## Sweep: the controller with the estimate after k recorded moves", "",
                  "Each cell: runs that completed the path / runs (waypoint error mm, mean "
                  "over runs). Fewest moves: the smallest k from which every larger k of the "
                  "sweep completed (mean over the grasps where one exists).", ""]
        rows = []
        for row in sweep:
            cells = []
            for k in moves:
                cell = row["by_moves"].get(k)
                cells.append("—" if cell is None else
                             f"{cell['completed']}/{cell['runs']} "
                             f"({common.format_pm(*cell['waypoint_error_mm'])})")
            rows.append([ESTIMATOR_LABELS.get(row["estimator"], row["estimator"])] + cells
                        + [f"{common.format_pm(*row['fewest_moves'], 1)} "
                           f"({row['grasps_completing']}/{row['grasps']})"])
        lines.append(common.markdown_table(
            ["estimator"] + [f"k = {k}" for k in moves] + ["fewest moves"], rows))
    if failures:
        lines += ["", "## Runs that failed", ""]
        lines.append(common.markdown_table(
            ["object", "path", "seed", "estimator", "error"],
            [[r["object"], r["path"], r["seed"], r["estimator"], r["error"]] for r in failures]))
    return "\n".join(lines) + "\n"


#: How the tables name each truth.
_TRUTH_TEXT = {
    "central": "plant's central-difference inverse Jacobian (`truth_step`, held one control "
               "period)",
    "secant": "plant's secant inverse Jacobian at the exploration amplitude (settled as "
              "exploration settles)",
}


def _plot_curves(records: list[dict], estimators: Sequence[str], filename: Path,
                 threshold: float) -> None:
    plt = common.pyplot()
    figure, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    colours = dict(zip(ESTIMATOR_NAMES, ("tab:green", "tab:blue", "tab:orange", "tab:purple")))
    for index, name in enumerate(estimators):
        colour = colours.get(name, f"C{index}")
        for axis, key in zip(axes, ("relative_error_curve", "motion_error_curve")):
            curves = [r[key] for r in records if r["estimator"] == name and r.get(key)]
            if not curves:
                continue
            for curve in curves:
                axis.plot(range(len(curve)), curve, color=colour, alpha=0.25, linewidth=0.8)
            length = min(len(c) for c in curves)
            median = np.median(np.array([c[:length] for c in curves]), axis=0)
            axis.plot(range(length), median, color=colour, linewidth=2.0,
                      label=ESTIMATOR_LABELS.get(name, name))
    axes[0].axhline(threshold, color="grey", linestyle="--", linewidth=0.8)
    axes[0].set_ylabel("relative error ||B - J+|| / ||J+||")
    axes[1].set_ylabel("motion error ||B J - I|| / sqrt(m)")
    for axis in axes:
        axis.set_yscale("log")
        axis.set_xlabel("exploratory moves k")
        axis.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    figure.suptitle("replay of the recorded exploration: thin = one grasp, thick = median",
                    fontsize=9)
    figure.tight_layout()
    figure.savefig(filename, dpi=130)
    plt.close(figure)


def run_convergence(*, objects=None, paths=None, seeds=1, out=None, workers: int | None = None,
                    estimators: Sequence[str] | str = ESTIMATOR_NAMES,
                    estimator_options: dict | None = None, record_moves: int = 20,
                    truth: str = DEFAULT_TRUTH, truth_step: float = PAPER_TRUTH_STEP,
                    truth_settle_time: float | None = None,
                    error_threshold: float = 0.2, checkpoints: Sequence[int] = (1, 3, 5, 10, 20),
                    sweep_moves: Sequence[int] = (),
                    cross: bool = False, scenario_file=None, scenario_text: str = "{}",
                    progress: bool = True, figures: bool = True,
                    command: str = "(Python API)", executor=None,
                    replay_html: bool = False, on_checked=None) -> ConvergenceResults:
    """Runs the comparison (module docstring) and writes ``out``.

    Args:
        objects, paths, cross, seeds: the grasps, as for
            :func:`ijpf_drake.experiments.writing.run_writing` (default: the
            paper's pairs, seed 0).
        out: output folder (None: write nothing).
        workers: worker processes (None: one per core).
        estimators: names of :data:`ESTIMATOR_NAMES` (list or comma-separated).
        estimator_options: ``{name: {option: value}}`` for the baselines
            (numbers only, as the scenario's ``estimator.options``).
        record_moves: length of the recorded exploration (>= 1).
        truth: the truth the targets use (``relative_error_curve``,
            ``relative_error_final``, the tables), one of :data:`TRUTH_KINDS`;
            both are computed and reported (``..._central``, ``..._secant``).
        truth_step, truth_settle_time: the central differences of
            :func:`true_inverse_jacobian` (settle time None: the control period).
        error_threshold: the relative error of "moves to threshold", in (0, 1].
        checkpoints: the k of the replay table (each <= ``record_moves``).
        sweep_moves: the k of the sweep (module docstring; empty: no sweep),
            each in 1..``record_moves``; costs one run per grasp, estimator
            and k.
        scenario_file, scenario_text: as for ``run_writing``.
        executor: run the jobs on this executor (e.g. a Dask cluster's,
            :func:`ijpf_drake.cluster.open_executor`) instead of local
            processes. The sweep's frozen priors are files under ``out``:
            with ``sweep_moves``, remote workers need ``out`` on a shared disk.
        replay_html: each run also writes its ``replay.html``.
        on_checked: called once every input has been checked, before the first
            simulation (the command layer marks there that a later error is a
            fault of the run, not bad input).

    An interrupted comparison resumes: the finished jobs are kept in
    ``out/.resume/`` until the outputs are written (as for ``run_writing``).

    Raises:
        ValueError: an unknown estimator, object or path, or a bad number.
    """
    estimators = [e.strip() for e in (estimators.split(",") if isinstance(estimators, str)
                                      else estimators) if e.strip()]
    unknown = [e for e in estimators if e not in ESTIMATOR_NAMES]
    if unknown or not estimators:
        raise ValueError(f"unknown estimators {unknown or estimators!r}; expected names of "
                         f"{list(ESTIMATOR_NAMES)!r}")
    estimator_options = dict(estimator_options or {})
    for name in estimator_options:
        if name not in ESTIMATOR_NAMES or name == "particle_filter":
            raise ValueError(f"estimator_options are for the baselines "
                             f"{list(ESTIMATOR_NAMES[1:])!r}, got {name!r} (the particle "
                             "filter's options are the scenario's filter: section)")
    if isinstance(record_moves, bool) or not isinstance(record_moves, int) or record_moves < 1:
        raise ValueError(f"record_moves must be an integer >= 1, got {record_moves!r}")
    if truth not in TRUTH_KINDS:
        raise ValueError(f"unknown truth {truth!r}; expected one of {list(TRUTH_KINDS)!r}")
    truth_kind = truth
    if not (0 < error_threshold <= 1):
        raise ValueError(f"error_threshold must be in (0, 1], got {error_threshold!r}")
    checkpoints = sorted({int(k) for k in checkpoints if 0 <= int(k) <= record_moves})
    sweep_moves = sorted({int(k) for k in sweep_moves})
    if any(not 1 <= k <= record_moves for k in sweep_moves):
        raise ValueError(f"sweep_moves must lie in 1..record_moves={record_moves!r}, got "
                         f"{sweep_moves!r}")
    pairs = common.resolve_pairs(objects, paths, cross=cross)
    seed_list = common.resolve_seeds(seeds)
    out = None if out is None else Path(out)
    file = None if scenario_file is None else str(scenario_file)
    for name, path in pairs:
        common.build_scenario(object_name=name, path_name=path, seed=seed_list[0],
                              scenario_file=scenario_file, scenario_text=scenario_text)
    if on_checked is not None:
        on_checked()
    grasp_keys = [(name, path, seed) for name, path in pairs for seed in seed_list]

    def run_dir(name, path, seed, suffix):
        return None if out is None else str(out / "runs" / common.run_name(name, path, seed,
                                                                            suffix))

    record_jobs = [RecordJob(object_name=n, path_name=p, seed=s, record_moves=record_moves,
                             truth_step=truth_step, truth_settle_time=truth_settle_time,
                             truth=truth_kind,
                             scenario_file=file, scenario_text=scenario_text,
                             run_dir=run_dir(n, p, s, "recording"),
                             replay=replay_html and out is not None)
                   for n, p, s in grasp_keys]
    loop_jobs = [RunJob(object_name=n, path_name=p, seed=s, scenario_file=file,
                       scenario_text=scenario_text,
                       overrides=_estimator_overrides(e, estimator_options.get(e, {})),
                       run_dir=run_dir(n, p, s, e), tag=e,
                       replay=replay_html and out is not None)
                for n, p, s in grasp_keys for e in estimators]
    resume = None if out is None else out / ".resume"
    # One pool for both kinds of job: _dispatch tells them apart.
    outcomes = common.run_jobs(_dispatch, record_jobs + loop_jobs, workers=workers,
                               progress=progress, description="convergence",
                               executor=executor, resume_dir=resume)
    grasps, runs = outcomes[:len(record_jobs)], outcomes[len(record_jobs):]

    records = []
    replay_estimates: dict[tuple[int, str], list[np.ndarray]] = {}
    for index, run in enumerate(runs):
        grasp = grasps[index // len(estimators)]
        record = dict(run["record"])
        record["estimator"] = loop_jobs[index].tag
        record["grasp_error"] = grasp["error"]
        record["exploration_matches_recording"] = _matches(run, grasp)
        if "truth" in grasp:
            truth = grasp["truth"]
            from ijpf_drake.core import metrics

            if run["estimate"] is not None and not record["error"]:
                record["relative_error_final"] = metrics.relative_error(
                    run["estimate"], truth.inverse_jacobian)
                record["motion_error_final"] = motion_error(run["estimate"], truth.jacobian)
                for kind, other in grasp["truths"].items():
                    record[f"relative_error_final_{kind}"] = metrics.relative_error(
                        run["estimate"], other.inverse_jacobian)
                    record[f"motion_error_final_{kind}"] = motion_error(run["estimate"],
                                                                        other.jacobian)
        if "moves" in grasp:
            scenario = common.build_scenario(
                object_name=record["object"], path_name=record["path"], seed=record["seed"],
                scenario_file=scenario_file, scenario_text=scenario_text)
            prior = _load_prior(scenario)
            estimator = make_replay_estimator(record["estimator"], scenario, prior,
                                              estimator_options.get(record["estimator"]))
            curves = replay(estimator, grasp["moves"], grasp["chi_deltas"], grasp["truth"],
                            truths=grasp["truths"])
            replay_estimates[(index // len(estimators), record["estimator"])] = \
                curves["estimates"]
            record["truth"] = truth_kind
            for key in ("relative_error_curve", "motion_error_curve", "spread_curve",
                        "replay_converged_at") + tuple(
                    f"{name}_curve_{kind}" for kind in grasp["truths"]
                    for name in ("relative_error", "motion_error")):
                record[key] = curves[key]
            record["moves_to_threshold"] = moves_to_threshold(curves["relative_error_curve"],
                                                              error_threshold)
            iterations = record.get("iterations")
            if record.get("converged") and iterations is not None and \
                    iterations < len(curves["estimates"]) and run["estimate"] is not None:
                record["replay_matches_closed_loop"] = bool(np.allclose(
                    curves["estimates"][iterations], run["estimate"], rtol=1e-9, atol=1e-9))
        records.append(record)
    grasp_records = []
    for grasp in grasps:
        entry = {key: grasp[key] for key in ("object", "path", "seed", "error")}
        if "truth" in grasp:
            truth = grasp["truth"]
            entry.update(jacobian=truth.jacobian, inverse_jacobian=truth.inverse_jacobian,
                         condition_number=truth.condition_number, motor_goals=truth.motor_goals,
                         truth_step=truth.step, truth_settle_time=truth.settle_time,
                         truth=truth_kind,
                         truths={kind: t.as_record() for kind, t in grasp["truths"].items()})
        if "moves" in grasp:
            entry.update(moves=grasp["moves"], chi_deltas=grasp["chi_deltas"])
        grasp_records.append(entry)
    sweep_records, sweep_runs = _run_sweep(
        sweep_moves=sweep_moves, grasp_keys=grasp_keys, grasps=grasps,
        estimators=estimators, replay_estimates=replay_estimates, out=out, file=file,
        scenario_text=scenario_text, workers=workers, progress=progress, run_dir=run_dir,
        executor=executor, resume_dir=resume, replay_html=replay_html and out is not None)
    stats = _aggregate(records, estimators, checkpoints, error_threshold)
    sweep_stats = _aggregate_sweep(sweep_records, estimators, sweep_moves)
    table_options = dict(checkpoints=checkpoints, threshold=error_threshold,
                         failures=[r for r in records + sweep_records if r.get("error")],
                         sweep=sweep_stats, truth=truth_kind)
    tables = format_tables(stats, grasp_records, command=command, **table_options)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        common.write_json(out / "summary.json", records)
        common.write_json(out / "grasps.json", grasp_records)
        common.write_json(out / "aggregate.json", {"estimators": stats, "sweep": sweep_stats})
        if sweep_records:
            common.write_json(out / "sweep.json", sweep_records)
        columns = ["relative_error", "motion_error"] + [
            f"{name}_{kind}" for kind in TRUTH_KINDS for name in ("relative_error",
                                                                   "motion_error")]
        common.write_csv(out / "curves.csv", ["object", "path", "seed", "estimator", "moves"]
                         + columns,
                         ([r["object"], r["path"], r["seed"], r["estimator"], k]
                          + [r.get(f"{column.replace('_error', '_error_curve', 1)}",
                                   [float("nan")] * (k + 1))[k] for column in columns]
                          for r in records if r.get("relative_error_curve")
                          for k in range(len(r["relative_error_curve"]))))
        common.write_csv(out / "runs.csv",
                         ["object", "path", "seed", "estimator", "converged", "iterations",
                          "completed", "waypoints_reached", "waypoints_total",
                          "waypoint_error_mm_mean", "relative_error_final",
                          "moves_to_threshold", "replay_converged_at", "error"],
                         ([r["object"], r["path"], r["seed"], r["estimator"], r.get("converged"),
                           r.get("iterations"), r.get("completed"), r.get("waypoints_reached"),
                           r.get("waypoints_total"), r.get("waypoint_error_mm_mean"),
                           r.get("relative_error_final"), r.get("moves_to_threshold"),
                           r.get("replay_converged_at"), r.get("error") or ""]
                          for r in records))
        (out / "tables.md").write_text(tables)
        written = []
        if figures:
            (out / "figures").mkdir(parents=True, exist_ok=True)
            _plot_curves(records, estimators, out / "figures" / "convergence.png",
                         error_threshold)
            written = [out / "figures" / "convergence.png"] + write_figures(
                runs + sweep_runs, out / "figures", combined=False)
        common.remove_resume_dir(resume)
    else:
        written = []
    return ConvergenceResults(records=records, grasps=grasp_records, aggregate=stats,
                              tables=tables, out=out, sweep=sweep_records, figures=written,
                              body=format_tables(stats, grasp_records, command=None,
                                                 **table_options))


def _freeze_prior(estimate: np.ndarray, path: Path, task_space: str, note: str) -> None:
    """A prior file whose draws are all ``estimate`` to 1e-6 relative (the sweep)."""
    from ijpf_drake.core.prior import InverseJacobianPrior, PriorMetadata

    std = 1e-6 * np.abs(estimate) + 1e-9 * max(float(np.abs(estimate).max()), 1.0)
    path.parent.mkdir(parents=True, exist_ok=True)
    InverseJacobianPrior(mean=estimate, std=std, metadata=PriorMetadata(
        hand="yale_model_o", task_space=task_space, units="rad/m", n_samples=0,
        perturbation_rad=0.0, method=f"ijpf experiment convergence sweep: {note}")).save(path)


def _run_sweep(*, sweep_moves, grasp_keys, grasps, estimators, replay_estimates, out, file,
               scenario_text, workers, progress, run_dir, executor=None, resume_dir=None,
               replay_html=False) -> tuple[list[dict], list[dict]]:
    """The sweep's runs (module docstring): records and raw runs."""
    if not sweep_moves:
        return [], []
    import tempfile

    from ijpf_drake.core import metrics

    folder = Path(out) / "sweep_priors" if out is not None else Path(
        tempfile.mkdtemp(prefix="ijpf_sweep_"))
    jobs, keys = [], []
    for grasp_index, (name, path, seed) in enumerate(grasp_keys):
        grasp = grasps[grasp_index]
        if "truth" not in grasp or "moves" not in grasp:
            continue
        scenario = common.build_scenario(object_name=name, path_name=path, seed=seed,
                                         scenario_file=file, scenario_text=scenario_text)
        for estimator in estimators:
            estimates = replay_estimates.get((grasp_index, estimator))
            if estimates is None:
                continue
            for k in sweep_moves:
                if k >= len(estimates):
                    continue
                tag = f"{estimator}_k{k}"
                prior_path = folder / (common.run_name(name, path, seed, tag) + ".npz")
                _freeze_prior(estimates[k], prior_path, scenario.task_space,
                              f"{estimator} after {k} moves, {name}/{path}/seed {seed}")
                jobs.append(RunJob(
                    object_name=name, path_name=path, seed=seed, scenario_file=file,
                    scenario_text=scenario_text, run_dir=run_dir(name, path, seed, tag),
                    tag=tag, replay=replay_html, late_overrides={
                        "prior_file": str(prior_path),
                        "estimator": {"name": "particle_filter"},
                        "filter": {"variant": "classic", "n_particles": 100,
                                   "epsilon": 1e300, "patience": 1}}))
                keys.append((grasp_index, estimator, k, estimates[k]))
    runs = common.run_jobs(execute_run, jobs, workers=workers, progress=progress,
                           description="convergence sweep", executor=executor,
                           resume_dir=resume_dir)
    records = []
    for (grasp_index, estimator, k, estimate), run in zip(keys, runs):
        truth = grasps[grasp_index]["truth"]
        record = dict(run["record"])
        record.update(estimator=estimator, moves=k,
                      relative_error=metrics.relative_error(estimate,
                                                            truth.inverse_jacobian),
                      motion_error=motion_error(estimate, truth.jacobian))
        records.append(record)
    return records, runs


def _aggregate_sweep(records: list[dict], estimators: Sequence[str],
                     sweep_moves: Sequence[int]) -> list[dict]:
    rows = []
    for name in estimators:
        mine = [r for r in records if r["estimator"] == name]
        if not mine:
            continue
        cells = {}
        for k in sweep_moves:
            at_k = [r for r in mine if r["moves"] == k]
            cells[k] = {"runs": len(at_k),
                        "completed": sum(bool(r.get("completed")) for r in at_k),
                        "waypoint_error_mm": common.mean_std_or_nan(
                            [r.get("waypoint_error_mm_mean") for r in at_k])}
        fewest = []
        for grasp in {(r["object"], r["path"], r["seed"]) for r in mine}:
            done = {r["moves"]: bool(r.get("completed")) for r in mine
                    if (r["object"], r["path"], r["seed"]) == grasp}
            ks = sorted(done)
            good = [k for i, k in enumerate(ks) if all(done[j] for j in ks[i:])]
            fewest.append(good[0] if good else None)
        rows.append({"estimator": name, "by_moves": cells,
                     "fewest_moves": common.mean_std_or_nan(fewest),
                     "grasps_completing": sum(f is not None for f in fewest),
                     "grasps": len(fewest)})
    return rows


def _dispatch(job):
    """The worker function of the pool: a recording or a closed-loop run."""
    return record_grasp(job) if isinstance(job, RecordJob) else execute_run(job)


def _load_prior(scenario):
    from ijpf_drake.core.pose import task_space_dimension
    from ijpf_drake.core.prior import InverseJacobianPrior
    from ijpf_drake.diagram import ResolvePath

    return InverseJacobianPrior.load(ResolvePath(scenario.prior_file),
                                     n_task=task_space_dimension(scenario.task_space))
