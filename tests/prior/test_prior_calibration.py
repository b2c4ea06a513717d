"""Calibrating the quasi-static sampling ranges on contact-simulation grasps."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from ijpf_drake.cli import main
from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.prior_sampling.dynamic import DynamicGrasp, DynamicMeasurement
from ijpf_drake.prior_sampling.quasi_static import QuasiStaticConfig
from ijpf_drake.prior_sampling.validation import (
    CALIBRATION_JOINT_MARGIN,
    calibrate_quasi_static,
    measured_with_pad_stiction,
    save_measurements,
)
from tests.command_line import BadInput


def _measurement(joint_angles, tensions, pom, *, held=True) -> DynamicMeasurement:
    """A measured grasp with the given state (the Jacobian does not enter calibration)."""
    return DynamicMeasurement(
        grasp=DynamicGrasp(object_name="white_cuboid"),
        jacobian=np.vstack([np.diag([1e-3, 2e-3, 3e-3]), np.eye(3) * 0.1]),
        pom_pose=np.concatenate([pom, [1.0, 0.0, 0.0, 0.0]]),
        motor_goals=np.array([1.0, 1.0, 1.2]), tendon_tensions=np.asarray(tensions, float),
        joint_angles=np.asarray(joint_angles, float), drift=np.zeros(6), closed=True,
        held=held)


# Two grasps spanning states like those of the simulated hand's grasps.
STRAIGHT = _measurement([[0.0, 0.04], [0.01, 0.05], [0.0, 0.08]], [53.0, 54.0, 70.0],
                        [-0.002, -0.001, 0.042])
BENT = _measurement([[0.13, 0.22], [0.15, 0.21], [0.15, 0.46]], [113.0, 112.0, 194.0],
                    [0.031, 0.017, 0.081])


def test_calibration_takes_the_measured_ranges(model):
    dropped = _measurement([[1.5, 1.5]] * 3, [5.0, 5.0, 5.0], [0.1, 0.1, 0.3], held=False)
    base = QuasiStaticConfig(passive_joints=True, contact_rotational_stiffness=3.0)
    config = calibrate_quasi_static([STRAIGHT, BENT, dropped], model=model, base=base)
    # The base's other settings are kept; the dropped grasp does not count.
    assert config.passive_joints and config.contact_rotational_stiffness == 3.0
    low, high = (np.array(bound) for bound in config.joint_ranges)
    margin = CALIBRATION_JOINT_MARGIN
    np.testing.assert_allclose(
        low, np.maximum(model.lower, np.minimum(STRAIGHT.joint_angles, BENT.joint_angles)
                        - margin))
    np.testing.assert_allclose(high, np.maximum(STRAIGHT.joint_angles, BENT.joint_angles)
                               + margin)
    assert low[0, 0] == model.lower[0, 0] == 0.0  # kept within the joint limits
    assert config.tension_range == (53.0, 194.0)
    np.testing.assert_allclose(config.pom_box, [[-0.002, -0.001, 0.042], [0.031, 0.017, 0.081]])
    # The result is a plain, JSON-friendly configuration (the run's manifest).
    json.dumps(dataclasses.asdict(config))


def test_calibration_needs_two_usable_grasps_and_a_margin(model):
    dropped = dataclasses.replace(BENT, held=False)
    with pytest.raises(ValueError, match="at least 2 grasps that closed and held.*1 of the 2"):
        calibrate_quasi_static([STRAIGHT, dropped], model=model)
    with pytest.raises(ValueError, match="joint_margin must be >= 0"):
        calibrate_quasi_static([STRAIGHT, BENT], model=model, joint_margin=-0.1)


def test_prior_sample_calibrated_on_saved_grasps(tmp_path, capsys):
    measurements = tmp_path / "grasps.npz"
    save_measurements(measurements, [STRAIGHT, BENT], pad_stiction=True)
    out = tmp_path / "prior.npz"
    arguments = ["prior", "sample", "--source", "quasi_static", "--samples", "200",
                 "--calibration_grasps", "2", "--grasp_seed", "5",
                 "--measurements", str(measurements), "--passive_joints", "on",
                 "--contact_rotational_stiffness", "3", "--workdir", str(tmp_path / "chunks"),
                 "--workers", "1", "--chunk_size", "100", "--derivative", "implicit",
                 "--no_progress", "--json", "--out", str(out)]
    assert main(arguments) == 0
    assert json.loads(capsys.readouterr().out)["samples"] == 200
    prior = InverseJacobianPrior.load(out, n_motors=3, n_task=3)
    sampled = prior.metadata.extra["config"]["quasi_static"]
    assert sampled["tension_range"] == [53.0, 194.0]
    assert sampled["pom_box"] == [[-0.002, -0.001, 0.042], [0.031, 0.017, 0.081]]
    assert prior.metadata.extra["calibration"]["grasps_used"] == 2
    assert "--passive_joints on --calibration_grasps 2 --grasp_seed 5 --chunk_size" in (
        prior.metadata.method)
    # A saved file of another size is refused, not silently reused.
    BadInput(capsys, [("3" if item == "2" else item) for item in arguments],
             "holds 2 measurements, not the 3 of --calibration_grasps")


@pytest.mark.parametrize("arguments, match", [
    (["--source", "quasi_static", "--calibration_grasps", "1"],
     "--calibration_grasps must be 0 .* or an integer >= 2, got 1"),
    (["--source", "contact_simulation", "--calibration_grasps", "4"],
     "--calibration_grasps calibrates --source quasi_static"),
])
def test_bad_calibration_options_are_rejected(tmp_path, arguments, match, capsys):
    BadInput(capsys, ["prior", "sample", *arguments, "--out", str(tmp_path / "p.npz"),
                      "--measurements", str(tmp_path / "none.npz"), "--no_progress"], match)


@pytest.mark.parametrize("extra, stiction", [([], True), (["--pad_stiction"], True),
                                             (["--no_pad_stiction"], False)])
def test_prior_validate_measures_and_records_the_contact_model(tmp_path, monkeypatch, capsys,
                                                               extra, stiction):
    import ijpf_drake.commands.prior_validate as validate_cli

    seen = []

    def measure(grasps, *, config, workers, progress, **_):
        seen.append(config)
        return [STRAIGHT, BENT]

    monkeypatch.setattr(validate_cli, "measure_grasps", measure)
    saved = tmp_path / "m.npz"
    assert main(["prior", "validate", "--grasps", "2", "--save_measurements", str(saved),
                 "--no_progress", "--json", *extra]) == 0
    assert json.loads(capsys.readouterr().out)["grasps"] == 2
    assert [config.pad_stiction for config in seen] == [stiction]
    assert measured_with_pad_stiction(saved) is stiction
