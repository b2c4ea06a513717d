"""Every random stream of a run, derived from one seed (pure NumPy).

Recommended import::

    from ijpf_drake.core.seeds import derive_rng

    rng = derive_rng(scenario.random_seed, "filter")

A scenario has one ``random_seed``; each part of a run that draws random
numbers takes its own stream from it, named by a purpose of :data:`PURPOSES`,
so that the streams are independent of each other and a run is the same for
a seed whoever builds it (the Diagram, an experiment replaying a run's moves,
the replay of recorded grasps). A purpose is a NumPy ``SeedSequence`` spawn
key under the seed:

``"pom_noise"`` (key ``()``, the seed's own stream)
    the ground-truth POM estimator's noise;
``"filter"`` (key ``(0,)``)
    the self-identification filter's particles (and every filter that must
    reproduce them: ``experiments/convergence.py`` replays a run's moves);
``"exploration"`` (key ``(1,)``)
    the self-identification system's exploratory moves;
``"reidentification"`` (key ``(2,)``)
    the controller's exploratory moves when it re-identifies a grasp that
    changed (``controller.reidentify``);
``"identification_replay"`` (key ``()``)
    the estimators of ``experiments/identification_replay.py``, seeded with
    the recorded grasp's seed itself.

``(0,)``, ``(1,)`` and ``(2,)`` are the first children of ``SeedSequence(seed).spawn(3)``
and ``()`` is ``default_rng(seed)``'s stream, the values these parts drew
before this module gathered them, so that no seeded number changed.
"""

from __future__ import annotations

import numpy as np

PURPOSES: dict[str, tuple[int, ...]] = {
    "pom_noise": (),
    "filter": (0,),
    "exploration": (1,),
    "reidentification": (2,),
    "identification_replay": (),
}
"""The spawn key of each purpose under a run's seed."""


def derive_seed_sequence(random_seed: int, purpose: str) -> np.random.SeedSequence:
    """The ``SeedSequence`` of ``purpose`` under ``random_seed`` (an integer >= 0).

    Raises:
        ValueError: ``random_seed`` is not a non-negative integer, or
            ``purpose`` is not one of :data:`PURPOSES` (the message lists them).
    """
    if isinstance(random_seed, bool) or not isinstance(random_seed, (int, np.integer)) or (
            random_seed < 0):
        raise ValueError(f"random_seed must be an integer >= 0, got {random_seed!r}")
    if purpose not in PURPOSES:
        raise ValueError(f"unknown seed purpose {purpose!r}; expected one of {list(PURPOSES)!r}")
    return np.random.SeedSequence(int(random_seed), spawn_key=PURPOSES[purpose])


def derive_rng(random_seed: int, purpose: str) -> np.random.Generator:
    """A ``Generator`` on the stream of ``purpose`` under ``random_seed``
    (see :func:`derive_seed_sequence`)."""
    return np.random.default_rng(derive_seed_sequence(random_seed, purpose))
