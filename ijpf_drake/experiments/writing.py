"""The writing experiments of the paper (Section IV-B to IV-D) in simulation.

``ijpf experiment writing`` (``--help`` lists the options)::

    ijpf experiment writing --seeds 3 --out out/writing          # the paper's 8 pairs
    ijpf experiment writing --objects white_cuboid --paths letter_I --seeds 1 --out out/I
    ijpf experiment writing --paths text:ICRA --objects white_cuboid --out out/icra_word

or from Python::

    from ijpf_drake.experiments import run_writing
    results = run_writing(seeds=3, out="out/writing")
    print(results.tables)                      # the Markdown of tables.md
    results.records[0]["waypoint_error_mm_mean"]

For every ``(object, path)`` pair (:func:`ijpf_drake.experiments.common.resolve_pairs`;
by default the paper's: I yellow_cylinder, C blue_oval, R red_hexagon,
A white_cuboid, both hearts blue_prism, star yellow_pear with its off-centre
POM, brushing pattern brush) and every seed, one run of
:func:`ijpf_drake.run.run`: acquire the grasp, self-identify the inverse
Jacobian, write the path. Runs are independent and spread over the local
cores (``workers``), or over a Dask cluster (``--cluster local:N``,
``--scheduler ADDRESS``: :mod:`ijpf_drake.cluster`); the results do not
depend on the number of workers nor on where they run. An interrupted
experiment resumes: each finished run is kept in ``out/.resume/`` until the
outputs are written, and the same command runs only the runs not there.

What ``out`` receives:

- ``summary.json``: a list of records, one per run: ``object``, ``path``,
  ``label``, ``seed``, ``converged``, ``iterations``, ``completed``,
  ``waypoints_reached``, ``waypoints_total``, ``waypoint_error_mm_mean`` /
  ``_std``, ``step_error_mm_mean`` / ``_std`` (x, y, z), ``control_steps``,
  ``saturated_steps``, ``sim_seconds``, ``wall_seconds``, ``fault`` (None, or
  why the controller stopped early and held the motors, e.g. the object left
  the grasp: ``ControllerConfig.max_error``), ``approach_steps`` (the control
  steps to the path's first waypoint, which Table II leaves out),
  ``path_size_mm``, ``path_offset_mm``, ``path_extent_mm`` and
  ``path_fitted`` (the path as it ran; fitted: by ``--fit_reach``,
  ``path_overrides``), ``run_dir`` and ``error`` (None, or why the run
  failed: a failed run is recorded, not dropped);
- ``aggregate.json``: the statistics of the tables below;
- ``runs.csv`` (the records), ``steps.csv`` (every control step's absolute
  error per axis, mm), ``waypoints.csv`` (every reached waypoint's L2
  error, mm);
- ``tables.md``: Table II (per-step absolute error per axis, mean ± std over
  every control step along the path of every seed of a pair, next to the
  paper's; the approach to the first waypoint counted apart), the paths as
  they ran, the
  waypoint L2 error over all waypoints of the "ICRA" letters (paper 0.453 ±
  0.242 mm) and of every pair, and the iterations to converge (mean ± std,
  range and 95th percentile; paper 5.43 ± 2.77);
- ``figures/<run>.png``: goal path (red) and POM path (green), one per run;
  ``figures/writing.png``: every pair, all seeds overlaid; ``figures/fig4_icra.png``
  and ``figures/fig5_shapes.png``: the layout of the paper's Fig. 4 (I, C, R, A)
  and Fig. 5 (hearts, star, brush), where those pairs were run;
- ``runs/<run>/``: each run's own outputs (:func:`ijpf_drake.run.write_outputs`:
  ``summary.json``, ``steps.csv``, ``waypoints.csv``, ``filter.csv``,
  ``log.npz``, ``estimate.json``, ``path.png``, and with ``--replay``
  ``replay.html``, the run in Meshcat: :mod:`ijpf_drake.replay`).

The per-step error is the one of :mod:`ijpf_drake.run`: ``|target - POM|``
per axis, with the POM measured at the next control step (once the commanded
move has settled), over the steps aimed at the path's waypoints from its first
on: the steps of the approach from where control starts to the first waypoint
(up to half the path's extent away, more for a path placed off-centre) are
counted apart (``approach_steps``), since the paper's Table II is of the
path. The waypoint error is the L2 residual when a waypoint is
declared reached. Statistics are pooled over the steps (waypoints) of all
seeds; the iterations statistics count converged runs.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ijpf_drake.core.reach import FIT_CLEARANCE_MM
from ijpf_drake.experiments import common

#: How many points of a POM path a run hands back for the figures (at most).
_MAX_PATH_POINTS = 4000


@dataclasses.dataclass(frozen=True)
class RunJob:
    """One run: what :func:`execute_run` needs, picklable for the worker processes.

    Attributes:
        object_name, path_name, seed: what the run writes with, and its seed.
        scenario_file: the scenario file (None: the repository's simulation one).
        scenario_text: the user's YAML overrides.
        overrides: the experiment's own overrides (a dict in the YAML schema),
            under the user's ``scenario_text``.
        late_overrides: overrides on top of the user's (what must hold).
        run_dir: where the run's own outputs go (None: nowhere).
        tag: free text the experiment uses to tell runs apart (e.g. the estimator).
        replay: also write ``run_dir/replay.html`` (:mod:`ijpf_drake.replay`).
        oracle: start from the grasp's own inverse Jacobian
            (:func:`oracle_overrides`) instead of the scenario's prior.
        path_fitted: the late overrides write the path fitted to its grasp's
            reach (``--fit_reach``); the record says so.
    """

    object_name: str
    path_name: str
    seed: int
    scenario_file: str | None = None
    scenario_text: str = "{}"
    overrides: dict | None = None
    late_overrides: dict | None = None
    run_dir: str | None = None
    tag: str = ""
    replay: bool = False
    oracle: bool = False
    path_fitted: bool = False


def oracle_overrides(scenario, run_dir: str | None) -> dict:
    """The late overrides of an oracle run of ``scenario``: the prior is its settled
    grasp's own inverse Jacobian, nearly certain
    (:func:`ijpf_drake.experiments.convergence.oracle_prior`, saved as
    ``run_dir/oracle_prior.npz``, or in a temporary folder without ``run_dir``),
    refined along the path by RLS (``controller.refine: rls``: the Jacobian changes
    along a path, and with ``refine: none`` the small heart's seed 0 missed one of
    its 64 waypoints with no motor at a limit), no re-identification. Such a run
    tells what the grasp can reach from what identification gets wrong."""
    import tempfile

    from ijpf_drake.experiments.convergence import oracle_prior

    prior, _ = oracle_prior(scenario)
    folder = Path(run_dir) if run_dir is not None else Path(tempfile.mkdtemp(prefix="ijpf_oracle_"))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "oracle_prior.npz"
    prior.save(path)
    return {"prior_file": str(path),
            "controller": {"refine": "rls", "reidentify": {"after": 0}}}


def _actual_path(handles, context) -> np.ndarray:
    """The POM positions (m) logged while the controller was in control, (n, 3)."""
    from ijpf_drake.systems.particle_filter import Phase

    pose_log = handles.loggers["pom.pose"].FindLog(context)
    phase_log = handles.loggers["controller.phase"].FindLog(context)
    count = min(pose_log.num_samples(), phase_log.num_samples())
    controlling = phase_log.data()[0, :count] >= Phase.CONTROL
    actual = pose_log.data()[:3, :count][:, controlling].T
    if len(actual) > _MAX_PATH_POINTS:
        actual = actual[np.linspace(0, len(actual) - 1, _MAX_PATH_POINTS).astype(int)]
    return actual


def execute_run(job: RunJob) -> dict:
    """Runs one job; returns its record and raw data (never raises for a failed run).

    Returns a dict with ``record`` (the JSON record of the module docstring),
    ``step_errors_mm`` (n, 3), ``waypoint_errors_mm`` (k,), ``goal_mm`` (the
    absolute waypoints, (w, 3)), ``actual_mm`` (the POM path during control),
    ``plane``, ``exploration`` (the ``(u, chi_delta)`` of every
    self-identification update, arrays (i, m) and (i, d)) and ``estimate``
    (the identified inverse Jacobian, (m, d), or None). A run that raised has
    ``record["error"]`` set and empty arrays.
    """
    import traceback

    from ijpf_drake.core import metrics
    from ijpf_drake.report import control_step_errors
    from ijpf_drake.run import run
    from ijpf_drake.scenario import ApplyScenarioOverrides

    record = {"object": job.object_name, "path": job.path_name,
              "label": common.pair_label(job.object_name, job.path_name), "seed": job.seed,
              "tag": job.tag, "run_dir": job.run_dir, "error": None}
    empty = {"step_errors_mm": np.zeros((0, 3)), "waypoint_errors_mm": np.zeros(0),
             "goal_mm": np.zeros((0, 3)), "actual_mm": np.zeros((0, 3)), "plane": "xy",
             "exploration": (np.zeros((0, 0)), np.zeros((0, 0))), "estimate": None}
    try:
        scenario = common.build_scenario(
            object_name=job.object_name, path_name=job.path_name, seed=job.seed,
            scenario_file=job.scenario_file, scenario_text=job.scenario_text,
            overrides=job.overrides, late_overrides=job.late_overrides)
        if job.oracle:  # on top of everything, as the late overrides are
            scenario = ApplyScenarioOverrides(
                scenario, json.dumps(oracle_overrides(scenario, job.run_dir)))
        result = run(scenario=scenario, out_dir=job.run_dir, progress=False,
                     replay=job.replay)
    except Exception as error:  # a failed run is a result, recorded with its reason
        record.update(converged=False, completed=False, iterations=None,
                      waypoints_reached=0, waypoints_total=None,
                      waypoint_error_mm_mean=float("nan"), waypoint_error_mm_std=float("nan"),
                      step_error_mm_mean=[float("nan")] * 3,
                      step_error_mm_std=[float("nan")] * 3, fault=None,
                      error=f"{type(error).__name__}: {error}",
                      traceback=traceback.format_exc(limit=8))
        return {"record": record, **empty}
    handles, context = result.handles, result.simulator.get_context()
    summary = result.summary
    for key in ("converged", "iterations", "completed", "waypoints_reached", "waypoints_total",
                "waypoints_relaxed",
                "waypoint_error_mm_mean", "waypoint_error_mm_std", "step_error_mm_mean",
                "step_error_mm_std", "control_steps", "saturated_steps", "clipped_goals",
                "tension_holds", "following_error_min_rad", "identification_seconds",
                "re_identifications",
                "sim_seconds", "wall_seconds", "fault", "stop_reason"):
        record[key] = summary.get(key)
    record["random_seed"] = scenario.random_seed
    record["estimator"] = scenario.estimator.name
    control = handles.controller.get_state(handles.controller.GetMyContextFromRoot(context))
    identification = handles.self_identification.get_state(
        handles.self_identification.GetMyContextFromRoot(context))
    # Table II is of the path: the approach to its first waypoint is counted apart.
    step_errors = control_step_errors(control.steps, from_waypoint=1)
    record["approach_steps"] = int(sum(step.kind == "control" and step.waypoint_index == 0
                                       for step in control.steps[:-1]))
    waypoints_mm = 1e3 * np.asarray(handles.waypoints).reshape(-1, 3)
    record["path_size_mm"] = 1e3 * float(scenario.path.size)
    record["path_offset_mm"] = [1e3 * float(v) for v in scenario.path.offset]
    record["path_extent_mm"] = (waypoints_mm.max(axis=0) - waypoints_mm.min(axis=0)).tolist()
    record["path_fitted"] = job.path_fitted
    residuals = np.array([w.error for w in control.waypoints]).reshape(-1, 3)
    waypoint_errors = metrics.waypoint_errors(residuals) if len(residuals) else np.zeros(0)
    goal = (control.anchor[:3] + handles.waypoints if control.anchor is not None
            else np.zeros((0, 3)))
    history = identification.history
    exploration = (np.array([entry["move"] for entry in history]).reshape(len(history), -1),
                   np.array([entry["chi_delta"] for entry in history]).reshape(len(history), -1))
    return {"record": record, "step_errors_mm": 1e3 * step_errors,
            "waypoint_errors_mm": 1e3 * waypoint_errors, "goal_mm": 1e3 * goal,
            "actual_mm": 1e3 * _actual_path(handles, context), "plane": scenario.path.plane,
            "exploration": exploration, "estimate": np.asarray(identification.estimate)}


@dataclasses.dataclass
class WritingResults:
    """What :func:`run_writing` returns.

    Attributes:
        records: one record per run (``summary.json``), in pair-then-seed order.
        aggregate: the statistics of the tables (``aggregate.json``).
        tables: the Markdown of ``tables.md``.
        out: the output folder (None if nothing was written).
        runs: the raw data of every run (:func:`execute_run`), same order.
        figures: the PNGs written (:func:`write_figures`; empty without figures).
        body: the tables without the title and the command (a results page's body).
    """

    records: list[dict]
    aggregate: dict
    tables: str
    out: Path | None
    runs: list[dict]
    figures: list[Path] = dataclasses.field(default_factory=list)
    body: str = ""


def _pair_statistics(runs: list[dict]) -> dict:
    records = [run["record"] for run in runs]
    step = np.concatenate([run["step_errors_mm"] for run in runs]).reshape(-1, 3)
    waypoints = np.concatenate([run["waypoint_errors_mm"] for run in runs])
    iterations = [r["iterations"] for r in records if r.get("converged")]
    return {
        "object": records[0]["object"], "path": records[0]["path"], "label": records[0]["label"],
        "runs": len(records),
        "completed": sum(bool(r.get("completed")) for r in records),
        "converged": sum(bool(r.get("converged")) for r in records),
        "failed": sum(r.get("error") is not None for r in records),
        "control_steps": int(len(step)),
        "step_error_mm_mean": step.mean(axis=0).tolist() if len(step) else [float("nan")] * 3,
        "step_error_mm_std": step.std(axis=0).tolist() if len(step) else [float("nan")] * 3,
        "waypoints": int(len(waypoints)),
        "waypoints_total": int(sum(r.get("waypoints_total") or 0 for r in records)),
        "waypoint_error_mm_mean": common.mean_std_or_nan(waypoints)[0],
        "waypoint_error_mm_std": common.mean_std_or_nan(waypoints)[1],
        "iterations_mean": common.mean_std_or_nan(iterations)[0],
        "iterations_std": common.mean_std_or_nan(iterations)[1],
        "approach_steps": int(sum(r.get("approach_steps") or 0 for r in records)),
        # The path as it ran (the same for every seed of the pair; None for runs that raised).
        "path_as_run": next(({"extent_mm": r["path_extent_mm"],
                              "offset_mm": r["path_offset_mm"], "fitted": r["path_fitted"]}
                             for r in records if "path_extent_mm" in r), None),
    }


def aggregate(runs: list[dict]) -> dict:
    """The statistics of the tables from the runs of :func:`execute_run`."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for run in runs:
        groups.setdefault((run["record"]["object"], run["record"]["path"]), []).append(run)
    pairs = [_pair_statistics(group) for group in groups.values()]
    icra = [run for run in runs if run["record"]["path"] in common.ICRA_PATHS]
    icra_waypoints = (np.concatenate([run["waypoint_errors_mm"] for run in icra])
                      if icra else np.zeros(0))
    all_waypoints = np.concatenate([run["waypoint_errors_mm"] for run in runs])
    records = [run["record"] for run in runs]
    iterations = [r["iterations"] for r in records if r.get("converged")]
    return {
        "pairs": pairs,
        "icra": {
            "paths": sorted({run["record"]["path"] for run in icra}),
            "runs": len(icra),
            "waypoints": int(len(icra_waypoints)),
            "waypoints_total": int(sum(run["record"].get("waypoints_total") or 0
                                       for run in icra)),
            "waypoint_error_mm_mean": common.mean_std_or_nan(icra_waypoints)[0],
            "waypoint_error_mm_std": common.mean_std_or_nan(icra_waypoints)[1],
            "paper": list(common.PAPER_ICRA_WAYPOINT_MM),
        },
        "all_waypoints": {
            "waypoints": int(len(all_waypoints)),
            "waypoints_total": int(sum(r.get("waypoints_total") or 0 for r in records)),
            "waypoint_error_mm_mean": common.mean_std_or_nan(all_waypoints)[0],
            "waypoint_error_mm_std": common.mean_std_or_nan(all_waypoints)[1],
        },
        "iterations": {
            "runs": len(records),
            "converged": len(iterations),
            "mean": common.mean_std_or_nan(iterations)[0],
            "std": common.mean_std_or_nan(iterations)[1],
            "min": int(min(iterations)) if iterations else None,
            "max": int(max(iterations)) if iterations else None,
            "p95": float(np.percentile(iterations, 95)) if iterations else None,
            "paper": list(common.PAPER_ITERATIONS),
            "paper_vlr": list(common.PAPER_VLR_ITERATIONS),
        },
        "completed": sum(bool(r.get("completed")) for r in records),
        "runs": len(records),
        "waypoints_relaxed": sum(int(r.get("waypoints_relaxed") or 0) for r in records),
    }


#: The title of ``tables.md`` and of the results page.
TITLE = "Writing experiments (simulated Model O)"


def format_tables(stats: dict, *, command: str | None, seeds: Sequence[int],
                  failures: Sequence[dict] = ()) -> str:
    """The Markdown of ``tables.md`` (``failures``: the records of runs that raised);
    ``command=None``: without the title and the command line (a results page has both)."""
    lines = [] if command is None else [f"# {TITLE}", "", f"Command: `{command}`", ""]
    lines += [
        f"Seeds: {', '.join(str(s) for s in seeds)}; {stats['completed']} of {stats['runs']} "
        "runs wrote their whole path (every waypoint within the controller's tolerance, "
        "0.3 mm by default; the paper's was 1 mm)"
        + (f"; {stats['waypoints_relaxed']} waypoints were reached only within the relaxed "
           "tolerance after a stall (`controller.relaxed_tolerance`)."
           if stats.get("waypoints_relaxed") else "."),
        "",
        "## Table II: per-step absolute position error (mm, mean ± std)",
        "",
        "Ours: every control step along the path of every seed of the pair, `|target - "
        "POM|` per axis with the POM measured at the next step; the steps of the approach "
        "from where control starts to the path's first waypoint are counted apart "
        "(approach). Paper: Table II (one run on the real hand).",
        "",
    ]
    rows = []
    for pair in stats["pairs"]:
        paper = common.paper_pair(pair["object"], pair["path"])
        cells = [pair["label"], pair["object"], f"{pair['completed']}/{pair['runs']}",
                 pair["control_steps"], pair["approach_steps"]]
        for axis in range(3):
            cells.append(common.format_pm(pair["step_error_mm_mean"][axis],
                                          pair["step_error_mm_std"][axis]))
            cells.append(common.format_pm(*paper.table2_mm[axis]) if paper else "—")
        rows.append(cells)
    lines.append(common.markdown_table(
        ["Experiment", "object", "completed", "steps", "approach", "X ours", "X paper", "Y ours",
         "Y paper", "Z ours", "Z paper"], rows))
    lines += ["", "## The paths as they ran", "",
              "Each path's extent and its offset (`path.offset`, of its centre, or of its "
              "start with `anchor: start`) from where control starts (mm, camera frame); "
              "*fitted to reach*: sized and placed by `--fit_reach` so "
              "that every waypoint lies at least "
              f"{FIT_CLEARANCE_MM:g} mm inside its grasp's measured reach "
              "(`models/reach.json`), instead of the size and place the scenario asks for.",
              ""]
    rows = []
    for pair in stats["pairs"]:
        path = pair.get("path_as_run")
        if path is None:
            rows.append([pair["label"], pair["object"], "—", "—", "—"])
            continue
        rows.append([pair["label"], pair["object"],
                     " x ".join(f"{v:.1f}" for v in path["extent_mm"]),
                     "(" + ", ".join(f"{v:+.2f}" for v in path["offset_mm"]) + ")",
                     "fitted to reach" if path["fitted"] else "as asked"])
    lines.append(common.markdown_table(["Experiment", "object", "extent (mm)", "offset (mm)",
                                        "size and place"], rows))
    icra = stats["icra"]
    lines += ["", "## Waypoint L2 error (mm, mean ± std; Section IV-D)", "",
              "Over the waypoints reached (a waypoint counts as reached within the "
              "controller's tolerance, so read the error with the reached / total column).",
              ""]
    rows = []
    if icra["runs"]:
        rows.append([f"\"ICRA\" letters ({', '.join(icra['paths'])})", icra["runs"],
                     f"{icra['waypoints']}/{icra['waypoints_total']}",
                     common.format_pm(icra["waypoint_error_mm_mean"],
                                      icra["waypoint_error_mm_std"]),
                     common.format_pm(*common.PAPER_ICRA_WAYPOINT_MM)])
    for pair in stats["pairs"]:
        rows.append([pair["label"], pair["runs"], f"{pair['waypoints']}/{pair['waypoints_total']}",
                     common.format_pm(pair["waypoint_error_mm_mean"],
                                      pair["waypoint_error_mm_std"]), "—"])
    every = stats["all_waypoints"]
    rows.append(["all runs", stats["runs"], f"{every['waypoints']}/{every['waypoints_total']}",
                 common.format_pm(every["waypoint_error_mm_mean"],
                                  every["waypoint_error_mm_std"]), "—"])
    lines.append(common.markdown_table(
        ["waypoints of", "runs", "reached / total", "ours", "paper"], rows))
    iterations = stats["iterations"]
    lines += ["", "## Iterations to converge (Section IV-A)", ""]
    rows = [["inverse-Jacobian particle filter (ours, simulated)",
             f"{iterations['converged']}/{iterations['runs']}",
             common.format_pm(iterations["mean"], iterations["std"], 2),
             "—" if iterations["min"] is None else (f"{iterations['min']}–{iterations['max']}, "
                                                   f"95th percentile {iterations['p95']:.1f}")],
            ["inverse-Jacobian particle filter (paper)", "—",
             common.format_pm(*common.PAPER_ITERATIONS, 2), "—"],
            ["VLR particle filter [18] (paper)", "—",
             common.format_pm(*common.PAPER_VLR_ITERATIONS, 1), "—"]]
    for pair in stats["pairs"]:
        rows.append([f"  {pair['label']}", f"{pair['converged']}/{pair['runs']}",
                     common.format_pm(pair["iterations_mean"], pair["iterations_std"], 2), ""])
    lines.append(common.markdown_table(["filter", "converged", "iterations", "range"], rows))
    if failures:
        lines += ["", "## Runs that failed", ""]
        lines.append(common.markdown_table(
            ["object", "path", "seed", "error"],
            [[r["object"], r["path"], r["seed"], r["error"]] for r in failures]))
    return "\n".join(lines) + "\n"


def _figure_grid(plt, panels: list[tuple[str, list[dict]]], filename: Path, *,
                 columns: int) -> None:
    rows = max(1, (len(panels) + columns - 1) // columns)
    columns = min(columns, len(panels))
    figure, axes = plt.subplots(rows, columns, figsize=(3.4 * columns, 3.4 * rows),
                                squeeze=False)
    for axis in axes.flat[len(panels):]:
        axis.set_visible(False)
    for axis, (title, runs) in zip(axes.flat, panels):
        goal = next((run["goal_mm"] for run in runs if len(run["goal_mm"])), np.zeros((0, 3)))
        common.draw_path(axis, goal, [run["actual_mm"] - (run["goal_mm"][0] - goal[0])
                                      if len(run["goal_mm"]) and len(goal) else run["actual_mm"]
                                      for run in runs], plane=runs[0]["plane"], title=title)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        figure.legend(handles, labels, loc="lower right", fontsize=8)
    figure.tight_layout()
    figure.savefig(filename, dpi=130)
    plt.close(figure)


def write_figures(runs: list[dict], figures: Path, *, combined: bool = True) -> list[Path]:
    """One PNG per run plus (``combined``) the combined figures (module docstring).

    Returns the paths written.
    """
    plt = common.pyplot()
    figures.mkdir(parents=True, exist_ok=True)
    written = []
    for run in runs:
        record = run["record"]
        name = common.run_name(record["object"], record["path"], record["seed"], record["tag"])
        figure, axis = plt.subplots(figsize=(4.5, 4.5))
        state = ("failed: " + record["error"][:60]) if record["error"] else (
            "completed" if record["completed"] else
            f"{record['waypoints_reached']}/{record['waypoints_total']} waypoints")
        common.draw_path(axis, run["goal_mm"], [run["actual_mm"]], plane=run["plane"],
                         title=f"{record['label']}, seed {record['seed']}: {state}")
        if axis.get_legend_handles_labels()[0]:
            axis.legend(loc="best", fontsize=8)
        figure.tight_layout()
        figure.savefig(figures / f"{name}.png", dpi=120)
        plt.close(figure)
        written.append(figures / f"{name}.png")
    if not combined:
        return written
    groups: dict[tuple[str, str], list[dict]] = {}
    for run in runs:
        groups.setdefault((run["record"]["object"], run["record"]["path"]), []).append(run)
    panels = [(f"{group[0]['record']['label']} ({key[0]})", group)
              for key, group in groups.items()]
    if panels:
        _figure_grid(plt, panels, figures / "writing.png", columns=4)
        written.append(figures / "writing.png")
    for filename, labels in (("fig4_icra.png", ("I", "C", "R", "A")),
                             ("fig5_shapes.png", ("Small Heart", "Big Heart", "Star", "Brush"))):
        chosen = [(f"{label}: {pair.object_name}", groups[(pair.object_name, pair.path_name)])
                  for label in labels for pair in common.PAPER_PAIRS
                  if pair.label == label and (pair.object_name, pair.path_name) in groups]
        if chosen:
            _figure_grid(plt, chosen, figures / filename, columns=4)
            written.append(figures / filename)
    return written


def _record_row(record: dict) -> list:
    step_mean = record.get("step_error_mm_mean") or [float("nan")] * 3
    step_std = record.get("step_error_mm_std") or [float("nan")] * 3
    return [record["object"], record["path"], record["label"], record["seed"],
            record.get("converged"), record.get("iterations"), record.get("completed"),
            record.get("waypoints_reached"), record.get("waypoints_total"),
            record.get("waypoint_error_mm_mean"), record.get("waypoint_error_mm_std"),
            *step_mean, *step_std, record.get("control_steps"), record.get("sim_seconds"),
            record.get("wall_seconds"), record.get("error") or ""]


RUNS_CSV_HEADER = ["object", "path", "label", "seed", "converged", "iterations", "completed",
                   "waypoints_reached", "waypoints_total", "waypoint_error_mm_mean",
                   "waypoint_error_mm_std", "step_error_mm_mean_x", "step_error_mm_mean_y",
                   "step_error_mm_mean_z", "step_error_mm_std_x", "step_error_mm_std_y",
                   "step_error_mm_std_z", "control_steps", "sim_seconds", "wall_seconds", "error"]


def write_raw(runs: list[dict], out: Path) -> None:
    """``summary.json``, ``runs.csv``, ``steps.csv`` and ``waypoints.csv`` of the runs."""
    records = [run["record"] for run in runs]
    common.write_json(out / "summary.json", records)
    common.write_csv(out / "runs.csv", RUNS_CSV_HEADER, (_record_row(r) for r in records))
    common.write_csv(
        out / "steps.csv", ["object", "path", "seed", "step", "error_x_mm", "error_y_mm",
                            "error_z_mm"],
        ([run["record"]["object"], run["record"]["path"], run["record"]["seed"], k, *error]
         for run in runs for k, error in enumerate(run["step_errors_mm"].tolist())))
    common.write_csv(
        out / "waypoints.csv", ["object", "path", "seed", "waypoint", "error_mm"],
        ([run["record"]["object"], run["record"]["path"], run["record"]["seed"], k, error]
         for run in runs for k, error in enumerate(run["waypoint_errors_mm"].tolist())))


def run_writing(*, objects=None, paths=None, seeds=3, out=None, workers: int | None = None,
                cross: bool = False, scenario_file=None, scenario_text: str = "{}",
                progress: bool = True, figures: bool = True,
                command: str = "(Python API)", executor=None,
                replay_html: bool = False, oracle: bool = False,
                path_overrides: Mapping | None = None, on_checked=None) -> WritingResults:
    """Runs the writing experiments (module docstring) and writes ``out``.

    Args:
        objects, paths: names or comma-separated strings; see
            :func:`ijpf_drake.experiments.common.resolve_pairs` (default: the
            paper's pairs); ``cross=True`` runs every combination.
        seeds: a count K (seeds 0..K-1) or a list of seeds.
        out: output folder (None: write nothing, return the results).
        workers: worker processes (None: one per core, at most one per run).
        scenario_file: the scenario file the runs start from (default
            ``diagrams/simulation.yaml``).
        scenario_text: YAML overrides for every run, e.g.
            ``"{filter: {n_particles: 2000}, duration: 30}"``.
        progress: show a progress bar.
        figures: write the PNGs.
        command: the command line shown in ``tables.md``.
        executor: run on this executor (e.g. a Dask cluster's,
            :func:`ijpf_drake.cluster.open_executor`) instead of local processes.
        replay_html: each run also writes its ``replay.html``.
        oracle: every run starts from its grasp's own inverse Jacobian, refined
            by RLS along the path (:func:`oracle_overrides`): what the grasps can
            write, whatever the identification; task space ``position`` only.
        path_overrides: ``{(object, path): overrides}`` applied last to that
            pair's runs, the path fitted to its grasp's reach
            (:func:`ijpf_drake.experiments.reach.fit_overrides`, what
            ``--fit_reach`` passes); the records and the page say which.
        on_checked: called once every input has been checked, before the first
            simulation (the command layer marks there that a later error is a
            fault of the run, not bad input).

    Raises:
        ValueError: unknown objects or paths, bad seeds or workers, or
            overrides that do not match the scenario schema (checked before
            any run starts).
    """
    pairs = common.resolve_pairs(objects, paths, cross=cross)
    seed_list = common.resolve_seeds(seeds)
    out = None if out is None else Path(out)
    path_overrides = dict(path_overrides or {})
    unknown = sorted(set(path_overrides) - set(pairs))
    if unknown:
        raise ValueError(f"path_overrides for pairs that do not run: {unknown}; "
                         f"the pairs are {pairs}")
    for name, path in pairs:  # fail on a bad scenario before spending time on runs
        scenario = common.build_scenario(object_name=name, path_name=path, seed=seed_list[0],
                                         scenario_file=scenario_file,
                                         scenario_text=scenario_text,
                                         late_overrides=path_overrides.get((name, path)))
        if oracle and scenario.task_space != "position":
            raise ValueError(f"oracle runs are for task space 'position'; the {name} "
                             f"{path} scenario has {scenario.task_space!r}")
    if on_checked is not None:
        on_checked()
    jobs = [RunJob(object_name=name, path_name=path, seed=seed,
                   scenario_file=None if scenario_file is None else str(scenario_file),
                   scenario_text=scenario_text,
                   run_dir=None if out is None else str(
                       out / "runs" / common.run_name(name, path, seed)),
                   replay=replay_html and out is not None, oracle=oracle,
                   tag="oracle" if oracle else "",
                   late_overrides=path_overrides.get((name, path)),
                   path_fitted=(name, path) in path_overrides)
            for name, path in pairs for seed in seed_list]
    resume = None if out is None else out / ".resume"
    runs = common.run_jobs(execute_run, jobs, workers=workers, progress=progress,
                           description="writing", executor=executor, resume_dir=resume)
    stats = aggregate(runs)
    failures = [run["record"] for run in runs if run["record"]["error"]]
    tables = format_tables(stats, command=command, seeds=seed_list, failures=failures)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_raw(runs, out)
        common.write_json(out / "aggregate.json", stats)
        (out / "tables.md").write_text(tables)
        written = write_figures(runs, out / "figures") if figures else []
        common.remove_resume_dir(resume)
    else:
        written = []
    return WritingResults(records=[run["record"] for run in runs], aggregate=stats,
                          tables=tables, out=out, runs=runs, figures=written,
                          body=format_tables(stats, command=None, seeds=seed_list,
                                             failures=failures))
