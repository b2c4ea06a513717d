"""How a ray of the reach is driven (ijpf_drake.sim.reach.DriveRay) on model plants whose
reach is known, one per stop reason; and one short ray of the simulated grasp."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ijpf_drake.cli import main
from ijpf_drake.core import reach as core_reach
from ijpf_drake.sim.reach import CheckReachOptions, DriveRay, ReachOptions
from tests.command_line import BadInput

GOALS0 = np.array([1.0, 1.0, 1.0])
POM0 = np.array([0.0, 4.0, 40.0])
JACOBIAN = np.diag([5.0, 5.0, 5.0])  # mm/rad


class _Context:
    def __init__(self, goals):
        self.goals = np.array(goals, dtype=float)


class _Simulator:
    def __init__(self, context):
        self.context = context

    def get_mutable_context(self):
        return self.context

    def get_context(self):
        return self.context


class ModelGrasp:
    """A quasi-static plant: POM (mm) and tensions (N) as functions of the goals."""

    def __init__(self, pom=None, tensions=None):
        self._pom = pom or (lambda goals: POM0 + JACOBIAN @ (goals - GOALS0))
        self._tensions = tensions or (lambda goals: np.full(3, 80.0))
        self.holds = 0

    def branch(self, context):
        return _Simulator(_Context(context.goals))

    def hold(self, simulator, goals, duration):
        simulator.context.goals = np.array(goals, dtype=float)
        self.holds += 1

    def pom_mm(self, context):
        return np.asarray(self._pom(context.goals), dtype=float)

    def tensions(self, context):
        return np.asarray(self._tensions(context.goals), dtype=float)

    def jacobian(self, context, goals, *, step, hold):
        columns = []
        for motor in range(3):
            delta = np.zeros(3)
            delta[motor] = step
            columns.append((self._pom(goals + delta) - self._pom(goals - delta)) / (2 * step))
        return np.stack(columns, axis=1)


def drive(grasp, label, goals0=GOALS0, **options):
    direction = core_reach.ray_directions("xy")[label]
    return DriveRay(grasp, label, direction, settled_context=_Context(goals0), goals0=goals0,
                    pom0=grasp.pom_mm(_Context(goals0)),
                    jacobian0=grasp.jacobian(_Context(goals0), goals0, step=0.02, hold=0.2),
                    options=CheckReachOptions(ReachOptions(**options)))


def test_a_ray_the_plant_can_follow_ends_at_the_largest_distance():
    ray = drive(ModelGrasp(), "+x+y", max_mm=3.0)
    assert ray.stop_reason == "max_distance"
    assert ray.extent_mm == pytest.approx(3.0, abs=0.13)
    np.testing.assert_allclose(ray.end_mm, ray.extent_mm * core_reach.ray_directions()["+x+y"],
                               atol=1e-6)
    # 0.5 mm per step, 0.354 mm on each axis, 0.071 rad: the 0.05 rad motor cap leaves
    # 0.354 mm of each step, 9 steps to 3 mm.
    assert ray.steps == 9


def test_a_tendon_that_goes_slack_ends_the_ray_before_it():
    # Motor 1 pays out along +y (its column is -5 mm/rad) and its tendon loses 100 N per rad:
    # below 2 N after 0.78 rad, 3.9 mm.
    def pom(goals):
        return POM0 + np.diag([5.0, -5.0, 5.0]) @ (goals - GOALS0)

    def tensions(goals):
        return np.array([80.0, 80.0 + 100.0 * (goals[1] - GOALS0[1]), 80.0])

    ray = drive(ModelGrasp(pom, tensions), "+y", max_mm=10.0)
    assert ray.stop_reason == "tendon_slack"
    assert 3.4 <= ray.extent_mm < 3.9
    assert min(ray.tendon_tensions_n) >= 2.0  # the accepted step's, before the slack one
    assert "tendon 1" in ray.detail


def test_a_motor_at_its_limit_ends_the_ray_without_passing_it():
    # Motor 0 starts 0.3 rad above its lower limit: -x is 1.5 mm away.
    ray = drive(ModelGrasp(lambda goals: POM0 + JACOBIAN @ (goals - [0.3, 1.0, 1.0])), "-x",
                goals0=np.array([0.3, 1.0, 1.0]), max_mm=10.0)
    assert ray.stop_reason == "motor_limit"
    assert 1.2 <= ray.extent_mm <= 1.5 + 1e-9
    assert min(ray.motor_goals_rad) >= 0.0 and "motor 0" in ray.detail


def test_a_pom_that_stops_moving_ends_the_ray_as_no_progress():
    def pom(goals):
        moved = JACOBIAN @ (goals - GOALS0)
        moved[1] = min(moved[1], 2.0)
        return POM0 + moved

    grasp = ModelGrasp(pom)
    ray = drive(grasp, "+y", max_mm=10.0, stall_steps=4)
    assert ray.stop_reason == "no_progress"
    assert ray.extent_mm == pytest.approx(2.0, abs=0.01)
    assert ray.linearisations >= 1  # re-linearised once it stalled


def test_a_pom_pushed_off_the_ray_ends_it_as_off_ray():
    # Once past 2 mm along +y the POM jumps 3 mm along x, which no motor moves back.
    jumped = []

    def pom(goals):
        moved = JACOBIAN @ (goals - GOALS0)
        if moved[1] > 2.0 and not jumped:
            jumped.append(True)
        moved[0] = 3.0 if jumped else 0.0
        return POM0 + moved

    ray = drive(ModelGrasp(pom), "+y", max_mm=10.0)
    assert ray.stop_reason == "off_ray"
    assert 1.5 <= ray.extent_mm <= 2.0
    assert abs(ray.end_mm[0]) < 1e-9  # the accepted end point is on the ray


def test_a_pom_far_from_its_target_is_a_lost_object():
    def pom(goals):
        moved = JACOBIAN @ (goals - GOALS0)
        if moved[1] > 2.0:
            moved[2] -= 30.0  # dropped
        return POM0 + moved

    ray = drive(ModelGrasp(pom), "+y", max_mm=10.0)
    assert ray.stop_reason == "object_lost"
    assert 1.5 <= ray.extent_mm <= 2.0


def test_every_stop_is_one_of_the_named_reasons():
    for label in core_reach.ray_directions("xy"):
        ray = drive(ModelGrasp(), label, max_mm=1.0)
        assert ray.stop_reason in core_reach.STOP_REASONS


def test_bad_options_are_refused_naming_the_option():
    for options, match in ((dict(step_mm=0.0), "step_mm must be a positive"),
                           (dict(max_mm=1.0, step_mm=2.0), "must not exceed max_mm"),
                           (dict(slack_tension=-1.0), "slack_tension"),
                           (dict(stall_steps=0), "stall_steps"),
                           (dict(rays=("+q",)), r"unknown ray '\+q'")):
        with pytest.raises(ValueError, match=match):
            CheckReachOptions(ReachOptions(**options))


def test_the_command_refuses_bad_rays_and_a_table_without_a_box(capsys, tmp_path):
    BadInput(capsys, ["sim", "reach", "--rays", "+x,+w"], r"unknown ray '\+w'")
    BadInput(capsys, ["sim", "reach", "--rays", "+x", "--write", str(tmp_path / "t.json")],
             "need the box, i.e. the six axis rays")
    BadInput(capsys, ["sim", "reach", "--object", "nope"], "unknown object 'nope'")
    BadInput(capsys, ["sim", "reach", "--step_mm", "-1"], "step_mm must be a positive")


def test_one_short_ray_of_the_simulated_cylinder(capsys, tmp_path):
    # The grasp (about 3 s simulated) and about 1 mm along +y: the full record.
    status = main(["sim", "reach", "--object", "yellow_cylinder", "--rays", "+y", "--max_mm",
                   "1", "--json", "--no_progress"])
    assert status == 0
    record = json.loads(capsys.readouterr().out, parse_constant=lambda constant: 1 / 0)
    assert record["object"] == "yellow_cylinder"
    (ray,) = record["rays"]
    assert ray["ray"] == "+y" and ray["stop_reason"] in core_reach.STOP_REASONS
    assert 0.0 < ray["extent_mm"] <= 1.0
    assert record["box_min_mm"] is None and record["contains_paper_path"] is None
    assert all(t > 20.0 for t in record["tendon_tensions_n"])
    assert all(m > 0.0 for m in record["motor_margin_lower_rad"] + record["motor_margin_upper_rad"])
    assert np.shape(record["jacobian_mm_per_rad"]) == (3, 3)
    assert set(core_reach.KEY_FIELDS) <= set(record)
