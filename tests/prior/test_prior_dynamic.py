"""One grasp measured in the contact simulation against the shipped prior."""

from __future__ import annotations

import numpy as np
import pytest

from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.prior_sampling.dynamic import (
    DynamicGrasp,
    DynamicSamplerConfig,
    measure_dynamic_jacobian,
    random_grasps,
)
from ijpf_drake.prior_sampling.sample_cli import default_output
from ijpf_drake.prior_sampling.validation import score_prior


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
