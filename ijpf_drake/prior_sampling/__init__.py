"""Offline prior sampling driven by the Model O MultibodyPlant (paper Sec. III-C).

Recommended import::

    from ijpf_drake.prior_sampling import (
        PriorSamplingConfig, QuasiStaticConfig, build_prior, sample_jacobians)

    config = PriorSamplingConfig(n_samples=500_000, seed=0)
    jacobians = sample_jacobians(config)                  # (n, 6, 3), chunked, resumable
    build_prior(jacobians, config=config, task_space="position").save("prior.npz")

or from the shell::

    ijpf prior sample --task_space position --samples 500000 --seed 0
    ijpf prior validate --prior models/priors/model_o_position.npz --grasps 200 --json
    ijpf bench prior --samples 50000 --json

The parts:

* :mod:`~ijpf_drake.prior_sampling.hand_model` reads the hand's kinematics,
  springs, tendons, servo gains and fingertip pads from the plant once and
  evaluates fingertip positions and Jacobians for batches in NumPy (tested
  against the plant's own ``CalcPointsPositions`` and
  ``CalcJacobianTranslationalVelocity``).
* :mod:`~ijpf_drake.prior_sampling.quasi_static` samples hand-object
  systems as the paper does (joint angles uniform in range, POM uniform in
  the camera view, fingertip distances fixed), finds the quasi-static
  equilibrium for a motor configuration and differentiates it (central
  finite differences of +/- 0.00025 rad, or the implicit-function theorem).
* :mod:`~ijpf_drake.prior_sampling.runner` runs it in seeded chunks on an
  executor, resumably, and builds the
  :class:`~ijpf_drake.core.prior.InverseJacobianPrior`.
* :mod:`~ijpf_drake.prior_sampling.dynamic` measures the same Jacobian in
  the full contact simulation, :mod:`~ijpf_drake.prior_sampling.validation`
  scores a prior against those measurements.

Importing this package does not import Drake (the plant is built when first
needed).
"""

from ijpf_drake.prior_sampling.quasi_static import QuasiStaticConfig
from ijpf_drake.prior_sampling.runner import (
    PriorSamplingConfig,
    build_prior,
    inverse_jacobians,
    sample_jacobians,
)

__all__ = [
    "PriorSamplingConfig",
    "QuasiStaticConfig",
    "build_prior",
    "inverse_jacobians",
    "sample_jacobians",
]
