"""The quasi-static equilibrium and its two derivatives."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ijpf_drake.prior_sampling.quasi_static import (
    QuasiStaticConfig,
    _candidate_systems,
    sample_systems,
    solve_compliant_equilibrium,
    solve_equilibrium,
)
from ijpf_drake.prior_sampling.quasi_static_jacobians import (
    finite_difference_jacobians,
    implicit_jacobians,
)


@pytest.mark.parametrize("config", [
    QuasiStaticConfig(),
    QuasiStaticConfig(stop_probability=0.3),
    QuasiStaticConfig(contact_model="point"),
    QuasiStaticConfig(contact_model="point", closure_stiffness=5e3),
    QuasiStaticConfig(passive_joints=True),
    QuasiStaticConfig(passive_joints=True, stop_probability=0.3,
                      contact_rotational_stiffness=3.0),
], ids=["compliant", "compliant-stops", "point", "point-compliant-closure", "passive-joints",
        "passive-joints-stops"])
def test_finite_differences_agree_with_the_implicit_derivative(model, config):
    systems, _ = sample_systems(model, config=config, n=300, rng=np.random.default_rng(5))
    implicit = implicit_jacobians(model, systems, config=config)
    differences, converged = finite_difference_jacobians(model, systems, config=config,
                                                         perturbation=0.00025)
    assert converged.mean() > 0.97
    scale = np.abs(implicit).max(axis=(1, 2))
    error = np.abs(differences - implicit).max(axis=(1, 2)) / scale
    # O(h^2) truncation: agree to 1e-5 for all but a few ill-conditioned systems.
    assert np.mean(error[converged] < 1e-5) > 0.97
    assert np.median(error[converged]) < 1e-7


def test_sampled_systems_are_equilibria(model):
    config = QuasiStaticConfig()
    systems, candidates = sample_systems(model, config=config, n=200,
                                         rng=np.random.default_rng(6))
    assert len(systems) == 200 and candidates >= 200
    q, x, rotation, residual = solve_compliant_equilibrium(
        model, systems, systems.motor_goals, config=config)
    # Newton does not move a system that already is in equilibrium.
    np.testing.assert_allclose(q, systems.joint_angles, atol=1e-10)
    np.testing.assert_allclose(x, 0.0, atol=1e-10)
    np.testing.assert_allclose(rotation, np.broadcast_to(np.eye(3), rotation.shape), atol=1e-10)
    assert residual.max() < 1e-9
    point = dataclasses.replace(config, contact_model="point")
    q, _, residual = solve_equilibrium(model, systems, systems.motor_goals)
    np.testing.assert_allclose(q, systems.joint_angles, atol=1e-10)
    assert point.contact_model == "point"
    # Plausible grasps: tendons taut within range, goals within the servo's limits.
    assert np.all((systems.tensions >= config.tension_range[0])
                  & (systems.tensions <= model.max_tension))
    assert np.all((systems.motor_goals >= model.motor_lower)
                  & (systems.motor_goals <= model.motor_upper))
    low, high = config.depth_range()
    assert np.all((systems.pom_position[:, 2] >= low) & (systems.pom_position[:, 2] <= high))


def test_sampled_systems_with_passive_joints_are_equilibria(model):
    config = QuasiStaticConfig(passive_joints=True)
    systems, _ = sample_systems(model, config=config, n=200, rng=np.random.default_rng(6))
    q, x, rotation, residual = solve_compliant_equilibrium(
        model, systems, systems.motor_goals, config=config)
    assert q.shape == (200, 3, 4)
    np.testing.assert_allclose(q[:, :, 2:], systems.joint_angles, atol=1e-10)
    np.testing.assert_allclose(q[:, :, :2], systems.passive_angles, atol=1e-10)
    np.testing.assert_allclose(x, 0.0, atol=1e-10)
    np.testing.assert_allclose(rotation, np.broadcast_to(np.eye(3), rotation.shape), atol=1e-10)
    assert residual.max() < 1e-9
    # The passive joints sit at 0; a free one's spring rests where the SDF
    # spring's deflection under the preload (minus the rest angle) is within
    # the joint's range; the others, and the thumb's welded swivel, are held.
    assert np.all(systems.passive_angles == 0.0)
    assert np.all(systems.passive_held[:, 2, 0])
    free = ~systems.passive_held
    assert 0.2 < free.mean() < 1.0
    deflection = (model.passive_nominal - systems.passive_reference)[free]
    assert np.all((deflection > np.broadcast_to(model.passive_lower, free.shape)[free])
                  & (deflection < np.broadcast_to(model.passive_upper, free.shape)[free]))


def test_passive_joints_make_the_fingers_more_compliant(model):
    # Same systems, passive joints at 0 and all held: the same Jacobians as
    # without the option; free passive springs let the object move more.
    config = QuasiStaticConfig()
    systems, _ = sample_systems(model, config=config, n=200, rng=np.random.default_rng(10))
    passive = dataclasses.replace(config, passive_joints=True)
    # The option samples the same systems; it only adds the passive springs.
    same, _ = sample_systems(model, config=passive, n=200, rng=np.random.default_rng(10))
    np.testing.assert_array_equal(same.joint_angles, systems.joint_angles)
    np.testing.assert_array_equal(same.motor_goals, systems.motor_goals)
    held = implicit_jacobians(model, systems, config=config)
    np.testing.assert_allclose(implicit_jacobians(model, systems, config=passive), held,
                               rtol=0, atol=1e-9 * np.abs(held).max())
    free = dataclasses.replace(systems, passive_held=np.broadcast_to(
        ~model.passive_present, systems.passive_held.shape).copy())
    moved = implicit_jacobians(model, free, config=passive)
    size = np.linalg.norm(moved[:, :3], axis=(1, 2)) / np.linalg.norm(held[:, :3], axis=(1, 2))
    assert np.median(size) > 1.5


def test_stiff_compliant_contacts_reduce_to_the_point_model(model):
    stiff = QuasiStaticConfig(contact_stiffness=1e9, contact_rotational_stiffness=0.0)
    point = QuasiStaticConfig(contact_model="point")
    systems, _ = sample_systems(model, config=point, n=200, rng=np.random.default_rng(7))
    a = implicit_jacobians(model, systems, config=stiff)
    b = implicit_jacobians(model, systems, config=point)
    error = np.abs(a - b).max(axis=(1, 2)) / np.abs(b).max(axis=(1, 2))
    assert np.median(error) < 1e-3


def test_motor_moves_close_the_finger(model):
    config = QuasiStaticConfig()
    systems, _ = sample_systems(model, config=config, n=200, rng=np.random.default_rng(8))
    goals = systems.motor_goals + np.array([0.01, 0.0, 0.0])
    q, _, _, _ = solve_compliant_equilibrium(model, systems, goals, config=config)
    radii = model.tendon_joint_radii[0]
    excursion = (q[:, 0] - systems.joint_angles[:, 0]) @ radii
    # Pulling the right tendon wraps more of it on the right finger's pulleys.
    assert np.all(excursion > 0)
    assert np.all(excursion < model.tendon_motor_radius[0] * 0.01 + 1e-12)


# Ranges like those of the simulated grasps (calibrate_quasi_static).
GRASP_JOINT_RANGES = (((0.0, 0.04), (0.0, 0.04), (0.0, 0.08)),
                      ((0.3, 0.26), (0.25, 0.27), (0.18, 0.44)))
GRASP_POM_BOX = ((-0.003, -0.001, 0.041), (0.032, 0.012, 0.082))


def test_sampling_stays_within_the_given_joint_ranges_and_pom_box(model):
    config = QuasiStaticConfig(joint_ranges=GRASP_JOINT_RANGES, pom_box=GRASP_POM_BOX,
                               passive_joints=True, contact_rotational_stiffness=3.0)
    systems, _ = sample_systems(model, config=config, n=300, rng=np.random.default_rng(12))
    low, high = (np.array(bound) for bound in GRASP_JOINT_RANGES)
    assert np.all((systems.joint_angles >= low) & (systems.joint_angles <= high))
    # The whole range is used, not a corner of it.
    assert np.all(systems.joint_angles.max(axis=0) - systems.joint_angles.min(axis=0)
                  > 0.5 * (high - low))
    box_low, box_high = (np.array(bound) for bound in GRASP_POM_BOX)
    assert np.all((systems.pom_position >= box_low) & (systems.pom_position <= box_high))
    # Still equilibria, and the derivatives still agree.
    _, _, _, residual = solve_compliant_equilibrium(model, systems, systems.motor_goals,
                                                    config=config)
    assert residual.max() < 1e-9
    implicit = implicit_jacobians(model, systems, config=config)
    differences, converged = finite_difference_jacobians(model, systems, config=config,
                                                         perturbation=0.00025)
    error = (np.abs(differences - implicit).max(axis=(1, 2))
             / np.abs(implicit).max(axis=(1, 2)))
    assert converged.mean() > 0.97 and np.median(error[converged]) < 1e-7


def test_the_default_ranges_are_the_joint_limits_and_the_camera_view(model):
    config = QuasiStaticConfig()
    low, high = config.joint_bounds(model)
    np.testing.assert_array_equal(low, model.lower)
    np.testing.assert_array_equal(high, model.upper)
    systems, _ = sample_systems(model, config=config, n=200, rng=np.random.default_rng(13))
    # Nearly straight fingers are a small corner of the paper's sampling.
    assert np.mean(np.all(systems.joint_angles < 0.45, axis=(1, 2))) < 0.05


def test_joint_ranges_outside_the_joint_limits_are_refused(model):
    beyond = (GRASP_JOINT_RANGES[0], ((0.3, 0.26), (0.25, 0.27), (0.18, 9.0)))
    config = QuasiStaticConfig(joint_ranges=beyond)
    with pytest.raises(ValueError, match="joint_ranges .* reach outside the joint limits"):
        sample_systems(model, config=config, n=10, rng=np.random.default_rng(0))


@pytest.mark.parametrize("field, value", [
    ("joint_ranges", ((0.0, 0.1), (0.2, 0.3))),
    ("joint_ranges", (GRASP_JOINT_RANGES[1], GRASP_JOINT_RANGES[0])),
    ("joint_ranges", "straight"),
    ("pom_box", ((0.0, 0.0, 0.05), (0.01, 0.01, 0.04))),
    ("pom_box", ((0.0, 0.0, -0.05), (0.01, 0.01, 0.04))),
    ("pom_box", ((0.0, 0.0), (0.01, 0.01))),
    ("pom_box", ((0.0, 0.0, 0.04), (0.01, math.nan, 0.05))),
])
def test_bad_sampling_ranges_are_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        QuasiStaticConfig(**{field: value})


@pytest.mark.parametrize("field, value", [
    ("stop_probability", 1.0),
    ("tension_range", (5.0, 1.0)),
    ("contact_model", "welded"),
    ("contact_stiffness", math.inf),
    ("contact_rotational_stiffness", -1.0),
    ("friction", 0.0),
    ("pom_depth_range", (0.05, 0.01)),
    ("pad_coordinate_range", (-2.0, 0.0)),
    ("passive_joints", "yes"),
])
def test_bad_quasi_static_configuration_is_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        QuasiStaticConfig(**{field: value})


def test_passive_joints_need_the_compliant_contact_model():
    with pytest.raises(ValueError, match="passive_joints needs contact_model 'compliant'"):
        QuasiStaticConfig(contact_model="point", passive_joints=True)


def test_bad_perturbation_is_rejected(model):
    config = QuasiStaticConfig()
    systems, _ = sample_systems(model, config=config, n=4, rng=np.random.default_rng(9))
    for bad in (0.0, -0.00025, math.nan):
        with pytest.raises(ValueError, match="perturbation"):
            finite_difference_jacobians(model, systems, config=config, perturbation=bad)


def test_candidates_count_gives_the_acceptance_rate(model):
    config = QuasiStaticConfig()
    systems, candidates = sample_systems(model, config=config, n=200,
                                         rng=np.random.default_rng(21))
    # One first batch of 30,000 holds them all; only the candidates up to the
    # 200th kept one count.
    assert len(systems) == 200 and 200 <= candidates < 30_000
    accepted, _ = _candidate_systems(model, config=config, n=20_000,
                                     rng=np.random.default_rng(22))
    rate = len(accepted) / 20_000
    assert abs(200 / candidates - rate) < 0.25 * rate
