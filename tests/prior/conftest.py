"""Fixtures shared by the prior-sampling tests."""

from __future__ import annotations

import pytest

from ijpf_drake.prior_sampling.hand_model import LoadModelOHandModel


@pytest.fixture(scope="module")
def model():
    """The quasi-static hand model read from the Model O plant."""
    return LoadModelOHandModel()
