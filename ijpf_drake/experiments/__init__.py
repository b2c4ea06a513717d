"""Scripted experiments: the paper's evaluation in simulation, and benchmarks.

The Python API mirrors ``ijpf experiment ...``::

    from ijpf_drake.experiments import (run_convergence, run_frequency, run_scenarios,
                                        run_writing)

    writing = run_writing(seeds=3, out="out/writing")          # Table II, Fig. 4/5
    convergence = run_convergence(seeds=1, out="out/convergence")
    frequency = run_frequency(out="out/frequency")             # Table III
    scenarios = run_scenarios(out="out/scenarios")             # every named scenario once
    print(writing.tables, convergence.tables, frequency.tables)

Each function writes ``summary.json``, raw CSV/JSON (strict: ``null``, never
``NaN``), ``tables.md`` and figures into ``out`` and returns the records;
:func:`ijpf_drake.experiments.report.write_page` (``--report PATH`` of every
``ijpf experiment ...`` and ``ijpf bench ...`` command) turns them into a
results page. See :mod:`ijpf_drake.experiments.writing`,
:mod:`ijpf_drake.experiments.convergence`, :mod:`ijpf_drake.experiments.frequency`
and :mod:`ijpf_drake.experiments.scenarios`. The modules are imported on first
use, so importing this package costs nothing (no Drake).
"""

import importlib

_API = {
    "run_writing": "ijpf_drake.experiments.writing",
    "run_convergence": "ijpf_drake.experiments.convergence",
    "run_frequency": "ijpf_drake.experiments.frequency",
    "run_scenarios": "ijpf_drake.experiments.scenarios",
}

__all__ = sorted(_API)


def __getattr__(name: str):
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
