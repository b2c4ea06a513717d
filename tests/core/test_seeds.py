"""One seed derivation: each purpose's stream, and the values the call sites drew before."""

import numpy as np
import pytest

from ijpf_drake.core.seeds import PURPOSES, derive_rng, derive_seed_sequence


@pytest.mark.parametrize("seed", [0, 1, 24, 2**40])
def test_each_purpose_draws_what_its_call_site_drew_before(seed):
    filter_seed, explore_seed = np.random.SeedSequence(seed).spawn(2)
    np.testing.assert_array_equal(derive_rng(seed, "filter").random(4),
                                  np.random.default_rng(filter_seed).random(4))
    np.testing.assert_array_equal(derive_rng(seed, "exploration").random(4),
                                  np.random.default_rng(explore_seed).random(4))
    for purpose in ("pom_noise", "identification_replay"):
        np.testing.assert_array_equal(derive_rng(seed, purpose).random(4),
                                      np.random.default_rng(seed).random(4))


def test_the_streams_of_a_run_differ_and_repeat():
    draws = {purpose: tuple(derive_rng(3, purpose).random(8)) for purpose in PURPOSES}
    # Purposes with different spawn keys draw different streams; "pom_noise" and
    # "identification_replay" share the seed's own (they never meet in one run).
    keys = {PURPOSES[purpose]: draw for purpose, draw in draws.items()}
    assert len(set(keys.values())) == len(keys) == 4
    assert tuple(derive_rng(3, "filter").random(8)) == draws["filter"]
    assert tuple(derive_rng(4, "filter").random(8)) != draws["filter"]


def test_bad_seeds_and_purposes_are_refused():
    with pytest.raises(ValueError, match="unknown seed purpose 'particles'"):
        derive_seed_sequence(0, "particles")
    for bad in (-1, 1.5, True, "1"):
        with pytest.raises(ValueError, match="random_seed must be an integer >= 0"):
            derive_rng(bad, "filter")
