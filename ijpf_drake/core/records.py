"""Strict JSON for every file and ``--json`` output the commands write.

Python's :mod:`json` writes ``NaN`` and ``Infinity`` by default, which are not
JSON (``json.load(f, parse_constant=...)``, JavaScript and ``jq`` refuse
them), and cannot write NumPy scalars or arrays. Write JSON through this
module instead::

    from ijpf_drake.core.records import dump_strict, dumps_strict

    text = dumps_strict(summary, indent=2)      # a str
    with open("summary.json", "w") as file:
        dump_strict(summary, file, indent=2)

Both call :func:`clean` first and then :mod:`json` with ``allow_nan=False``:

- a float (Python or NumPy) that is NaN or infinite becomes ``null``: a
  value that was not computed (the waypoint error of a run that never
  controlled) reads as missing, never as a number;
- a NumPy scalar becomes the Python ``bool``, ``int`` or ``float``, a NumPy
  array a (nested) list, cleaned the same way;
- tuples become lists, paths strings and dataclass instances dicts; dict
  keys that :mod:`json` takes are kept, any other (a tuple) becomes its
  ``str``.

Anything else that :mod:`json` cannot write raises ``TypeError``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import PurePath
from typing import IO, Any

import numpy as np


def clean(value: Any) -> Any:
    """``value`` with NaN/inf floats as None and NumPy types as Python ones (module doc)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (float, np.floating)):
        number = float(value)
        return number if math.isfinite(number) else None
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return clean(value.tolist())
    if isinstance(value, dict):
        return {_key(key): clean(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(item) for item in value]
    if isinstance(value, PurePath):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return clean(dataclasses.asdict(value))
    return value  # json says what it cannot write


def _key(key):
    # json takes str, int, float, bool and None keys; any other (a tuple) as its str.
    if key is None or isinstance(key, (str, bool, int, float)):
        return key
    return str(key)


def dumps_strict(obj: Any, **kwargs) -> str:
    """``json.dumps(clean(obj), allow_nan=False, **kwargs)``."""
    return json.dumps(clean(obj), allow_nan=False, **kwargs)


def dump_strict(obj: Any, file: IO[str], **kwargs) -> None:
    """``json.dump(clean(obj), file, allow_nan=False, **kwargs)``."""
    json.dump(clean(obj), file, allow_nan=False, **kwargs)
