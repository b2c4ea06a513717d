"""The path-against-reach check of ``ijpf run`` and ``ijpf experiment writing``.

Before a simulated scenario runs, its path (waypoint offsets from the POM
where control starts) is compared with its object's reach box from a reach
table (``--reach_table``, default the shipped ``models/reach.json``, written by
``ijpf sim reach --object all --write models/reach.json``), looked up by
object and by the sha256 of the hand's parameters, of the simulated station
and of the object's files (:mod:`ijpf_drake.core.reach`,
:func:`ijpf_drake.experiments.reach.scenario_verdicts`). Each path leaves one
line on stderr unless it is inside:

- outside the box: ``PROG: warning: path ... leaves the reach of ... on AXIS
  by D mm (...)``; with ``--strict`` the command ends instead with that line as
  its usage error (``ijpf: error: ...``, exit status 2) before anything runs;
- in the box but outside the ray polygon of the writing plane (the diagonal
  rays reach less far than the box's corners): ``PROG: warning: path ... lies in
  the reach box of ... but up to D mm outside its ray polygon ...``, a warning
  with or without ``--strict`` (the box is the contract);
- no applicable record (the object is not in the table, or the hand, the
  station or the object file changed since it was measured, or the table file
  is missing): ``PROG: warning: the reach of ... is unknown (why) ...``; with
  ``--strict`` the command refuses to run (exit 2): a strict run checks its
  path, and measuring the reach takes about half a minute of simulation per
  object, which ``ijpf sim reach --object NAME --write TABLE`` does once for
  every later run (``--reach_table TABLE`` then reads it).

With ``--fit_reach`` each simulated path is first fitted to its reach
(:func:`fit_scenarios`): the largest size, and the shift in its writing
plane, at which every waypoint lies
:data:`~ijpf_drake.core.reach.FIT_CLEARANCE_MM` inside the ray polygon and
the box (the path's own size and place when it already does); one line on
stderr says what was fitted (``PROG: note: path ... fitted to its reach: ...``)
and the check then judges the fitted path. A path that fits at no size, or
whose reach is unknown, runs as asked, with a warning.

A hardware scenario is not checked: its reach is the real hand's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ijpf_drake.commands import UsageError
from ijpf_drake.core import reach as core_reach

#: The shipped reach table.
DEFAULT_REACH_TABLE = Path(__file__).resolve().parents[2] / "models" / "reach.json"


def add_reach_arguments(parser: argparse.ArgumentParser) -> None:
    """``--strict`` and ``--reach_table PATH``."""
    parser.add_argument("--strict", action="store_true",
                        help="refuse to run (exit 2) a simulated path that leaves its object's "
                             "reach box, or whose reach is unknown (default: warn on stderr and "
                             "run); hardware scenarios are not checked")
    parser.add_argument("--reach_table", default=None, metavar="PATH",
                        help="the reach table the paths are checked against (default: the "
                             "shipped models/reach.json; write one with ijpf sim reach --object "
                             "NAME --write PATH)")
    parser.add_argument("--fit_reach", action="store_true",
                        help="fit each simulated path to its object's reach first: the largest "
                             "size, and the shift in its writing plane, that keeps every waypoint "
                             f"{core_reach.FIT_CLEARANCE_MM:g} mm inside it (default: run the "
                             "paths as asked)")


def _table(args: argparse.Namespace) -> tuple[dict, str]:
    """The reach table of ``args`` and the name its messages use."""
    given = getattr(args, "reach_table", None)
    path = Path(given) if given else DEFAULT_REACH_TABLE
    table_name = str(given) if given else "models/reach.json"
    try:
        return core_reach.load_table(path), table_name
    except FileNotFoundError:
        if given:
            raise UsageError(f"--reach_table {given!r} does not exist; write it with ijpf sim "
                             "reach --object NAME --write PATH") from None
        return core_reach.empty_table(), f"{table_name} (missing)"
    except ValueError as error:
        raise UsageError(str(error)) from None


def fit_scenarios(scenarios, args: argparse.Namespace, *, prog: str,
                  stream=None) -> tuple[list, list]:
    """With ``args.fit_reach``, each scenario's path fitted to its reach (module
    doc): ``(scenarios, overrides)``, the scenarios with their fitted paths and,
    one entry per scenario, the overrides that wrote each (None where the path
    runs as asked); without it, the scenarios as given and all None."""
    import json

    from ijpf_drake.experiments.reach import fit_overrides, scenario_path_fit
    from ijpf_drake.scenario import ApplyScenarioOverrides

    scenarios = list(scenarios)
    if not getattr(args, "fit_reach", False):
        return scenarios, [None] * len(scenarios)
    stream = sys.stderr if stream is None else stream
    table, table_name = _table(args)
    fitted, overrides = [], []
    for scenario in scenarios:
        fit, message = scenario_path_fit(scenario, table, table_name=table_name)
        if message is not None:
            kind = "note" if fit is not None else "warning"
            print(f"{prog}: {kind}: {message}", file=stream)
        override = fit_overrides(fit) if fit is not None and fit.changed else None
        fitted.append(scenario if override is None
                      else ApplyScenarioOverrides(scenario, json.dumps(override)))
        overrides.append(override)
    return fitted, overrides


def check_scenarios(scenarios, args: argparse.Namespace, *, prog: str, stream=None) -> list:
    """Checks each simulated scenario of ``scenarios`` against the reach table of
    ``args`` (module doc); returns the verdicts.

    Raises:
        UsageError: with ``args.strict``, the first path that leaves its reach or
            whose reach is unknown; a table that is not a reach table.
    """
    from ijpf_drake.experiments.reach import scenario_verdicts
    from ijpf_drake.scenario import station_name

    stream = sys.stderr if stream is None else stream
    simulated = [scenario for scenario in scenarios if station_name(scenario) == "simulation"]
    if not simulated:
        return []
    table, table_name = _table(args)
    verdicts = []
    for scenario in simulated:
        verdicts += scenario_verdicts(scenario, table, table_name=table_name)
    for verdict in verdicts:
        if verdict.status == "inside":
            continue
        if args.strict and verdict.status != "corner":
            advice = (" (--strict: measure it with ijpf sim reach --object NAME --write "
                      "TABLE and pass --reach_table TABLE, or run without --strict)"
                      if verdict.status == "unknown" else
                      " (--strict: a smaller path or another object, or run without --strict)")
            raise UsageError(verdict.message + advice)
        print(f"{prog}: warning: {verdict.message}", file=stream)
    return verdicts
