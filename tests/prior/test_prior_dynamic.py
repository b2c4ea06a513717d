"""One grasp measured in the contact simulation against the shipped prior."""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest

from ijpf_drake.cli import main
from ijpf_drake.commands.prior_sample import add_arguments, default_measurements
from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.prior_sampling.dynamic import (
    DynamicGrasp,
    DynamicSamplerConfig,
    measure_dynamic_jacobian,
    random_grasps,
)
from ijpf_drake.prior_sampling.runner import default_output
from ijpf_drake.prior_sampling.validation import (
    load_measurements,
    prior_from_measurements,
    save_measurements,
    score_prior,
)
from tests.command_line import BadInput


def test_measured_inverse_jacobian_is_covered_by_the_shipped_prior():
    path = default_output("position")
    if not path.exists():
        pytest.fail(f"the shipped prior {path} is missing (see models/priors/README.md)")
    prior = InverseJacobianPrior.load(path, n_motors=3, n_task=3)
    measurement = measure_dynamic_jacobian(DynamicGrasp(object_name="white_cuboid"),
                                           config=DynamicSamplerConfig())
    assert measurement.closed and measurement.held
    assert np.isfinite(measurement.jacobian).all()
    # Closing all three motors pulls the object towards the palm (-z in the camera).
    assert measurement.jacobian[2].sum() < 0
    report = score_prior(prior, [measurement])
    assert report["grasps"] == 1
    assert report["coverage_2std"] >= 7 / 9


def test_random_grasps_are_reproducible_and_cycle_the_objects():
    first = random_grasps(10, seed=4)
    assert first == random_grasps(10, seed=4)
    assert first[:3] == random_grasps(3, seed=4)
    assert len({grasp.object_name for grasp in first[:8]}) == 8
    assert first != random_grasps(10, seed=5)


def test_random_grasps_of_some_objects_are_the_sequence_s_grasps_of_them():
    pears = random_grasps(5, seed=4, objects=("yellow_pear",))
    assert pears == [g for g in random_grasps(40, seed=4) if g.object_name == "yellow_pear"]
    two = random_grasps(4, seed=4, objects=("brush", "white_cuboid"))
    assert [g.object_name for g in two] == ["white_cuboid", "brush"] * 2
    assert two == [g for g in random_grasps(16, seed=4)
                   if g.object_name in ("white_cuboid", "brush")]
    for objects in (("teapot",), ()):
        with pytest.raises(ValueError, match="objects must name one or more of"):
            random_grasps(3, seed=4, objects=objects)


@pytest.mark.parametrize("kwargs, match", [
    ({"object_name": "teapot"}, "unknown object 'teapot'"),
    ({"object_name": "white_cuboid", "tension_scale": 0.0}, "tension_scale"),
    ({"object_name": "white_cuboid", "exploration": ((0.1, 0.2),)}, "exploration"),
])
def test_bad_grasp_is_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DynamicGrasp(**kwargs)


def test_bad_dynamic_sampler_configuration_is_rejected():
    with pytest.raises(ValueError, match="perturbation"):
        DynamicSamplerConfig(perturbation=0.0)
    with pytest.raises(ValueError, match="settle_time"):
        DynamicSamplerConfig(settle_time=-1.0)


def test_prior_sample_from_the_contact_simulation(tmp_path, capsys):
    measurements = tmp_path / "grasps.npz"
    out = tmp_path / "prior.npz"
    arguments = ["prior", "sample", "--source", "contact_simulation", "--grasps", "2",
                 "--grasp_seed", "7", "--measurements", str(measurements), "--workers", "1",
                 "--no_progress", "--json"]
    assert main(arguments + ["--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["samples"] == 2 and summary["source"] == "contact_simulation"
    prior = InverseJacobianPrior.load(out, n_motors=3, n_task=3)
    assert prior.metadata.extra["source"] == "contact_simulation"
    assert prior.metadata.extra["grasps_measured"] == 2
    assert "--grasps 2 --grasp_seed 7" in prior.metadata.method
    saved = load_measurements(measurements)
    truths = np.stack([m.inverse("position") for m in saved])
    np.testing.assert_allclose(prior.mean, np.median(truths, axis=0))
    # The pose prior reuses the measurements: no second simulation, which would
    # have written the measurement file again.
    pose_out = tmp_path / "pose.npz"
    written = measurements.stat().st_mtime_ns
    assert main(arguments + ["--out", str(pose_out), "--task_space", "pose"]) == 0
    assert json.loads(capsys.readouterr().out)["measurements"] == str(measurements)
    assert measurements.stat().st_mtime_ns == written
    assert InverseJacobianPrior.load(pose_out, n_motors=3, n_task=6).metadata.n_samples == 2
    # A measurement file of another size is refused, not silently reused.
    BadInput(capsys, arguments[:5] + ["3"] + arguments[6:] + ["--out", str(out)],
             "holds 2 measurements, not the 3 of --grasps")
    # So is one of objects that --objects leaves out.
    BadInput(capsys, arguments + ["--out", str(out), "--objects", "brush"],
             r"measurements of \['white_cuboid', 'yellow_cylinder'\], objects that "
             r"--objects brush")
    # And so is one measured with the stiction contact model (the default)
    # for a prior that asks for none.
    BadInput(capsys, arguments + ["--out", str(out), "--no_pad_stiction"],
             r"measured with the stiction contact model, this run is without it "
             r"\(--no_pad_stiction\)")
    # --objects selects grasps, which the plain quasi-static model has none of.
    BadInput(capsys, ["prior", "sample", "--source", "quasi_static", "--objects", "brush",
                      "--samples", "10", "--out", str(out)],
             "--objects selects the contact simulation's")


def test_the_stiction_contact_model_reaches_the_measured_scene(monkeypatch):
    import ijpf_drake.sim

    seen = []

    def record(config):
        seen.append(config)
        raise RuntimeError("recorded")

    monkeypatch.setattr(ijpf_drake.sim, "BuildGraspedScene", record)
    for pad_stiction in (False, True):
        with pytest.raises(RuntimeError, match="recorded"):
            measure_dynamic_jacobian(DynamicGrasp(object_name="brush"),
                                     config=DynamicSamplerConfig(pad_stiction=pad_stiction))
    assert [config.pad_stiction for config in seen] == [False, True]
    assert {config.object_name for config in seen} == {"brush"}
    # Its measurements have their own default file (the settings' hash).
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    plain, stiction, default = (default_measurements(parser.parse_args(extra))
                                for extra in (["--no_pad_stiction"], ["--pad_stiction"], []))
    assert plain != stiction and plain.parent == stiction.parent
    assert default == stiction


def test_prior_from_measurements_needs_two_usable_grasps(tmp_path):
    measurement = measure_dynamic_jacobian(DynamicGrasp(object_name="green_cube"),
                                           config=DynamicSamplerConfig())
    dropped = dataclasses.replace(measurement, held=False)
    path = tmp_path / "m.npz"
    save_measurements(path, [measurement, dropped], pad_stiction=True)
    with pytest.raises(ValueError, match="at least 2 grasps that closed and held.*1 of the 2"):
        prior_from_measurements(load_measurements(path), task_space="position",
                                config=DynamicSamplerConfig(), seed=0)
