"""filter.variant and its options: what the Diagram hands the core filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ijpf_drake.core.estimators import DEFAULT_SIGMA
from ijpf_drake.scenario import (
    TEMPERED_SIGMA,
    ApplyScenarioOverrides,
    FilterConfig,
    Scenario,
    baseline_estimator_options,
    derived_chi_noise,
    filter_options,
)


def _scenario(text: str = "{}") -> Scenario:
    return ApplyScenarioOverrides(Scenario(), text)


def _options(text: str = "{}") -> dict:
    """What the Diagram's self-identification system hands the core filter."""
    scenario = _scenario(text)
    return filter_options(scenario.filter, derived_chi_noise=derived_chi_noise(scenario))


def test_the_default_is_the_tempered_filter_and_classic_has_no_noise_term():
    options = _options()
    assert options["variant"] == "tempered" and options["tolerance"] == 0.5
    classic = _options("{filter: {variant: classic}}")
    assert classic["weighting"] == "joint" and classic["chi_noise"] == 0.0


def test_the_tempered_filter_gets_the_pom_noise_derived():
    options = _options("{filter: {variant: tempered}}")
    expected = 5e-5 * math.sqrt(2.0 / 30.0)  # 30 samples a pose, the default
    assert options["chi_noise"] == pytest.approx([expected] * 3)
    assert "jitter" not in options and "weighting" not in options
    # Set, it is taken as it is; without a POM source to derive it from, it must be set.
    assert _options("{filter: {variant: tempered, chi_noise: 1.0e-5}}")["chi_noise"] == 1e-5
    with pytest.raises(ValueError, match="'tempered' needs filter.chi_noise"):
        filter_options(FilterConfig(variant="tempered"))


def test_a_baseline_shares_the_filter_noise_model():
    scenario = _scenario("{filter: {sigma: 3.0e-3}, estimator: {name: rls, "
                         "options: {forgetting: 0.95}}}")
    options = baseline_estimator_options(scenario.filter, options=scenario.estimator.options,
                                         derived_chi_noise=derived_chi_noise(scenario))
    assert options["sigma"] == 3e-3 and options["forgetting"] == 0.95
    assert options["chi_noise"] == pytest.approx([5e-5 * math.sqrt(2.0 / 30.0)] * 3)
    assert baseline_estimator_options(FilterConfig())["chi_noise"] == 0.0


def test_sigma_left_out_is_the_variants_own_and_shared_by_the_baselines():
    assert _options()["sigma"] == TEMPERED_SIGMA
    for variant in ("classic", "paper"):
        assert _options(f"{{filter: {{variant: {variant}}}}}")["sigma"] == DEFAULT_SIGMA
    assert baseline_estimator_options(FilterConfig())["sigma"] == TEMPERED_SIGMA
    assert baseline_estimator_options(FilterConfig(variant="classic"))["sigma"] == DEFAULT_SIGMA
    # Given, it is taken as it is by every variant.
    assert _options("{filter: {sigma: 5.0e-3}}")["sigma"] == 5e-3
    assert _options("{filter: {variant: classic, sigma: 5.0e-3}}")["sigma"] == 5e-3
    assert TEMPERED_SIGMA != DEFAULT_SIGMA


def test_the_derived_noise_follows_the_pom_and_the_averaging():
    scenario = _scenario("{pom: !GroundTruthPom {position_noise: 1.0e-4, rotation_noise: 2.0e-3},"
                         " exploration: {average_samples: 2}, task_space: pose}")
    assert derived_chi_noise(scenario) == pytest.approx([1e-4] * 3 + [2e-3] * 3)
    camera = _scenario("{pom: !CameraPom {}, exploration: {average_samples: 8}}")
    assert derived_chi_noise(camera) == pytest.approx([2.5e-5] * 3)


def test_classic_and_paper_keep_their_own_options():
    classic = _options("{filter: {variant: classic, weighting: per_motor}}")
    assert classic["weighting"] == "per_motor" and classic["chi_noise"] == 0.0
    assert classic["dtype"] is np.float32
    paper = _options("{filter: {variant: paper, epsilon: 1.0e-14}}")
    assert paper["epsilon"] == 1e-14 and "weighting" not in paper


def test_an_option_the_variant_does_not_take_is_refused():
    with pytest.raises(ValueError, match=r"\['jitter'\] do not apply to filter.variant 'tempered'"):
        _options("{filter: {variant: tempered, jitter: paper}}")
    with pytest.raises(ValueError, match=r"\['move_steps'\] do not apply"):
        _options("{filter: {variant: paper, move_steps: 5}}")
    with pytest.raises(ValueError, match="unknown filter variant 'best'"):
        _options("{filter: {variant: best}}")
    with pytest.raises(ValueError, match="filter.dtype"):
        _options("{filter: {variant: classic, dtype: float16}}")
