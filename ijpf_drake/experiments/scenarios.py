"""Every named scenario of a scenario file, one run each: the scenarios page.

Run it as ``ijpf experiment scenarios`` (``--help`` lists the options)::

    ijpf experiment scenarios --report docs/results/scenarios.md
    ijpf experiment scenarios --names write_I_cylinder_truth,grasp_change_push

or from Python::

    from ijpf_drake.experiments.scenarios import run_scenarios
    results = run_scenarios(names=["write_I_cylinder_truth"], out="out/scenarios")
    print(results.tables)

Each scenario runs as ``ijpf run FILE --scenario NAME`` runs it (its own seed,
the user's ``scenario_text`` on top), in a worker process of its own, with
its outputs in ``OUT/runs/NAME/``. ``OUT`` gets ``summary.json`` (one record
per scenario: its name and what its ``summary.json`` says, or the error it
raised) and ``tables.md``: per scenario the filter updates to converge, the
waypoints reached, the waypoint and per-step errors, the control steps, the
re-identifications and why the run stopped short (``stop_reason``).
"""

from __future__ import annotations

import dataclasses
import traceback
from pathlib import Path

from ijpf_drake.experiments import common

#: The scenario file the runs come from by default.
DEFAULT_SCENARIO_FILE = "diagrams/simulation.yaml"

#: The title of ``tables.md`` and of the results page.
TITLE = "The named scenarios"

#: The keys of a run's ``summary.json`` each record keeps.
SUMMARY_KEYS = (
    "scenario_object", "path", "random_seed", "converged", "iterations", "completed",
    "waypoints_reached", "waypoints_total", "waypoint_error_mm_mean", "waypoint_error_mm_std",
    "step_error_mm_mean", "control_steps", "re_identifications", "stop_reason", "fault",
    "sim_seconds", "wall_seconds")


@dataclasses.dataclass(frozen=True)
class ScenarioJob:
    """One scenario's run, picklable for the worker processes.

    Attributes:
        scenario_file: the file the scenario is named in.
        name: the scenario's name in it.
        scenario_text: YAML overrides on top of the scenario.
        run_dir: where the run's own outputs go.
    """

    scenario_file: str
    name: str
    scenario_text: str = "{}"
    run_dir: str | None = None


@dataclasses.dataclass
class ScenariosResults:
    """What :func:`run_scenarios` returns: ``records`` (one per scenario, in the
    order asked), ``tables`` (the Markdown of ``tables.md``), ``body`` (the tables
    without the title: a results page's body) and ``out``."""

    records: list[dict]
    tables: str
    body: str
    out: Path


def execute_scenario(job: ScenarioJob) -> dict:
    """Runs one scenario; its record (never raises for a failed run: ``error`` is set)."""
    from ijpf_drake.run import run
    from ijpf_drake.scenario import LoadScenario

    record = {"scenario": job.name, "run_dir": job.run_dir, "error": None}
    try:
        scenario = LoadScenario(filename=job.scenario_file, scenario_name=job.name,
                                scenario_text=job.scenario_text)
        summary = run(scenario=scenario, out_dir=job.run_dir, progress=False,
                      replay=False).summary
    except Exception as error:  # a failed run is a result, recorded with its reason
        record.update(error=f"{type(error).__name__}: {error}",
                      traceback=traceback.format_exc(limit=8))
        return record
    record.update({key: summary.get(key) for key in SUMMARY_KEYS})
    return record


def _row(record: dict) -> list[str]:
    if record["error"]:
        return [record["scenario"], "-", "-", "-", "-", "-", "-", "-",
                f"raised {record['error'].splitlines()[0]}"]
    updates = str(record["iterations"]) if record["converged"] else "not converged"
    reached = f"{record['waypoints_reached']}/{record['waypoints_total']}"
    error = common.format_pm(record["waypoint_error_mm_mean"], record["waypoint_error_mm_std"])
    steps = ", ".join(f"{value:.3f}" for value in record["step_error_mm_mean"])
    return [record["scenario"], f"{record['scenario_object']}, {record['path']}",
            str(record["random_seed"]), updates, reached, error, steps,
            f"{record['control_steps']} ({record['re_identifications']})",
            record["stop_reason"] or "-"]  # a fault is stop_reason "max_error"


def format_tables(records: list[dict]) -> str:
    """The body of ``tables.md``: one row per scenario."""
    whole = sum(1 for record in records if not record["error"] and record["completed"])
    header = ["scenario", "object, path", "seed", "filter updates", "waypoints",
              "waypoint error mm", "per-step error x, y, z mm",
              "control steps (re-identifications)", "stop reason"]
    return (f"{whole} of {len(records)} scenarios wrote their whole path. Waypoint error: "
            "mean ± std over the waypoints reached; per-step error: the mean of "
            "`|target - POM|` per axis over the control steps; stop reason: why a run "
            "stopped short (`stop_reason` in its `summary.json`).\n\n"
            + common.markdown_table(header, [_row(record) for record in records]))


def check_names(scenario_file=None, names=None, scenario_text: str = "{}"
                ) -> tuple[str, list[str]]:
    """The scenario file and the names to run (every scenario of the file for None),
    each scenario loaded once with ``scenario_text`` to check it.

    Raises:
        FileNotFoundError: no such scenario file.
        ValueError: no name, a name given twice, a name that is not in the file
            (:func:`~ijpf_drake.scenario.LoadScenario` lists the file's names), or
            overrides that do not make a valid scenario.
    """
    from ijpf_drake.scenario import LoadScenario, scenario_names

    scenario_file = str(scenario_file or DEFAULT_SCENARIO_FILE)
    if not Path(scenario_file).is_file():  # before scenario_names reads it
        raise FileNotFoundError(f"scenario file {scenario_file!r} does not exist")
    names = scenario_names(scenario_file) if names is None else list(names)
    if not names:
        raise ValueError(f"name at least one scenario of {scenario_file!r}: "
                         f"{scenario_names(scenario_file)!r}")
    common._refuse_repeats("names", names)
    for name in names:
        LoadScenario(filename=scenario_file, scenario_name=name, scenario_text=scenario_text)
    return scenario_file, names


def run_scenarios(*, scenario_file=None, names=None, scenario_text: str = "{}",
                  out="out/experiments/scenarios", workers: int | None = None,
                  progress: bool = True, executor=None,
                  command: str = "ijpf experiment scenarios",
                  on_checked=None) -> ScenariosResults:
    """Runs every named scenario of ``scenario_file`` (or those in ``names``), one run
    each, and writes ``out/summary.json`` and ``out/tables.md`` (module doc).
    ``on_checked`` (no arguments) is called once the inputs are checked, before the
    first run.

    Raises:
        FileNotFoundError, ValueError: see :func:`check_names` (before any run).
    """
    scenario_file, names = check_names(scenario_file, names, scenario_text)
    if on_checked is not None:
        on_checked()
    out = Path(out)
    jobs = [ScenarioJob(scenario_file=scenario_file, name=name, scenario_text=scenario_text,
                        run_dir=str(out / "runs" / name)) for name in names]
    records = common.run_jobs(execute_scenario, jobs, workers=workers, progress=progress,
                              description="scenarios", executor=executor)
    body = format_tables(records)
    tables = f"# {TITLE}\n\n`{command}`\n\n{body}\n"
    out.mkdir(parents=True, exist_ok=True)
    common.write_json(out / "summary.json", records)
    (out / "tables.md").write_text(tables)
    return ScenariosResults(records=records, tables=tables, body=body, out=out)
