"""The self-identification system, the controller and the POM estimators on a
linear stand-in hand (fast); the Model O station is tested in tests/test_diagram.py."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from ijpf_drake.core.paths import make_path
from ijpf_drake.core.pose import average_poses
from ijpf_drake.core.synthetic import make_problem
from ijpf_drake.diagram import ConnectIdentificationAndControl
from ijpf_drake.scenario import EstimatorConfig, GroundTruthPom
from ijpf_drake.systems.controller import InverseJacobianController
from ijpf_drake.systems.particle_filter import Phase, SelfIdentificationSystem
from ijpf_drake.systems.pom_estimator import GroundTruthPomEstimator
from tests.systems.linear_hand import (
    LinearHand,
    controller_config,
    exploration_config,
    filter_config,
)

LOWER = np.array([0.0, 0.0, 0.0])
UPPER = np.array([2.0, 2.0, 2.0])
START = np.array([1.0, 1.0, 1.0])


def build(*, seed=0, hidden_intervals=(), amplitude=0.02, lower=LOWER, upper=UPPER,
          start=START, waypoints=None, n_particles=2000, average_samples=1):
    problem = make_problem(task_space="position", condition_number=5.0,
                           rng=np.random.default_rng(seed))
    builder = DiagramBuilder()
    hand = builder.AddNamedSystem("hand", LinearHand(jacobian=problem.jacobian,
                                                     initial_motors=start))
    pom = builder.AddNamedSystem("pom", GroundTruthPomEstimator(
        config=GroundTruthPom(position_noise=2e-5, period=0.01,
                              hidden_intervals=[list(span) for span in hidden_intervals]),
        random_seed=seed))
    self_id = builder.AddNamedSystem("ijpf", SelfIdentificationSystem(
        prior=problem.prior, filter_config=filter_config(n_particles=n_particles),
        exploration_config=exploration_config(amplitude=amplitude, dwell=0.15, max_wait=0.3,
                                              average_samples=average_samples),
        motor_lower=lower, motor_upper=upper, initial_goals=start, random_seed=seed))
    if waypoints is None:
        waypoints = make_path("square", size=0.004, spacing=0.002)
    controller = builder.AddNamedSystem("controller", InverseJacobianController(
        waypoints=waypoints, motor_lower=lower, motor_upper=upper,
        config=controller_config(period=0.15)))
    builder.Connect(hand.GetOutputPort("pom.true_pose"), pom.GetInputPort("pom.true_pose"))
    ConnectIdentificationAndControl(
        builder, pom=pom, self_id=self_id, controller=controller,
        measured_port=hand.GetOutputPort("hand.position_measured"),
        goal_port=hand.GetInputPort("hand.position"))
    goals_log = LogVectorOutput(controller.GetOutputPort("controller.motor_goals"), builder, 0.01)
    phase_log = LogVectorOutput(self_id.GetOutputPort("ijpf.phase"), builder, 0.01)
    control_log = LogVectorOutput(controller.GetOutputPort("controller.phase"), builder, 0.01)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    return dict(problem=problem, diagram=diagram, simulator=simulator, self_id=self_id,
                controller=controller, logs=(goals_log, phase_log, control_log))


def run_until_done(handles, limit=30.0):
    simulator = handles["simulator"]
    context = simulator.get_mutable_context()
    controller = handles["controller"]
    time = 0.0
    while time < limit:
        time += 0.5
        simulator.AdvanceTo(time)
        state = controller.get_state(controller.GetMyContextFromRoot(context))
        if state.phase == Phase.DONE:
            break
    return context


def test_identifies_then_writes_the_square():
    handles = build(seed=3)
    context = run_until_done(handles)
    self_id, controller = handles["self_id"], handles["controller"]
    id_state = self_id.get_state(self_id.GetMyContextFromRoot(context))
    control_state = controller.get_state(controller.GetMyContextFromRoot(context))
    assert id_state.phase == Phase.CONVERGED
    assert 3 <= id_state.iterations <= 20
    relative = (np.linalg.norm(id_state.estimate - handles["problem"].inverse_jacobian)
                / np.linalg.norm(handles["problem"].inverse_jacobian))
    # The core filter's own tests hold it to 10 % on synthetic data; here the
    # check is that the system feeds it correctly (moves, settled poses).
    assert relative < 0.15
    assert control_state.phase == Phase.DONE
    reached = [result.waypoint_index for result in control_state.waypoints]
    assert reached == list(range(len(controller.waypoints)))
    errors = np.array([np.linalg.norm(result.error) for result in control_state.waypoints])
    assert np.all(errors < 1e-3)


def test_phases_occur_in_order():
    handles = build(seed=1)
    run_until_done(handles)
    _, phase_log, control_log = handles["logs"]
    context = handles["simulator"].get_context()
    phases = phase_log.FindLog(context).data()[0].astype(int)
    control = control_log.FindLog(context).data()[0].astype(int)
    # Collapse repeats: the sequence of distinct phases.
    sequence = [int(p) for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert sequence[:3] == [Phase.EXPLORE, Phase.WAIT, Phase.UPDATE]
    assert sequence[-1] == Phase.CONVERGED
    body = sequence[:-1]
    assert body == [Phase.EXPLORE, Phase.WAIT, Phase.UPDATE] * (len(body) // 3)
    control_sequence = [int(p) for i, p in enumerate(control) if i == 0 or p != control[i - 1]]
    assert control_sequence == [Phase.EXPLORE, Phase.CONTROL, Phase.DONE]
    # Control starts only after convergence.
    first_control = np.argmax(control == Phase.CONTROL)
    assert phases[first_control] == Phase.CONVERGED


def _delta_noise(handles, context):
    self_id = handles["self_id"]
    history = self_id.get_state(self_id.GetMyContextFromRoot(context)).history
    jacobian = handles["problem"].jacobian
    return np.array([entry["chi_delta"] - jacobian @ entry["move"] for entry in history])


def test_averaged_samples_cut_the_noise_on_the_pom_deltas():
    # The POM has fresh noise every tick here; averaging 4 samples for each
    # pose should halve the noise on the deltas the filter sees (sqrt(4)).
    single, averaged = [], []
    for seed in range(3):
        handles = build(seed=seed)
        single.append(_delta_noise(handles, run_until_done(handles)))
        handles = build(seed=seed, average_samples=4)
        context = run_until_done(handles)
        averaged.append(_delta_noise(handles, context))
        controller = handles["controller"]
        state = controller.get_state(controller.GetMyContextFromRoot(context))
        assert state.phase == Phase.DONE
        assert len(state.waypoints) == len(controller.waypoints)
    ratio = np.sqrt(np.mean(np.concatenate(averaged) ** 2) / np.mean(np.concatenate(single) ** 2))
    assert 0.3 < ratio < 0.75


def test_the_first_pose_is_averaged_when_the_diagram_starts_late():
    # The simulated hand's Diagram starts where its grasp left off (about 3 s
    # in, past max_wait): the pose before the first move is still the average
    # of average_samples distinct POM samples (10 ms apart), not the first one.
    handles = build(seed=1, average_samples=4)
    simulator = handles["simulator"]
    context = simulator.get_mutable_context()
    context.SetTime(5.0)
    simulator.Initialize()
    simulator.AdvanceTo(5.3)
    goals_log = handles["logs"][0].FindLog(context)
    times, goals = goals_log.sample_times(), goals_log.data().T
    moved = times[np.any(goals != goals[0], axis=1)]
    assert moved.size > 0 and moved[0] >= 5.0 + 0.03 - 1e-9


def test_average_poses():
    q = np.array([np.cos(0.05), np.sin(0.05), 0.0, 0.0])
    poses = np.array([[0.0, 0.0, 0.1, *q], [0.002, 0.0, 0.1, *(-q)]])
    np.testing.assert_allclose(average_poses(poses), [0.001, 0.0, 0.1, *q], atol=1e-15)
    turned = np.array([np.cos(0.07), np.sin(0.07), 0.0, 0.0])
    mean = average_poses(np.array([[0.0, 0.0, 0.0, *q], [0.0, 0.0, 0.0, *turned]]))
    assert np.linalg.norm(mean[3:]) == pytest.approx(1.0)
    assert 2 * np.arccos(mean[3]) == pytest.approx(0.12, rel=1e-6)
    with pytest.raises(ValueError, match="shape"):
        average_poses(np.zeros((2, 3)))


def test_lost_tag_holds_the_motors_and_recovers():
    hidden = (0.5, 1.5)
    handles = build(seed=2, hidden_intervals=[hidden])
    context = run_until_done(handles)
    goals_log = handles["logs"][0].FindLog(context)
    times, goals = goals_log.sample_times(), goals_log.data().T
    # Goals may change once right at the start of the window (the tick that
    # sees the tag vanish); from then until it returns, they are held still.
    during = (times > hidden[0] + 0.02) & (times < hidden[1])
    assert np.ptp(goals[during], axis=0).max() == 0.0
    self_id = handles["self_id"]
    state = self_id.get_state(self_id.GetMyContextFromRoot(context))
    assert state.phase == Phase.CONVERGED
    # No update used a pose from the hidden window.
    assert all(not (hidden[0] <= entry["time"] < hidden[1]) for entry in state.history)
    assert handles["controller"].get_state(
        handles["controller"].GetMyContextFromRoot(context)).phase == Phase.DONE


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), amplitude=st.floats(0.005, 0.08),
       width=st.floats(0.03, 0.3))
def test_motor_goals_never_leave_their_limits(seed, amplitude, width):
    lower, upper = START - width / 2, START + width / 2
    handles = build(seed=seed, amplitude=amplitude, lower=lower, upper=upper,
                    waypoints=make_path("square", size=0.03, spacing=0.01), n_particles=500)
    handles["simulator"].AdvanceTo(4.0)
    goals = handles["logs"][0].FindLog(handles["simulator"].get_context()).data()
    assert np.all(goals >= lower[:, None] - 1e-12) and np.all(goals <= upper[:, None] + 1e-12)


def test_bad_configuration_is_rejected():
    problem = make_problem(task_space="position", rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="motor limits"):
        SelfIdentificationSystem(prior=problem.prior, motor_lower=[0, 0], motor_upper=[1, 1])
    with pytest.raises(ValueError, match="outside the motor limits"):
        SelfIdentificationSystem(prior=problem.prior, motor_lower=LOWER, motor_upper=UPPER,
                                 initial_goals=[3.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="amplitude"):
        SelfIdentificationSystem(prior=problem.prior, motor_lower=LOWER, motor_upper=UPPER,
                                 exploration_config=exploration_config(amplitude=0.0))
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="average_samples must be an integer >= 1"):
            SelfIdentificationSystem(prior=problem.prior, motor_lower=LOWER, motor_upper=UPPER,
                                     exploration_config=exploration_config(average_samples=bad))
    with pytest.raises(ValueError,
                       match=r"exploration_config must be ExplorationConfig\(\.\.\.\)"):
        SelfIdentificationSystem(prior=problem.prior, motor_lower=LOWER, motor_upper=UPPER,
                                 exploration_config=dict(amplitude=0.02))
    with pytest.raises(ValueError, match="waypoints"):
        InverseJacobianController(waypoints=np.zeros((2, 2)), motor_lower=LOWER,
                                  motor_upper=UPPER)
    with pytest.raises(ValueError, match=r"config must be ControllerConfig\(\.\.\.\)"):
        InverseJacobianController(waypoints=np.zeros((1, 3)), motor_lower=LOWER,
                                  motor_upper=UPPER, config=dict(tolerance=1e-3))
    with pytest.raises(ValueError, match="hidden interval"):
        GroundTruthPomEstimator(config=GroundTruthPom(hidden_intervals=[[1.0, 0.5]]))


def test_controller_stops_and_holds_when_the_pom_runs_away():
    from pydrake.systems.primitives import ConstantVectorSource

    jacobian = np.diag([0.01, 0.012, 0.008])  # m/rad
    builder = DiagramBuilder()
    hand = builder.AddNamedSystem("hand", LinearHand(jacobian=jacobian, initial_motors=START))
    pom = builder.AddNamedSystem("pom", GroundTruthPomEstimator(
        config=GroundTruthPom(position_noise=0.0, rotation_noise=0.0, period=0.01),
        random_seed=0))
    # A wrong-signed estimate: every step drives the POM away from the waypoint.
    controller = builder.AddNamedSystem("controller", InverseJacobianController(
        waypoints=np.array([[0.001, 0.0, 0.0], [0.002, 0.0, 0.0]]), motor_lower=LOWER,
        motor_upper=UPPER, config=controller_config(period=0.05, tolerance=2e-4,
                                                    max_error=0.005)))
    builder.Connect(hand.GetOutputPort("pom.true_pose"), pom.GetInputPort("pom.true_pose"))
    builder.Connect(pom.GetOutputPort("pom.pose"), controller.GetInputPort("pom.pose"))
    builder.Connect(pom.GetOutputPort("pom.valid"), controller.GetInputPort("pom.valid"))
    for name, value in (("ijpf.inverse_jacobian", -np.linalg.inv(jacobian).ravel()),
                        ("ijpf.converged", [1.0]), ("ijpf.motor_goals", START)):
        source = builder.AddSystem(ConstantVectorSource(np.asarray(value, dtype=float)))
        builder.Connect(source.get_output_port(), controller.GetInputPort(name))
    builder.Connect(controller.GetOutputPort("controller.motor_goals"),
                    hand.GetInputPort("hand.position"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    simulator.AdvanceTo(5.0)
    controller_context = controller.GetMyContextFromRoot(context)
    state = controller.get_state(controller_context)
    assert state.phase == Phase.DONE
    assert state.fault is not None and "max_error 5.0 mm" in state.fault
    assert not state.waypoints  # nothing was reached
    held = controller.GetOutputPort("controller.motor_goals").Eval(controller_context).copy()
    assert controller.GetOutputPort("controller.done").Eval(controller_context)[0] == 1.0
    simulator.AdvanceTo(6.0)
    np.testing.assert_array_equal(
        controller.GetOutputPort("controller.motor_goals").Eval(controller_context), held)
    assert np.all((held >= LOWER) & (held <= UPPER))
    with pytest.raises(ValueError, match="max_error must be a number of metres larger than"):
        InverseJacobianController(waypoints=np.zeros((1, 3)), motor_lower=LOWER,
                                  motor_upper=UPPER,
                                  config=controller_config(tolerance=1e-3, max_error=5e-4))


# ------------------------------------------------------- exploration strategy
class _FakeEstimator:
    """Exact Bayesian linear regression per row, with the estimator interface the
    "information" strategy needs (estimate, row_covariance, noise_variance)."""

    def __init__(self, prior, *, pom_noise=2e-5, with_posterior=True):
        self._mean = np.array(prior.mean, dtype=float)
        self._covariance = np.array([np.diag(row ** 2) for row in np.asarray(prior.std)])
        self._pom_noise = pom_noise
        self.converged = False
        if not with_posterior:
            self.row_covariance = None  # not callable: as if the method were missing

    def estimate(self):
        return self._mean.copy()

    def row_covariance(self):
        return self._covariance.copy()

    def noise_variance(self):
        return np.sum(self._mean ** 2, axis=1) * self._pom_noise ** 2

    def update(self, u, chi_delta):
        noise_variance = self.noise_variance()
        projected = self._covariance @ chi_delta
        gain = projected / (projected @ chi_delta + noise_variance)[:, None]
        self._mean = self._mean + gain * (u - self._mean @ chi_delta)[:, None]
        self._covariance = self._covariance - gain[:, :, None] * projected[:, None, :]
        return dict(innovation=u - self._mean @ chi_delta)


# The moves SelfIdentificationSystem drew before exploration strategies existed
# (seed 3; the second box is narrow, so moves are reflected and clipped).
MOVES_BEFORE_STRATEGIES = {
    (0.0, 2.0): [[-0.01598655885353601, 0.00530055546349931, 0.0011553392052194543],
                 [0.0165515439261267, 0.011524590245841331, 0.00039123754255808094],
                 [-0.015085071008304127, -0.008432274733971231, 0.0006936677032893766],
                 [-0.01896977623734442, -0.004759294977232917, 0.018971238392195177]],
    (0.99, 1.01): [[0.010000000000000009, 0.005300555463499279, 0.0011553392052194855],
                   [-0.0165515439261267, -0.011524590245841331, 0.00039123754255808094],
                   [0.015085071008304127, 0.008432274733971231, 0.0006936677032893766],
                   [0.0014664729178226477, -0.004759294977232931, -0.012240244451066973]],
}


def _draw_moves(system, count, *, jacobian=None, seed=0):
    """``count`` moves of ``system``'s exploration; the filter sees each if ``jacobian``."""
    import copy

    state = copy.deepcopy(system.get_state(system.CreateDefaultContext()))
    noise = np.random.default_rng(seed)
    moves = []
    for _ in range(count):
        move = system._draw_move(state)
        state.goals = state.goals + move
        moves.append(move)
        if jacobian is not None:
            state.filter.update(move, jacobian @ move + 2e-5 * noise.standard_normal(3))
    return np.array(moves), state


@pytest.mark.parametrize("box", sorted(MOVES_BEFORE_STRATEGIES))
def test_random_strategy_draws_the_moves_it_drew_before(box):
    problem = make_problem(task_space="position", condition_number=5.0,
                           rng=np.random.default_rng(3))
    for options in ({}, {"strategy": "random"}):
        system = SelfIdentificationSystem(
            prior=problem.prior, filter_config=filter_config(n_particles=100),
            exploration_config=exploration_config(**options),
            motor_lower=np.full(3, box[0]), motor_upper=np.full(3, box[1]),
            initial_goals=START, random_seed=3)
        moves, _ = _draw_moves(system, 4)
        np.testing.assert_array_equal(moves, MOVES_BEFORE_STRATEGIES[box])


@pytest.mark.parametrize("strategy", ["random", "information"])
def test_return_pattern_alternates_a_move_out_with_the_move_back(monkeypatch, strategy):
    import ijpf_drake.systems.particle_filter as module

    problem = make_problem(task_space="position", condition_number=5.0,
                           rng=np.random.default_rng(3))
    monkeypatch.setattr(module, "make_estimator", lambda name, prior, **_: _FakeEstimator(prior))
    system = SelfIdentificationSystem(
        prior=problem.prior, estimator_config=EstimatorConfig(name="kalman"),
        exploration_config=exploration_config(pattern="return", strategy=strategy),
        motor_lower=LOWER, motor_upper=UPPER, initial_goals=START, random_seed=3)
    moves, _ = _draw_moves(system, 8, jacobian=problem.jacobian)
    out, back = moves[0::2], moves[1::2]
    np.testing.assert_allclose(back, -out, rtol=0, atol=1e-15)  # each return undoes the last
    goals = START + np.cumsum(moves, axis=0)
    np.testing.assert_allclose(goals[1::2], np.tile(START, (4, 1)), atol=1e-15)
    assert np.abs(out).max() <= 0.02 + 1e-15
    assert len({tuple(move) for move in out}) == 4  # every move out is a new one
    if strategy == "random":  # the moves out are the walk's draws from the same stream
        walk = SelfIdentificationSystem(
            prior=problem.prior, filter_config=filter_config(n_particles=100),
            exploration_config=exploration_config(), motor_lower=LOWER, motor_upper=UPPER,
            initial_goals=START, random_seed=3)
        walk_moves, _ = _draw_moves(walk, 4)
        np.testing.assert_array_equal(out, walk_moves)


@pytest.mark.parametrize("strategy", ["random", "information"])
def test_cycle_pattern_visits_one_vertex_per_motor_and_returns(monkeypatch, strategy):
    import ijpf_drake.systems.particle_filter as module

    problem = make_problem(task_space="position", condition_number=5.0,
                           rng=np.random.default_rng(3))
    monkeypatch.setattr(module, "make_estimator", lambda name, prior, **_: _FakeEstimator(prior))

    def moves_of(pattern):
        system = SelfIdentificationSystem(
            prior=problem.prior, estimator_config=EstimatorConfig(name="kalman"),
            exploration_config=exploration_config(pattern=pattern, strategy=strategy),
            motor_lower=LOWER, motor_upper=UPPER, initial_goals=START, random_seed=3)
        return _draw_moves(system, 8, jacobian=problem.jacobian)[0]

    moves = moves_of("cycle")
    goals = START + np.cumsum(moves, axis=0)
    np.testing.assert_allclose(goals[[3, 7]], np.tile(START, (2, 1)), atol=1e-15)
    vertices = goals[[0, 1, 2, 4, 5, 6]] - START
    assert np.abs(vertices).max() <= 0.02 + 1e-15  # each vertex within the amplitude
    assert np.linalg.matrix_rank(moves[:3]) == 3  # three moves, three directions
    assert len({tuple(vertex) for vertex in vertices}) == 6
    if strategy == "random":  # a vertex is the draw a move out of "return" would be
        out = moves_of("return")[0:8:2]
        np.testing.assert_allclose(vertices[:4], out, rtol=0, atol=1e-15)


@pytest.mark.parametrize("pattern", ["return", "cycle", "walk"])
def test_orthogonal_strategy_moves_each_block_in_orthogonal_directions(pattern):
    problem = make_problem(task_space="position", condition_number=5.0,
                           rng=np.random.default_rng(3))
    system = SelfIdentificationSystem(
        prior=problem.prior, filter_config=filter_config(n_particles=100),
        exploration_config=exploration_config(pattern=pattern, strategy="orthogonal",
                                              max_excursion=0.05),
        motor_lower=LOWER, motor_upper=UPPER, initial_goals=START, random_seed=3)
    moves, _ = _draw_moves(system, 12)
    goals = START + np.cumsum(moves, axis=0)
    drawn = {"return": goals[0::2][:6] - START,  # the moves out
             "cycle": goals[[0, 1, 2, 4, 5, 6]] - START,  # the vertices
             "walk": moves[:6]}[pattern]
    for block in (drawn[:3], drawn[3:6]):
        np.testing.assert_allclose(np.abs(block).max(axis=1), 0.02, rtol=1e-12)
        unit = block / np.linalg.norm(block, axis=1, keepdims=True)
        np.testing.assert_allclose(unit @ unit.T, np.eye(3), atol=1e-12)


def test_bad_exploration_pattern_is_rejected():
    problem = make_problem(task_space="position", rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown exploration pattern 'zigzag'; expected one "
                                         r"of \('walk', 'return', 'cycle'\)"):
        SelfIdentificationSystem(prior=problem.prior, motor_lower=LOWER, motor_upper=UPPER,
                                 exploration_config=exploration_config(pattern="zigzag"))


def _information_system(problem, *, estimator, lower, upper, seed=0, strategy="information"):
    return SelfIdentificationSystem(
        prior=problem.prior, estimator_config=EstimatorConfig(name=estimator),
        exploration_config=exploration_config(amplitude=0.02, max_excursion=0.05, dwell=0.15,
                                              max_wait=0.3, strategy=strategy, candidates=16),
        motor_lower=lower, motor_upper=upper, initial_goals=START, random_seed=seed)


def _check_information_moves(problem, estimator):
    lower, upper = START - 0.04, START + np.array([0.04, 0.025, 0.04])
    system = _information_system(problem, estimator=estimator, lower=lower, upper=upper)
    moves, state = _draw_moves(system, 20, jacobian=problem.jacobian)
    goals = START + np.cumsum(moves, axis=0)
    assert np.abs(moves).max() <= 0.02 + 1e-15
    assert np.all(goals >= lower - 1e-12) and np.all(goals <= upper + 1e-12)
    assert np.all(np.abs(goals - START) <= 0.05 + 1e-12)
    # Moves that were not reflected or clipped are at full amplitude.
    assert np.sum(np.isclose(np.abs(moves).max(axis=1), 0.02, rtol=1e-12)) >= 10
    random_system = _information_system(problem, estimator=estimator, lower=lower, upper=upper,
                                        strategy="random")
    random_moves, _ = _draw_moves(random_system, 20, jacobian=problem.jacobian)
    assert not np.allclose(moves, random_moves)
    assert np.mean(np.abs(moves)) > np.mean(np.abs(random_moves))
    return state


def test_information_moves_stay_within_amplitude_and_limits(monkeypatch):
    import ijpf_drake.systems.particle_filter as module

    problem = make_problem(task_space="position", condition_number=10.0,
                           rng=np.random.default_rng(4))
    monkeypatch.setattr(module, "make_estimator", lambda name, prior, **_: _FakeEstimator(prior))
    state = _check_information_moves(problem, "kalman")
    # The fake posterior has learnt from the 20 moves.
    assert problem.relative_error(state.filter.estimate()) < 0.1


def test_information_moves_with_the_kalman_estimator():
    from ijpf_drake.core.estimators import KalmanEstimator

    if not all(callable(getattr(KalmanEstimator, name, None))
               for name in ("row_covariance", "noise_variance")):
        pytest.skip("KalmanEstimator has no row_covariance()/noise_variance() yet")
    problem = make_problem(task_space="position", condition_number=10.0,
                           rng=np.random.default_rng(4))
    _check_information_moves(problem, "kalman")


def test_information_strategy_runs_in_a_diagram(monkeypatch):
    import ijpf_drake.systems.particle_filter as module

    problem = make_problem(task_space="position", condition_number=5.0,
                           rng=np.random.default_rng(5))
    monkeypatch.setattr(module, "make_estimator", lambda name, prior, **_: _FakeEstimator(prior))
    lower, upper = START - 0.03, START + 0.03
    builder = DiagramBuilder()
    hand = builder.AddNamedSystem("hand", LinearHand(jacobian=problem.jacobian,
                                                     initial_motors=START))
    pom = builder.AddNamedSystem("pom", GroundTruthPomEstimator(
        config=GroundTruthPom(position_noise=2e-5, period=0.01), random_seed=5))
    self_id = builder.AddNamedSystem("ijpf", _information_system(
        problem, estimator="kalman", lower=lower, upper=upper, seed=5))
    builder.Connect(hand.GetOutputPort("pom.true_pose"), pom.GetInputPort("pom.true_pose"))
    builder.Connect(pom.GetOutputPort("pom.pose"), self_id.GetInputPort("pom.pose"))
    builder.Connect(pom.GetOutputPort("pom.valid"), self_id.GetInputPort("pom.valid"))
    builder.Connect(hand.GetOutputPort("hand.position_measured"),
                    self_id.GetInputPort("hand.position_measured"))
    builder.Connect(self_id.GetOutputPort("ijpf.motor_goals"), hand.GetInputPort("hand.position"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(3.0)
    state = self_id.get_state(self_id.GetMyContextFromRoot(simulator.get_context()))
    assert state.iterations >= 5
    moves = np.array([entry["move"] for entry in state.history])
    goals = START + np.cumsum(moves, axis=0)
    assert np.abs(moves).max() <= 0.02 + 1e-15
    assert np.all(goals >= lower - 1e-12) and np.all(goals <= upper + 1e-12)
    assert problem.relative_error(state.estimate) < 0.15


def test_bad_exploration_strategy_is_rejected(monkeypatch):
    import ijpf_drake.systems.particle_filter as module

    problem = make_problem(task_space="position", rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown exploration strategy 'greedy'"):
        SelfIdentificationSystem(prior=problem.prior, motor_lower=LOWER, motor_upper=UPPER,
                                 exploration_config=exploration_config(strategy="greedy"))
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="candidates must be an integer >= 1"):
            SelfIdentificationSystem(
                prior=problem.prior, motor_lower=LOWER, motor_upper=UPPER,
                exploration_config=exploration_config(strategy="information", candidates=bad))
    monkeypatch.setattr(module, "make_estimator",
                        lambda name, prior, **_: _FakeEstimator(prior, with_posterior=False))
    with pytest.raises(ValueError, match=r"estimator 'kalman' \(_FakeEstimator\) lacks "
                                         r"\['row_covariance'\]"):
        SelfIdentificationSystem(
            prior=problem.prior, estimator_config=EstimatorConfig(name="kalman"),
            motor_lower=LOWER, motor_upper=UPPER,
            exploration_config=exploration_config(strategy="information"))
    # The random strategy needs no posterior.
    SelfIdentificationSystem(prior=problem.prior, estimator_config=EstimatorConfig(name="kalman"),
                             motor_lower=LOWER, motor_upper=UPPER,
                             exploration_config=exploration_config(strategy="random"))
