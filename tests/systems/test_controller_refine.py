"""The controller's online refinement of the inverse Jacobian (``refine``) on the
linear stand-in hand: a wrong estimate is corrected by the control steps."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from ijpf_drake.core.paths import make_path
from ijpf_drake.scenario import GroundTruthPom
from ijpf_drake.systems.controller import InverseJacobianController
from ijpf_drake.systems.particle_filter import Phase
from ijpf_drake.systems.pom_estimator import GroundTruthPomEstimator
from tests.systems.linear_hand import LinearHand, controller_config, tempered_posterior

LOWER = np.zeros(3)
UPPER = np.full(3, 2.0)
START = np.ones(3)
# A coupled forward Jacobian (m/rad) and a wrong estimate of it: one column
# 2.5 times too small, another 1.6 times too large, a coupling left out.
JACOBIAN = np.array([[8.0, -3.0, 1.0], [2.0, 10.0, -2.0], [1.0, 2.0, 6.0]]) * 1e-3
WRONG = JACOBIAN @ np.diag([0.4, 1.6, 1.0])
WRONG[0, 2] = 0.0
PATH = make_path("square", size=0.002, spacing=0.0005)
# A faster refinement than the default: ten times the initial covariance and its bound.
FAST_RLS = dict(forgetting=0.9, initial_covariance=10.0, max_covariance=100.0)


def _connect(builder, hand, pom, controller, *, estimate):
    """Hand -> POM -> controller -> hand, the controller converged on ``estimate``."""
    builder.Connect(hand.GetOutputPort("pom.true_pose"), pom.GetInputPort("pom.true_pose"))
    builder.Connect(pom.GetOutputPort("pom.pose"), controller.GetInputPort("pom.pose"))
    builder.Connect(pom.GetOutputPort("pom.valid"), controller.GetInputPort("pom.valid"))
    for name, value in (("ijpf.inverse_jacobian", estimate.ravel()),
                        ("ijpf.converged", [1.0]), ("ijpf.motor_goals", START)):
        source = builder.AddSystem(ConstantVectorSource(np.asarray(value, dtype=float)))
        builder.Connect(source.get_output_port(), controller.GetInputPort(name))
    builder.Connect(controller.GetOutputPort("controller.motor_goals"),
                    hand.GetInputPort("hand.position"))


def run(refine: str, options: dict | None = None, *, seed: int = 0, posterior=None):
    """The controller on the linear hand from the wrong estimate; ``posterior`` (refine
    ``particle_filter``): the self-identification's filter it is handed."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.primitives import ConstantValueSource

    builder = DiagramBuilder()
    hand = builder.AddNamedSystem("hand", LinearHand(jacobian=JACOBIAN, initial_motors=START))
    pom = builder.AddNamedSystem("pom", GroundTruthPomEstimator(
        config=GroundTruthPom(position_noise=2e-5, period=0.01), random_seed=seed))
    controller = builder.AddNamedSystem("controller", InverseJacobianController(
        waypoints=PATH, motor_lower=LOWER, motor_upper=UPPER, config=controller_config(
            period=0.1, tolerance=2e-4, max_step=0.05, max_steps_per_waypoint=40,
            refine=refine, refine_options=options or {})))
    _connect(builder, hand, pom, controller, estimate=np.linalg.inv(WRONG))
    if posterior is not None:
        source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(posterior)))
        builder.Connect(source.get_output_port(), controller.GetInputPort("ijpf.posterior"))
    simulator = Simulator(builder.Build())
    context = controller.GetMyContextFromRoot(simulator.get_context())
    while (controller.get_state(context).phase != Phase.DONE
           and simulator.get_context().get_time() < 40.0):
        simulator.AdvanceTo(simulator.get_context().get_time() + 0.5)
    return controller.get_state(context)


def relative_error(inverse_jacobian) -> float:
    truth = np.linalg.inv(JACOBIAN)
    return float(np.linalg.norm(inverse_jacobian - truth) / np.linalg.norm(truth))


def test_without_refinement_the_estimate_is_kept():
    state = run("none")
    assert state.phase == Phase.DONE and state.fault is None
    assert state.refinements == 0
    np.testing.assert_array_equal(state.inverse_jacobian, np.linalg.inv(WRONG))


@pytest.mark.parametrize("refine, options", [
    ("rls", FAST_RLS),
    ("kalman", dict(initial_std=3e-3, process_noise=1e-4, measurement_noise=3e-5)),
])
def test_refinement_corrects_a_wrong_estimate_and_writes_in_fewer_steps(refine, options):
    kept = run("none")
    refined = run(refine, options)
    assert refined.phase == Phase.DONE and refined.fault is None
    assert len(refined.waypoints) == len(kept.waypoints) == len(PATH)
    assert refined.refinements >= len(refined.steps) - 5
    # The wrong estimate is 80 % off; the refined one ends within 30 %.
    assert relative_error(np.linalg.inv(WRONG)) > 0.5
    assert relative_error(refined.inverse_jacobian) < 0.3
    assert len(refined.steps) < 0.8 * len(kept.steps)


def test_the_default_refinement_moves_the_identified_estimate_slowly():
    # REFINE_DEFAULTS weigh the identified estimate like a couple of hundred
    # steps at first: it is still corrected on the way, and the path takes
    # fewer steps than with the estimate kept, but less of the error goes
    # than with the faster settings above.
    kept = run("none")
    default = run("rls")
    fast = run("rls", FAST_RLS)
    assert default.phase == Phase.DONE and default.fault is None
    assert len(default.waypoints) == len(PATH)
    start = relative_error(np.linalg.inv(WRONG))
    assert relative_error(fast.inverse_jacobian) < relative_error(default.inverse_jacobian)
    assert relative_error(default.inverse_jacobian) < 0.7 * start
    assert len(fast.steps) < len(default.steps) < len(kept.steps)


def test_bad_refinement_settings_are_rejected_at_construction():
    common = dict(waypoints=np.zeros((1, 3)), motor_lower=LOWER, motor_upper=UPPER)
    with pytest.raises(ValueError, match="refine must be 'none', 'particle_filter' or one of"):
        InverseJacobianController(config=controller_config(refine="newton"), **common)
    with pytest.raises(ValueError, match="forgetting"):
        InverseJacobianController(config=controller_config(
            refine="rls", refine_options=dict(forgetting=1.5)), **common)
    with pytest.raises(ValueError, match="initial_std"):
        InverseJacobianController(config=controller_config(refine="kalman"), **common)
    with pytest.raises(ValueError, match="refine_min_move must be"):
        InverseJacobianController(config=controller_config(refine="rls", refine_min_move=-1.0),
                                  **common)


def test_the_innovation_gate_leaves_a_jump_out_of_the_refinement():
    from ijpf_drake.core.estimators import RecursiveLeastSquaresEstimator
    from ijpf_drake.systems.controller import ControllerState, ControlStep

    controller = InverseJacobianController(
        waypoints=np.zeros((1, 3)), motor_lower=LOWER, motor_upper=UPPER,
        config=controller_config(refine="rls",
                                 refine_options=dict(forgetting=0.9, initial_covariance=10.0),
                                 refine_max_innovation=1e-3))
    start = np.array([0.0, 0.0, 0.06, 1.0, 0.0, 0.0, 0.0])
    command = np.array([0.05, 0.0, 0.0])

    def state_after(move):
        state = ControllerState(phase=Phase.CONTROL, inverse_jacobian=np.linalg.inv(JACOBIAN))
        state.refiner = RecursiveLeastSquaresEstimator(JACOBIAN, forgetting=0.9,
                                                       initial_covariance=10.0)
        state.steps.append(ControlStep(time=0.0, waypoint_index=0, target=start[:3],
                                       position=start[:3], command=command, saturated=False,
                                       pose=start))
        pose = start.copy()
        pose[:3] += move
        controller._refine_from_last_step(state, pose)
        return state

    # A move 0.2 mm off its prediction is used; a 3 mm jump (a slip) is not.
    used = state_after(JACOBIAN @ command + np.array([2e-4, 0.0, 0.0]))
    assert (used.refinements, used.refinements_rejected) == (1, 0)
    assert not np.allclose(used.inverse_jacobian, np.linalg.inv(JACOBIAN))
    jump = state_after(JACOBIAN @ command + np.array([0.0, 0.0, 3e-3]))
    assert (jump.refinements, jump.refinements_rejected) == (0, 1)
    np.testing.assert_array_equal(jump.inverse_jacobian, np.linalg.inv(JACOBIAN))
    with pytest.raises(ValueError, match="refine_max_innovation must be"):
        InverseJacobianController(
            waypoints=np.zeros((1, 3)), motor_lower=LOWER, motor_upper=UPPER,
            config=controller_config(refine="rls", refine_max_innovation=0.0))


def run_to_slack(min_tension: float, **options):
    """Motor 0's tendon goes slack at 0.8 rad; the single waypoint needs that motor
    loosened by 0.3 rad, past the slack. Returns the controller's state and the
    lowest goal motor 0 was sent."""
    slack = np.array([0.8, -np.inf, -np.inf])
    builder = DiagramBuilder()
    hand = builder.AddNamedSystem("hand", LinearHand(
        jacobian=JACOBIAN, initial_motors=START, slack_angle=slack, lag_fraction=0.1))
    pom = builder.AddNamedSystem("pom", GroundTruthPomEstimator(
        config=GroundTruthPom(position_noise=0.0, period=0.01), random_seed=0))
    controller = builder.AddNamedSystem("controller", InverseJacobianController(
        waypoints=(JACOBIAN[:, 0] * -0.3)[None, :], motor_lower=LOWER, motor_upper=UPPER,
        config=controller_config(period=0.1, tolerance=2e-4, max_step=0.05,
                                 max_steps_per_waypoint=40, min_tension=min_tension,
                                 **options)))
    _connect(builder, hand, pom, controller, estimate=np.linalg.inv(JACOBIAN))
    builder.Connect(hand.GetOutputPort("hand.position_measured"),
                    controller.GetInputPort("hand.position_measured"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.3)  # the servo settles to its lag before control starts
    context = controller.GetMyContextFromRoot(simulator.get_context())
    lowest = np.inf
    while (controller.get_state(context).phase != Phase.DONE
           and simulator.get_context().get_time() < 10.0):
        simulator.AdvanceTo(simulator.get_context().get_time() + 0.1)
        goals = controller.GetOutputPort("controller.motor_goals").Eval(context)
        lowest = min(lowest, goals[0])
    return controller.get_state(context), lowest


def test_min_tension_keeps_a_tendon_from_going_slack():
    # Without it the controller loosens motor 0 past the slack (0.8 rad) and on
    # towards its limit, since the POM stops following that motor there.
    free, free_lowest = run_to_slack(0.0)
    assert free.tension_holds == 0
    assert free_lowest < 0.7
    # With it, motor 0 is held once its lag falls below 8 mrad (a goal about
    # 0.08 rad above the slack; the last step may pass it by at most max_step).
    held, held_lowest = run_to_slack(8e-3)
    assert held.tension_holds > 0
    assert held_lowest > 0.8
    assert held.fault is None


def test_min_tension_must_be_a_nonnegative_number():
    for bad in (-1e-3, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="min_tension"):
            InverseJacobianController(waypoints=np.zeros((1, 3)), motor_lower=LOWER,
                                      motor_upper=UPPER,
                                      config=controller_config(min_tension=bad))


def test_a_stalled_waypoint_is_reached_within_the_relaxed_tolerance():
    # Held at the slack, the other two motors bring the POM within 1.5 mm of the
    # waypoint (1.2 mm) but not within 0.2 mm: without relaxing it is abandoned.
    strict, _ = run_to_slack(8e-3)
    assert strict.waypoints == []
    relaxed, _ = run_to_slack(8e-3, relaxed_tolerance=1.5e-3, relaxed_after=10)
    assert relaxed.phase == Phase.DONE and len(relaxed.waypoints) == 1
    reached = relaxed.waypoints[0]
    assert reached.relaxed and reached.steps >= 10
    assert 2e-4 <= np.linalg.norm(reached.error) < 1.5e-3


@pytest.mark.parametrize("options, match", [
    (dict(relaxed_tolerance=1e-4), "relaxed_tolerance"),
    (dict(relaxed_tolerance=float("inf")), "relaxed_tolerance"),
    (dict(relaxed_tolerance=1e-3, relaxed_after=0), "relaxed_after"),
])
def test_bad_relaxed_settings_are_rejected(options, match):
    with pytest.raises(ValueError, match=match):
        InverseJacobianController(waypoints=np.zeros((1, 3)), motor_lower=LOWER,
                                  motor_upper=UPPER,
                                  config=controller_config(tolerance=2e-4, **options))


def _wrong_posterior(n_particles=2000):
    """A tempered filter whose posterior (its prior: no move yet) is about the wrong estimate."""
    return tempered_posterior(np.linalg.inv(WRONG), std_fraction=0.3, floor_fraction=0.05,
                              n_particles=n_particles, seed=3)


def test_the_identifying_filter_keeps_learning_during_control():
    # refine: particle_filter copies the self-identification's posterior (here one about
    # the wrong estimate, 80 % off) and folds in every control step, forgetting 0.9 a
    # step: it ends far closer to the truth than the estimate it started from, and the
    # posterior handed over is left as it was.
    posterior = _wrong_posterior(500)
    kept = run("none")
    state = run("particle_filter", posterior=posterior)
    assert state.phase == Phase.DONE and state.fault is None
    assert len(state.waypoints) == len(PATH)
    assert state.refinements >= len(state.steps) - 5
    assert relative_error(state.inverse_jacobian) < 0.3
    assert len(state.steps) < 0.8 * len(kept.steps)
    assert posterior.iterations == 0 and state.refiner.posterior.iterations == state.refinements


def test_refine_particle_filter_needs_a_filter_that_forgets_and_good_options():
    from ijpf_drake.core.filters import make_filter
    from ijpf_drake.systems.controller import PosteriorRefiner

    classic = make_filter("classic", _wrong_posterior(100).prior, n_particles=100,
                          rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="needs a filter that can forget .*filter.variant "
                                         "'tempered'.* is InverseJacobianParticleFilter"):
        PosteriorRefiner(classic)
    for options in ({"forgetting": 0.0}, {"forgetting": 1.5}, {"window": 3}, {"weight": 0.0},
                    {"weight": True}):
        with pytest.raises(ValueError, match="do not fit refine 'particle_filter'"):
            InverseJacobianController(waypoints=PATH, motor_lower=LOWER, motor_upper=UPPER,
                                      config=controller_config(refine="particle_filter",
                                                               refine_options=options))


def test_a_weighted_refinement_learns_less_from_each_step():
    # refine_options.weight raises each control step's likelihood to a power: at 0.05 the
    # same run refines the wrong estimate less (it ends further from the truth).
    full = run("particle_filter", posterior=_wrong_posterior(500))
    weak = run("particle_filter", {"weight": 0.05}, posterior=_wrong_posterior(500))
    assert relative_error(weak.inverse_jacobian) > relative_error(full.inverse_jacobian)
