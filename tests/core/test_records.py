"""core.records: strict JSON (null for NaN and inf, NumPy types as Python)."""

import dataclasses
import io
import json
import math

import numpy as np
import pytest

from ijpf_drake.core.records import clean, dump_strict, dumps_strict


def _strict_load(text: str):
    return json.loads(text, parse_constant=lambda constant: 1 / 0)


def test_not_finite_numbers_become_null_at_every_depth():
    value = {"a": float("nan"), "b": [1.0, float("inf"), {"c": -math.inf}],
             "d": np.float32("nan"), "e": (np.float64(2.5), None)}
    assert clean(value) == {"a": None, "b": [1.0, None, {"c": None}], "d": None,
                            "e": [2.5, None]}
    assert _strict_load(dumps_strict(value)) == clean(value)


def test_numpy_scalars_and_arrays_become_python():
    value = {"i": np.int64(3), "f": np.float32(0.5), "b": np.bool_(True),
             "array": np.array([[1.0, np.nan], [np.inf, 2.0]]), "ints": np.arange(3)}
    cleaned = clean(value)
    assert cleaned == {"i": 3, "f": 0.5, "b": True, "array": [[1.0, None], [None, 2.0]],
                       "ints": [0, 1, 2]}
    assert type(cleaned["i"]) is int and type(cleaned["f"]) is float
    assert type(cleaned["b"]) is bool


def test_dataclasses_become_objects_and_files_are_strict_too():
    @dataclasses.dataclass
    class Record:
        name: str
        error: float

    file = io.StringIO()
    dump_strict([Record("x", float("nan"))], file, indent=1)
    assert _strict_load(file.getvalue()) == [{"name": "x", "error": None}]


def test_what_json_cannot_write_is_refused():
    with pytest.raises(TypeError):
        dumps_strict({"set": {1, 2}})
