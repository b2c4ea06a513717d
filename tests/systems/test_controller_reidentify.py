"""Re-identification (``controller.reidentify``) on the linear stand-in hand: when the
grasp's Jacobian changes in the middle of the path, the controller notices, re-explores
with the identifying filter and finishes; without it the same run fails."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from ijpf_drake.core.paths import make_path
from ijpf_drake.scenario import GroundTruthPom, ReidentificationConfig
from ijpf_drake.systems.controller import InverseJacobianController
from ijpf_drake.systems.particle_filter import Phase
from ijpf_drake.systems.pom_estimator import GroundTruthPomEstimator
from tests.systems.linear_hand import LinearHand, controller_config, tempered_posterior

LOWER = np.zeros(3)
UPPER = np.full(3, 2.0)
START = np.ones(3)
JACOBIAN = np.array([[8.0, -3.0, 1.0], [2.0, 10.0, -2.0], [1.0, 2.0, 6.0]]) * 1e-3
# After the change the first two motors act 90 degrees turned: the identified estimate
# now steps across the direction to the waypoint.
TURN = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
CHANGED = JACOBIAN @ TURN
CHANGE_TIME = 1.0
MAX_ERROR = 3e-3
# The innovation gate leaves out every step after the change (each misses its
# prediction by more than this), so the refinement alone never learns the new grasp.
GATE = 3e-4
PATH = make_path("square", size=0.002, spacing=0.0005)


def _posterior(n_particles=1000):
    """A tempered filter concentrated about the grasp's Jacobian before the change."""
    return tempered_posterior(np.linalg.inv(JACOBIAN), std_fraction=0.05, floor_fraction=0.02,
                              n_particles=n_particles, seed=5)


def run(after: int, *, seed: int = 0, change_time: float = CHANGE_TIME, quantile: float = 1.0):
    builder = DiagramBuilder()
    hand = builder.AddNamedSystem("hand", LinearHand(
        jacobian=JACOBIAN, initial_motors=START, jacobian_after=CHANGED,
        change_time=change_time))
    pom = builder.AddNamedSystem("pom", GroundTruthPomEstimator(
        config=GroundTruthPom(position_noise=2e-5, period=0.01), random_seed=seed))
    controller = builder.AddNamedSystem("controller", InverseJacobianController(
        waypoints=PATH, motor_lower=LOWER, motor_upper=UPPER, random_seed=seed,
        step_noise=np.full(3, np.sqrt(2.0) * 2e-5), config=controller_config(
            period=0.1, tolerance=2e-4, max_step=0.05, max_steps_per_waypoint=20,
            max_error=MAX_ERROR, refine="particle_filter", refine_max_innovation=GATE,
            reidentify=ReidentificationConfig(after=after, moves=6, amplitude=0.05,
                                              quantile=quantile))))
    builder.Connect(hand.GetOutputPort("pom.true_pose"), pom.GetInputPort("pom.true_pose"))
    builder.Connect(pom.GetOutputPort("pom.pose"), controller.GetInputPort("pom.pose"))
    builder.Connect(pom.GetOutputPort("pom.valid"), controller.GetInputPort("pom.valid"))
    for name, value in (("ijpf.inverse_jacobian", np.linalg.inv(JACOBIAN).ravel()),
                        ("ijpf.converged", [1.0]), ("ijpf.motor_goals", START)):
        source = builder.AddSystem(ConstantVectorSource(np.asarray(value, dtype=float)))
        builder.Connect(source.get_output_port(), controller.GetInputPort(name))
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(_posterior())))
    builder.Connect(source.get_output_port(), controller.GetInputPort("ijpf.posterior"))
    builder.Connect(controller.GetOutputPort("controller.motor_goals"),
                    hand.GetInputPort("hand.position"))
    simulator = Simulator(builder.Build())
    context = controller.GetMyContextFromRoot(simulator.get_context())
    while (controller.get_state(context).phase != Phase.DONE
           and simulator.get_context().get_time() < 30.0):
        simulator.AdvanceTo(simulator.get_context().get_time() + 0.5)
    return controller.get_state(context)


def test_a_grasp_that_changes_mid_path_is_re_identified_and_the_path_finished():
    without = run(0)
    assert without.re_identifications == []
    assert len(without.waypoints) < len(PATH)  # it fails: the test can fail
    state = run(3)
    assert state.fault is None and state.phase == Phase.DONE
    assert len(state.waypoints) == len(PATH)
    assert len(state.re_identifications) >= 1
    first = state.re_identifications[0]
    assert first["time"] >= CHANGE_TIME and first["moves"] == 6
    # What made the steps fail is recorded: every failed step has a reason or more.
    assert set(first["reasons"]) <= {"gate", "growth", "predictive"}
    assert sum(first["reasons"].values()) >= first["failures"] >= 3
    explore = [step for step in state.steps if step.kind == "explore"]
    assert len(explore) == 6 * len(state.re_identifications)
    # Each move starts from a pose of 10 averaged samples (0.01 s apart) taken at least a
    # control period (0.1 s) after the move before.
    times = np.array([step.time for step in explore[:6]])
    assert np.all(np.diff(times) >= 0.1 + 9 * 0.01 - 1e-9)
    # Each move out is followed by the move back: the hand ends where it started.
    for out, back in zip(explore[0::2], explore[1::2], strict=True):
        assert np.allclose(out.command + back.command, 0.0, atol=1e-12)
        assert np.all(np.abs(out.command) <= 0.05 + 1e-12)
    # The estimate it resumed with is close to the changed grasp's inverse Jacobian.
    truth = np.linalg.inv(CHANGED)
    assert np.linalg.norm(state.inverse_jacobian - truth) / np.linalg.norm(truth) < 0.3


@pytest.mark.parametrize("quantile", [1.0, 0.999])
def test_an_unchanged_grasp_is_not_re_identified(quantile):
    # On the linear hand the filter predicts every step within its noise, so even the
    # posterior-predictive check (quantile 0.999) raises no false alarm.
    state = run(3, change_time=np.inf, quantile=quantile)
    assert state.phase == Phase.DONE and len(state.waypoints) == len(PATH)
    assert state.re_identifications == []
    assert all(step.kind == "control" for step in state.steps)
    predictive = np.array([step.predictive for step in state.steps])
    assert np.nanmedian(predictive) < 5.0  # about chi-square with 3 degrees of freedom


def test_the_predictive_check_notices_the_change_too():
    state = run(3, quantile=0.999)
    assert len(state.waypoints) == len(PATH) and len(state.re_identifications) >= 1


@pytest.mark.parametrize("fields, match", [
    (dict(after=-1), "reidentify.after must be an integer >= 0"),
    (dict(after=2.5), "reidentify.after must be an integer >= 0"),
    (dict(quantile=1.5), "reidentify.quantile must be in"),
    (dict(quantile=0.5), "reidentify.quantile must be in"),
    (dict(broaden=0.0), "reidentify.broaden must be in"),
    (dict(moves=3), "reidentify.moves must be an even integer"),
    (dict(amplitude=0.0), "reidentify.amplitude must be a positive"),
    (dict(max_count=0), "reidentify.max_count must be an integer >= 1"),
    (dict(samples=0), "reidentify.samples must be an integer >= 1"),
])
def test_bad_reidentification_settings_are_rejected(fields, match):
    config = dataclasses.replace(ReidentificationConfig(after=3), **fields)
    with pytest.raises(ValueError, match=match):
        InverseJacobianController(waypoints=PATH, motor_lower=LOWER, motor_upper=UPPER,
                                  config=controller_config(refine="particle_filter",
                                                           reidentify=config))


def test_reidentification_needs_the_particle_filter_refinement():
    with pytest.raises(ValueError, match="needs refine 'particle_filter'"):
        InverseJacobianController(waypoints=PATH, motor_lower=LOWER, motor_upper=UPPER,
                                  config=controller_config(
                                      refine="rls", reidentify=ReidentificationConfig(after=3)))

