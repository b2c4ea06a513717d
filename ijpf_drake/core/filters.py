"""The self-identification filters by name (pure NumPy): one factory for the Diagram.

Recommended import::

    from ijpf_drake.core.filters import make_filter

    pf = make_filter("tempered", prior, rng=np.random.default_rng(seed), chi_noise=2.24e-5)

Three variants, one interface (``update(u, chi_delta)`` returning a
:class:`~ijpf_drake.core.particle_filter.FilterUpdate`, ``estimate()``,
``converged``, ``iterations``, ``reset()``):

``"tempered"``
    :class:`~ijpf_drake.core.tempered_filter.TemperedInverseJacobianFilter`:
    adaptive tempering with resample-move against the posterior of every move,
    the POM noise in the likelihood, a defensive prior mixture and the shared
    convergence test (:mod:`ijpf_drake.core.convergence`); the Diagram's
    default (``FilterConfig.variant``), on the forward
    model ``chi_delta = pinv(rho) u + noise`` (task spaces ``"position"`` and
    ``"pose"``; at most as many motors as task dimensions). It
    also offers ``row_covariance()`` and ``noise_variance()`` (active
    exploration needs them).
``"paper"``
    Algorithm 1 as printed:
    :class:`~ijpf_drake.core.particle_filter.InverseJacobianParticleFilter`
    with one weight per particle (``weighting="joint"``), the Gaussian
    likelihood, the weighted std as jitter (``jitter="paper"``) and Eq. 9 with
    the paper's epsilon 9e-15.
``"classic"`` (the Diagram's default until December 2026)
    the same class with every option of its own (``weighting``, ``jitter``,
    ``likelihood``, ``chi_noise``, ...).

:data:`VARIANT_OPTIONS` lists the options each variant takes;
:func:`make_filter` rejects any other with a ``ValueError`` that names it.
"""

from __future__ import annotations

import numpy as np

from ijpf_drake.core.particle_filter import InverseJacobianParticleFilter
from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.core.tempered_filter import TemperedInverseJacobianFilter

VARIANT_OPTIONS: dict[str, tuple[str, ...]] = {
    "tempered": ("n_particles", "sigma", "chi_noise", "ess_fraction", "move_steps",
                 "defensive_fraction", "defensive_scale", "tolerance", "patience", "quantile"),
    "paper": ("n_particles", "sigma", "epsilon", "patience", "resampling", "dtype", "backend",
              "device"),
    "classic": ("n_particles", "sigma", "epsilon", "patience", "resampling", "likelihood",
                "jitter", "min_jitter_relative", "dtype", "backend", "device",
                "jitter_bandwidth", "weighting", "chi_noise"),
}
"""The keyword options of each variant."""

VARIANTS = tuple(VARIANT_OPTIONS)
"""The variant names."""

DEFAULT_VARIANT = "classic"


def check_variant(name) -> str:
    """``name`` if it is a variant, else a ``ValueError`` listing them."""
    if name not in VARIANT_OPTIONS:
        raise ValueError(f"unknown filter variant {name!r}; expected one of {list(VARIANTS)!r}")
    return name


def make_filter(variant: str, prior: InverseJacobianPrior, *, rng: np.random.Generator,
                **options):
    """The filter ``variant`` over ``prior``, drawing from ``rng``, with ``options``.

    Raises:
        ValueError: an unknown variant, an option the variant does not take
            (the message names both), or a bad value (the filter's message).
    """
    check_variant(variant)
    unknown = sorted(set(options) - set(VARIANT_OPTIONS[variant]))
    if unknown:
        raise ValueError(f"filter variant {variant!r} does not take the options {unknown!r}; "
                         f"it takes {list(VARIANT_OPTIONS[variant])!r}")
    if variant == "tempered":
        return TemperedInverseJacobianFilter(prior, rng=rng, **options)
    if variant == "paper":
        return InverseJacobianParticleFilter(prior, rng=rng, weighting="joint", jitter="paper",
                                             likelihood="gaussian", **options)
    return InverseJacobianParticleFilter(prior, rng=rng, **options)
