"""The report of a run of a scenario: summary, logs, tables and the path's plot.

:func:`ijpf_drake.run.run` calls :func:`summarise` on the final context and
:func:`write_outputs` into its ``out_dir``. JSON is strict
(:mod:`ijpf_drake.core.records`): a number that was not computed (the
waypoint error of a run that never controlled) is ``null``, never ``NaN``.

What the output folder receives:

- ``summary.json``: ``converged``, ``iterations``, the last update's
  ``posterior_relative_spread``, ``posterior_predictive`` and
  ``posterior_step_motor_std_rad`` (the posterior std of the motor error of a
  1 mm step; :mod:`ijpf_drake.core.convergence`; null for an estimator that
  does not compute them), ``min_effective_sample_size``, ``waypoints_reached``,
  ``waypoints_total``, ``waypoint_error_mm_mean`` / ``_std``,
  ``step_error_mm_mean`` / ``_std`` (x, y, z), ``sim_seconds``,
  ``wall_seconds``, and more (see :func:`summarise`);
- ``log.npz``: every signal of :data:`ijpf_drake.diagram.LOGGED_SIGNALS`
  against time, and ``control_inverse_jacobian`` (k, m, d), the estimate each
  control step was made with (at ``control_inverse_jacobian_time``);
  ``steps.csv`` (one row per control step: its ``kind``, ``control`` or
  ``explore`` for a re-identification's move, the posterior-predictive
  statistic of the previous step's POM move with ``refine: particle_filter``,
  and the estimate ``rho_k_c``), ``waypoints.csv``
  (one row per reached waypoint), ``filter.csv`` (one row per filter update),
  ``estimate.json`` (the identified inverse Jacobian);
- ``path.png``: goal path (red) against the POM's path (green), in mm;
- ``replay.html`` (``replay=True``, ``ijpf run``'s default): the run in
  Meshcat, one self-contained page (:mod:`ijpf_drake.replay`).

The per-step error of a control step is ``|target - POM|`` per axis, with
the POM measured at the next step, i.e. once the commanded move has
settled: how well each step reached the goal it was computed for (the
paper's Table II). The waypoint error is the L2 residual when a waypoint is
declared reached (Section IV-D).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ijpf_drake.core import metrics
from ijpf_drake.core.records import dumps_strict
from ijpf_drake.diagram import HandDiagram
from ijpf_drake.scenario import SimulationStation, station_name
from ijpf_drake.systems.particle_filter import Phase


def control_step_errors(steps, *, from_waypoint: int = 0) -> np.ndarray:
    """|target_k - position_(k+1)| for consecutive steps (see module docstring), (n, 3) m;
    a re-identification's exploratory moves (``kind`` ``explore``) aim at no target and
    are left out, and so are the steps aimed at a waypoint before ``from_waypoint``
    (1: the approach from where control starts to the path's first waypoint)."""
    pairs = [(step, after) for step, after in zip(steps[:-1], steps[1:])
             if step.kind == "control" and step.waypoint_index >= from_waypoint]
    if not pairs:
        return np.zeros((0, 3))
    return metrics.step_errors(np.array([step.target for step, _ in pairs]),
                               np.array([after.position for _, after in pairs]))


def following_error_min(handles: HandDiagram, context, steps) -> list[float] | None:
    """Per motor, the smallest settled following error (goal - measured
    angle, rad) over the control ``steps`` (the controller's
    :class:`~ijpf_drake.systems.controller.ControlStep` records); None
    before the first step.

    Each step's lag is the last logged sample before the step, when the hand
    has settled from the step before (a servo still moving to a lowered goal
    lags by a negative amount, which says nothing about its tendon). A
    tendon-driven finger pulls while its servo lags its goal: 0 says that
    motor's tendon went slack (see the controller's ``min_tension``).
    """
    goals_log = handles.loggers["controller.motor_goals"].FindLog(context)
    measured_log = handles.loggers["hand.position_measured"].FindLog(context)
    times = goals_log.sample_times()
    step_times = np.array([step.time for step in steps])
    before = np.searchsorted(times, step_times, side="left") - 1
    before = before[before >= 0]
    if before.size == 0:
        return None
    measured = np.array([np.interp(times[before], measured_log.sample_times(), row)
                         for row in measured_log.data()])
    lag = goals_log.data()[:, before] - measured
    return [float(value) for value in lag.min(axis=1)]


STOP_REASONS = {
    "max_error": "the POM left its waypoint by more than controller.max_error (a dropped "
                 "or slipped object, or a wrong estimate); the motors were held",
    "not_converged": "the self-identification gave up after exploration.max_iterations "
                     "updates without converging; nothing was controlled",
    "identifying_at_duration": "the run's duration ended while the filter was still "
                               "identifying",
    "waypoints_left": "the path ended with waypoints not reached within "
                      "controller.max_steps steps each",
    "duration": "the run's duration ended before the path did",
    "fault": "the hardware (a motor or the camera) or the run itself failed: fault, "
             "fault_kind and fault_detail say which",
    "interrupted": "a signal (Ctrl-C, SIGTERM) stopped the hardware run",
}
"""Why a run that did not complete stopped (``summary.json`` ``stop_reason``; null when
it completed)."""


def stop_reason(identification_phase, control_phase, *, reached: int, total: int,
                fault) -> str | None:
    """The :data:`STOP_REASONS` key of a run that ended in these phases, or None when
    every waypoint was reached."""
    if fault:
        return "max_error"
    if control_phase == Phase.DONE:
        return None if reached == total else "waypoints_left"
    if identification_phase == Phase.GAVE_UP:
        return "not_converged"
    if identification_phase != Phase.CONVERGED:
        return "identifying_at_duration"
    return "duration"


def summarise(handles: HandDiagram, context, *, start_time: float, wall_seconds: float) -> dict:
    """The run's ``summary.json`` content (lengths in mm where the key says so)."""
    control = handles.controller.get_state(handles.controller.GetMyContextFromRoot(context))
    identification = handles.self_identification.get_state(
        handles.self_identification.GetMyContextFromRoot(context))
    converged = identification.phase == Phase.CONVERGED
    converged_time = (identification.phase_start_time if converged else None)
    step_error = control_step_errors(control.steps)
    residuals = np.array([result.error for result in control.waypoints]).reshape(-1, 3)
    waypoint_error = metrics.waypoint_errors(residuals) if len(residuals) else np.zeros(0)
    step_mean, step_std = metrics.mean_std(step_error)
    waypoint_mean, waypoint_std = metrics.mean_std(waypoint_error)
    sim_seconds = context.get_time() - start_time

    def mm(values):
        return [float(v) * 1e3 for v in np.atleast_1d(values)]

    return {
        "station": station_name(handles.scenario),
        # The simulated object; on the real hand the object is whatever it holds.
        "scenario_object": (handles.scenario.station.object_name
                            if isinstance(handles.scenario.station, SimulationStation)
                            else None),
        "path": handles.scenario.path.name,
        "random_seed": handles.scenario.random_seed,
        "converged": bool(converged),
        "iterations": int(identification.iterations),
        "identification_seconds": (None if converged_time is None
                                   else float(converged_time - start_time)),
        **_last_posterior(identification),
        "waypoints_reached": len(control.waypoints),
        "waypoints_total": len(handles.waypoints),
        "waypoints_relaxed": int(sum(result.relaxed for result in control.waypoints)),
        "completed": bool(control.phase == Phase.DONE
                          and len(control.waypoints) == len(handles.waypoints)),
        "control_steps": int(sum(step.kind == "control" for step in control.steps)),
        "saturated_steps": int(sum(step.saturated for step in control.steps)),
        "clipped_goals": int(control.clipped_goals),
        "tension_holds": int(control.tension_holds),
        # Re-identifications of a grasp that changed (controller.reidentify): how many,
        # and each one's start and end time (s), waypoint, failed steps and moves.
        "re_identifications": len(control.re_identifications),
        "re_identification_events": [dict(event) for event in control.re_identifications],
        "following_error_min_rad": following_error_min(handles, context, control.steps),
        "fault": control.fault,
        "stop_reason": stop_reason(identification.phase, control.phase,
                                   reached=len(control.waypoints),
                                   total=len(handles.waypoints), fault=control.fault),
        "waypoint_error_mm_mean": mm(waypoint_mean)[0],
        "waypoint_error_mm_std": mm(waypoint_std)[0],
        "step_error_mm_mean": mm(step_mean) if step_error.size else [float("nan")] * 3,
        "step_error_mm_std": mm(step_std) if step_error.size else [float("nan")] * 3,
        "inverse_jacobian": np.asarray(identification.estimate).tolist(),
        "refinements": int(control.refinements),
        "refinements_rejected": int(control.refinements_rejected),
        "inverse_jacobian_final": (None if control.inverse_jacobian is None
                                   else np.asarray(control.inverse_jacobian).tolist()),
        "sim_seconds": float(sim_seconds),
        "wall_seconds": float(wall_seconds),
        "realtime_rate": float(sim_seconds / wall_seconds) if wall_seconds > 0 else None,
    }


_POSTERIOR_COLUMNS = ("relative_spread", "predictive", "step_motor_std_rad", "stages",
                      "acceptance")
"""Columns of ``filter.csv`` from the shared convergence test and the tempering (empty
where the estimator does not compute them)."""


def _posterior_values(record) -> list:
    values = [getattr(record, name, None) for name in _POSTERIOR_COLUMNS]
    return ["" if value is None else value for value in values]


def _last_posterior(identification) -> dict:
    """The last update's posterior numbers for ``summary.json`` (null where not computed)."""
    record = identification.history[-1]["record"] if identification.history else None
    names = ("relative_spread", "predictive", "step_motor_std_rad")
    values = {name: getattr(record, name, None) for name in names}
    ess = [getattr(entry["record"], "effective_sample_size", None)
           for entry in identification.history]
    ess = [value for value in ess if value is not None]
    return {
        "posterior_relative_spread": values["relative_spread"],
        "posterior_predictive": values["predictive"],
        "posterior_step_motor_std_rad": values["step_motor_std_rad"],
        "min_effective_sample_size": float(min(ess)) if ess else None,
    }


def _write_csv(path: Path, header: list[str], rows):
    with open(path, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        writer.writerows(rows)


def write_summary(summary: dict, out: Path) -> None:
    """Writes ``out/summary.json`` (strict JSON: NaN and inf as null), creating ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(dumps_strict(summary, indent=2))


def write_outputs(handles: HandDiagram, context, summary: dict, out: Path) -> None:
    """Writes the files listed in the module docstring into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    logs = {}
    for name, logger in handles.loggers.items():
        log = logger.FindLog(context)
        logs[name.replace(".", "_")] = log.data().T.copy()
        logs[name.replace(".", "_") + "_time"] = log.sample_times().copy()
    control = handles.controller.get_state(handles.controller.GetMyContextFromRoot(context))
    identification = handles.self_identification.get_state(
        handles.self_identification.GetMyContextFromRoot(context))
    n_motors, n_task = handles.prior.n_motors, handles.prior.n_task
    estimates = np.array([np.full((n_motors, n_task), np.nan) if step.inverse_jacobian is None
                          else step.inverse_jacobian for step in control.steps]).reshape(
                              -1, n_motors, n_task)
    # The estimate along the path: the inverse Jacobian each control step was made with.
    logs["control_inverse_jacobian"] = estimates
    logs["control_inverse_jacobian_time"] = np.array([step.time for step in control.steps])
    np.savez_compressed(out / "log.npz", waypoints=handles.waypoints, **logs)
    _write_csv(out / "steps.csv",
               ["time", "waypoint", "target_x", "target_y", "target_z", "pom_x", "pom_y",
                "pom_z"] + [f"command_{i}" for i in range(n_motors)]
               + ["saturated", "kind", "predictive"]
               + [f"rho_{k}_{c}" for k in range(n_motors) for c in range(n_task)],
               ([s.time, s.waypoint_index, *s.target, *s.position, *s.command, int(s.saturated),
                 s.kind, s.predictive, *estimate.ravel()]
                for s, estimate in zip(control.steps, estimates, strict=True)))
    _write_csv(out / "waypoints.csv", ["time", "waypoint", "error_x", "error_y", "error_z",
                                       "error_norm_mm", "steps", "relaxed"],
               ([w.time, w.waypoint_index, *w.error, 1e3 * np.linalg.norm(w.error), w.steps,
                 int(w.relaxed)]
                for w in control.waypoints))
    _write_csv(out / "filter.csv",
               ["time", "iteration", "effective_sample_size", "spread", "prediction_error"]
               + list(_POSTERIOR_COLUMNS)
               + [f"u_{i}" for i in range(handles.prior.n_motors)]
               + [f"chi_delta_{i}" for i in range(n_task)],
               ([entry["time"], entry["record"].iteration,
                 # Baseline estimators have no particles, hence no sample size.
                 getattr(entry["record"], "effective_sample_size", float("nan")),
                 entry["record"].spread, entry["record"].prediction_error,
                 *_posterior_values(entry["record"]), *entry["move"],
                 *entry["chi_delta"]] for entry in identification.history))
    (out / "estimate.json").write_text(dumps_strict({
        "inverse_jacobian": np.asarray(identification.estimate).tolist(),
        **{key: summary[key] for key in ("refinements", "refinements_rejected",
                                         "inverse_jacobian_final")},
        "task_space": handles.prior.task_space,
        "units": handles.prior.metadata.units}, indent=2))
    write_summary(summary, out)
    plot_path(handles, context, out / "path.png", title=(
        f"{summary['scenario_object'] or 'hand'}: {summary['path']} (goal red, POM green)"))


def plot_path(handles: HandDiagram, context, filename: Path, *, title: str = "") -> None:
    """Goal path (red) and the POM's path during control (green), in the path plane, mm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    control = handles.controller.get_state(handles.controller.GetMyContextFromRoot(context))
    axes_index = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[handles.scenario.path.plane]
    figure, axes = plt.subplots(figsize=(5, 5))
    if control.anchor is not None:
        goal = (control.anchor[:3] + handles.waypoints) * 1e3
        pose_log = handles.loggers["pom.pose"].FindLog(context)
        phase_log = handles.loggers["controller.phase"].FindLog(context)
        controlling = phase_log.data()[0] >= Phase.CONTROL
        actual = pose_log.data()[:3, controlling].T * 1e3
        a, b = axes_index
        axes.plot(goal[:, a], goal[:, b], "r.-", label="goal", linewidth=1)
        axes.plot(actual[:, a], actual[:, b], "g-", label="POM", linewidth=1)
        if handles.scenario.path.plane == "xy":
            axes.invert_yaxis()  # image y points down: show the path as the camera sees it
        axes.legend(loc="best")
    else:
        axes.text(0.5, 0.5, "no control phase in this run", ha="center",
                  va="center", transform=axes.transAxes)
    axes.set_xlabel(f"{'xyz'[axes_index[0]]} (mm, camera frame)")
    axes.set_ylabel(f"{'xyz'[axes_index[1]]} (mm, camera frame)")
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_title(title, fontsize=9)
    figure.tight_layout()
    figure.savefig(filename, dpi=120)
    plt.close(figure)
