"""The systems' abstract states copy cheaply and still copy by value."""

import copy

import numpy as np
import pytest

from ijpf_drake.systems.controller import ControllerState, ControlStep, WaypointResult
from ijpf_drake.systems.particle_filter import Phase, SelfIdentificationState


def _step(time):
    return ControlStep(time=time, waypoint_index=0, target=np.zeros(3), position=np.ones(3),
                       command=np.full(3, 0.01), saturated=False, pose=np.arange(7.0))


def test_controller_state_copies_share_the_records_but_not_the_lists():
    state = ControllerState(phase=Phase.CONTROL, goals=np.ones(3), steps=[_step(0.0)],
                            waypoints=[WaypointResult(time=0.0, waypoint_index=0,
                                                      error=np.zeros(3), steps=1)])
    copied = copy.deepcopy(state)
    assert copied.steps[0] is state.steps[0] and copied.waypoints[0] is state.waypoints[0]
    copied.steps.append(_step(0.3))
    copied.goals[0] = 5.0
    copied.waypoint_index = 1
    assert len(state.steps) == 1 and state.goals[0] == 1.0 and state.waypoint_index == 0


def test_records_are_read_only():
    step = _step(0.0)
    for array in (step.target, step.position, step.command, step.pose):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0
    # The record keeps its own copy of what it was made from.
    source = np.zeros(3)
    result = WaypointResult(time=0.0, waypoint_index=0, error=source, steps=1)
    source[0] = 1.0
    assert result.error[0] == 0.0


def test_self_identification_state_copies_the_filter_and_shares_the_history():
    rng = np.random.default_rng(0)
    state = SelfIdentificationState(phase=Phase.EXPLORE, filter=[1.0, 2.0], rng=rng,
                                    goals=np.zeros(3), origin=np.zeros(3),
                                    history=[dict(time=0.0, move=np.zeros(3))])
    copied = copy.deepcopy(state)
    assert copied.history[0] is state.history[0] and copied.history is not state.history
    assert copied.filter == state.filter and copied.filter is not state.filter
    # The copied generator continues the same stream, independently.
    assert copied.rng.random() == state.rng.random()
