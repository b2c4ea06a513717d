"""filter.variant and its options: what the Diagram hands the core filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ijpf_drake.scenario import ApplyScenarioOverrides, Scenario, derived_chi_noise, filter_options


def _scenario(text: str = "{}") -> Scenario:
    return ApplyScenarioOverrides(Scenario(), text)


def test_the_default_is_the_classic_filter_without_the_noise_term():
    options = filter_options(_scenario())
    assert options["variant"] == "classic"
    assert options["weighting"] == "joint" and options["chi_noise"] == 0.0


def test_the_tempered_filter_gets_the_pom_noise_derived():
    options = filter_options(_scenario("{filter: {variant: tempered}}"))
    expected = 5e-5 * math.sqrt(2.0 / 10.0)
    assert options["chi_noise"] == pytest.approx([expected] * 3)
    assert "jitter" not in options and "weighting" not in options


def test_the_derived_noise_follows_the_pom_and_the_averaging():
    scenario = _scenario("{pom: !GroundTruthPom {position_noise: 1.0e-4, rotation_noise: 2.0e-3},"
                         " exploration: {average_samples: 2}, task_space: pose}")
    assert derived_chi_noise(scenario) == pytest.approx([1e-4] * 3 + [2e-3] * 3)
    camera = _scenario("{pom: !CameraPom {}, exploration: {average_samples: 8}}")
    assert derived_chi_noise(camera) == pytest.approx([2.5e-5] * 3)


def test_classic_and_paper_keep_their_own_options():
    classic = filter_options(_scenario("{filter: {variant: classic, weighting: per_motor}}"))
    assert classic["weighting"] == "per_motor" and classic["chi_noise"] == 0.0
    assert classic["dtype"] is np.float32
    paper = filter_options(_scenario("{filter: {variant: paper, epsilon: 1.0e-14}}"))
    assert paper["epsilon"] == 1e-14 and "weighting" not in paper


def test_an_option_the_variant_does_not_take_is_refused():
    with pytest.raises(ValueError, match=r"\['jitter'\] do not apply to filter.variant 'tempered'"):
        filter_options(_scenario("{filter: {variant: tempered, jitter: paper}}"))
    with pytest.raises(ValueError, match=r"\['move_steps'\] do not apply"):
        filter_options(_scenario("{filter: {variant: paper, move_steps: 5}}"))
    with pytest.raises(ValueError, match="unknown filter variant 'best'"):
        filter_options(_scenario("{filter: {variant: best}}"))
    with pytest.raises(ValueError, match="filter.dtype"):
        filter_options(_scenario("{filter: {variant: classic, dtype: float16}}"))
