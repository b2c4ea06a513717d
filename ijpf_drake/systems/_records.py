"""Cheap copies of the systems' abstract states.

Drake copies a system's abstract state before every unrestricted update (a
``copy.deepcopy`` for a Python value), so a state that keeps its history
(the controller's steps, the filter's updates) would cost more with every
tick: 2-4 ms a tick at the end of the main job. The histories are append-only
lists of records that are never changed once made (frozen dataclasses with
read-only arrays), so a copy of the state gets new lists that share the
records, and a deep copy of everything else.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np


def read_only(array) -> np.ndarray:
    """A read-only copy of ``array`` (float), for a record kept in a history."""
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


def deepcopy_sharing_records(state, memo: dict, record_fields: tuple[str, ...]):
    """``copy.deepcopy(state)`` for a dataclass whose ``record_fields`` are
    append-only lists of immutable records: the copy's lists are new lists of
    the same records; every other field is deep-copied."""
    copied = copy.copy(state)
    memo[id(state)] = copied
    for field in dataclasses.fields(state):
        value = getattr(state, field.name)
        if field.name in record_fields:
            value = list(value)
        else:
            value = copy.deepcopy(value, memo)
        object.__setattr__(copied, field.name, value)
    return copied
