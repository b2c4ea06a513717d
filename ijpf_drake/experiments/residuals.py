"""Residuals of recorded exploratory moves against the plant's Jacobians.

``ijpf experiment residuals`` (``--help`` lists the options)::

    ijpf experiment residuals --moves 30 --dwells 0.25,0.5,1.0 --workers 1 \\
        --out out/experiments/residuals --report docs/results/residuals.md

or from Python::

    from ijpf_drake.experiments.residuals import run_residuals
    results = run_residuals(objects="yellow_cylinder", paths="letter_I", moves=20,
                            dwells=(0.25,), out="out/residuals")
    print(results.tables)

Why: the estimators of ``ijpf experiment convergence`` are scored against a
"true" Jacobian, and more data made every estimate worse against the
central-difference one. This experiment asks whether the data or the
reference is off: it fits the POM moves the self-identification system
recorded against what each truth predicts for them.

For every grasp (object, path, seed; the path only picks the base
scenario, the seed the exploratory moves and the POM noise):

1. **Truths** (:mod:`ijpf_drake.experiments.convergence`): ``central``, the
   plant's central difference at ``+/- truth_step`` (the paper's 0.00025 rad
   by default) held for the control period; ``secant``, each motor moved by
   ``+/-`` the exploration amplitude from the settled grasp, held for the
   exploration dwell and averaged as exploration averages, and back (its
   ``return_jacobian`` and ``return_offsets`` show the hysteresis); and
   ``central_0.01``, the central difference at 0.01 rad (the convergence
   experiment's truth before the two above).
2. **Recordings**: the Diagram's own exploration (the self-identification
   system, told never to converge, with a 100-particle filter: the moves
   come from the system's own generator whatever the estimator), ``moves``
   moves long: one with the scenario's POM noise at the scenario's dwell
   (``recorded``: the data the estimators see) and, for each dwell of
   ``dwells``, one with a noise-free POM (``noise-free, dwell d``): the same
   moves (the same seed), and what the plant alone does with them. With
   ``exploration.strategy: information`` the moves are chosen from the
   posterior of the scenario's filter, run as the tempered variant (the
   classic one has no row covariance to choose by), so each recording's
   moves follow what its own filter saw and the noise-free ones differ from
   the noisy one.
3. **Fits**, for each recording and truth (functions below, pure NumPy):
   per axis, the residual ``chi - J u`` (rms and mean, the bias) against the
   POM-delta noise model ``position_noise * sqrt(2 / average_samples)``;
   the least-squares slope, intercept and correlation of measured against
   predicted (:func:`axis_statistics`); the least-squares Jacobian of the
   recording itself (:func:`least_squares_jacobian`) and the rms residual
   it leaves; the dependence on the move's size (:func:`size_bins`, bins of
   ``max |u_i|``), on its direction (:func:`component_gains` with the mask
   ``u > 0``: the gains of the closing and opening components of the moves;
   and the per-motor columns of the least-squares Jacobian), on the history
   (:func:`component_gains` with :func:`reversal_mask`: the gains of the
   components that reverse the previous move of the same motor against those
   that continue it; :func:`lag_gains`: how much of the previous move's
   prediction turns up in this move's delta, the creep a short dwell leaves)
   and on the dwell (the noise-free recordings side by side).

What ``out`` receives: ``residuals.json`` (per grasp: the truths, the
recordings ``(u, chi_delta)``, every fit), ``fits.json`` and ``tables.md``;
``--report PATH`` writes them as a results page (:mod:`ijpf_drake.experiments.report`).
``--from_json out/.../residuals.json`` fits and tabulates recordings written before.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ijpf_drake.core.records import dumps_strict
from ijpf_drake.experiments import common

#: The grasps of the default run: the paper's eight objects, each once.
DEFAULT_OBJECTS = ("yellow_cylinder", "blue_oval", "red_hexagon", "white_cuboid",
                   "blue_prism", "yellow_pear", "green_cube", "brush")
#: Their paths (the base scenario each starts from).
DEFAULT_PATHS = ("letter_I", "letter_C", "letter_R", "letter_A", "heart_small", "star",
                 "letter_I", "brush")

#: The truths fitted, in table order.
TRUTH_LABELS = ("central", "secant", "central_0.01")

AXES = "xyz"


# --------------------------------------------------------------------- the fits
def _check_moves(moves, chi_deltas, jacobian=None):
    moves = np.asarray(moves, dtype=float)
    chi_deltas = np.asarray(chi_deltas, dtype=float)
    if moves.ndim != 2 or chi_deltas.ndim != 2 or len(moves) != len(chi_deltas):
        raise ValueError(f"moves {moves.shape!r} and chi_deltas {chi_deltas.shape!r} must be "
                         "(n, m) and (n, d) with the same n")
    if jacobian is not None:
        jacobian = np.asarray(jacobian, dtype=float)
        if jacobian.shape != (chi_deltas.shape[1], moves.shape[1]):
            raise ValueError(f"jacobian {jacobian.shape!r} must be (d, m) = "
                             f"{(chi_deltas.shape[1], moves.shape[1])!r}")
    return moves, chi_deltas, jacobian


def noise_model_std(position_noise: float, average_samples: int) -> float:
    """The std of one axis of a POM delta: two averages of ``average_samples`` samples."""
    if not (math.isfinite(position_noise) and position_noise >= 0):
        raise ValueError(f"position_noise must be >= 0, got {position_noise!r}")
    if isinstance(average_samples, bool) or int(average_samples) != average_samples or (
            average_samples < 1):
        raise ValueError(f"average_samples must be an integer >= 1, got {average_samples!r}")
    return float(position_noise) * math.sqrt(2.0 / int(average_samples))


def axis_statistics(moves, chi_deltas, jacobian) -> dict:
    """Per axis of the task space, measured ``chi`` against predicted ``J u``.

    Returns a dict of lists (one entry per axis): ``rms_residual`` and
    ``bias`` (rms and mean of ``chi - J u``), ``rms_measured``,
    ``rms_predicted``, ``slope`` and ``intercept`` (least squares
    ``chi = intercept + slope * J u``), ``slope_origin`` (the same through
    the origin) and ``correlation`` (Pearson, NaN where either is constant).
    """
    moves, chi_deltas, jacobian = _check_moves(moves, chi_deltas, jacobian)
    predicted = moves @ jacobian.T
    residual = chi_deltas - predicted
    result = {key: [] for key in ("rms_residual", "bias", "rms_measured", "rms_predicted",
                                  "slope", "intercept", "slope_origin", "correlation")}
    for axis in range(chi_deltas.shape[1]):
        p, c = predicted[:, axis], chi_deltas[:, axis]
        result["rms_residual"].append(float(np.sqrt(np.mean(residual[:, axis] ** 2))))
        result["bias"].append(float(np.mean(residual[:, axis])))
        result["rms_measured"].append(float(np.sqrt(np.mean(c ** 2))))
        result["rms_predicted"].append(float(np.sqrt(np.mean(p ** 2))))
        design = np.column_stack([np.ones_like(p), p])
        (intercept, slope), *_ = np.linalg.lstsq(design, c, rcond=None)
        result["slope"].append(float(slope))
        result["intercept"].append(float(intercept))
        result["slope_origin"].append(float(p @ c / (p @ p)) if p @ p > 0 else float("nan"))
        spread = float(np.std(p) * np.std(c))
        result["correlation"].append(
            float(np.mean((p - p.mean()) * (c - c.mean())) / spread) if spread > 0
            else float("nan"))
    return result


def least_squares_jacobian(moves, chi_deltas) -> np.ndarray:
    """The (d, m) ``J`` that minimises ``sum_k ||chi_k - J u_k||^2`` (needs n >= m)."""
    moves, chi_deltas, _ = _check_moves(moves, chi_deltas)
    if len(moves) < moves.shape[1]:
        raise ValueError(f"need at least {moves.shape[1]} moves, got {len(moves)!r}")
    solution, *_ = np.linalg.lstsq(moves, chi_deltas, rcond=None)
    return solution.T


def component_gains(moves, chi_deltas, jacobian, mask) -> dict:
    """Per axis, the gains of two parts of the moves: ``chi = g_in J (u*mask) + g_out J (u*~mask)``.

    ``mask`` (n, m) splits each move's components in two (e.g. ``u > 0``:
    closing against opening; :func:`reversal_mask`: reversing against
    continuing). Returns ``{"in": [...], "out": [...]}`` per axis (NaN where
    a part never moves the axis) and ``{"count_in", "count_out"}``: the
    components in each part.
    """
    moves, chi_deltas, jacobian = _check_moves(moves, chi_deltas, jacobian)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != moves.shape:
        raise ValueError(f"mask {mask.shape!r} must have the moves' shape {moves.shape!r}")
    inside = np.where(mask, moves, 0.0) @ jacobian.T
    outside = np.where(mask, 0.0, moves) @ jacobian.T
    result = {"in": [], "out": [], "count_in": int(mask.sum()), "count_out": int((~mask).sum())}
    for axis in range(chi_deltas.shape[1]):
        columns = [inside[:, axis], outside[:, axis]]
        used = [i for i, column in enumerate(columns) if np.any(column != 0)]
        gains = [float("nan"), float("nan")]
        if used:
            solution, *_ = np.linalg.lstsq(np.column_stack([columns[i] for i in used]),
                                           chi_deltas[:, axis], rcond=None)
            for i, value in zip(used, solution):
                gains[i] = float(value)
        result["in"].append(gains[0])
        result["out"].append(gains[1])
    return result


def reversal_mask(moves) -> np.ndarray:
    """(n - 1, m): whether component ``i`` of move ``k`` (k >= 1) reverses move ``k - 1``'s.

    Use it with the moves and deltas from the second on (``moves[1:]``).
    """
    moves = np.asarray(moves, dtype=float)
    if moves.ndim != 2 or len(moves) < 2:
        raise ValueError(f"moves must be (n, m) with n >= 2, got {moves.shape!r}")
    return np.sign(moves[1:]) * np.sign(moves[:-1]) < 0


def lag_gains(moves, chi_deltas, jacobian) -> dict:
    """Per axis, ``chi_k = a J u_k + c J u_{k-1}`` (k >= 1) by least squares.

    ``c`` > 0: part of the previous move arrives late (it was still settling
    when its pose was read); ``c`` < 0: part of it comes back. Returns
    ``{"direct": [a per axis], "lag": [c per axis]}``.
    """
    moves, chi_deltas, jacobian = _check_moves(moves, chi_deltas, jacobian)
    if len(moves) < 3:
        raise ValueError(f"need at least 3 moves, got {len(moves)!r}")
    predicted = moves @ jacobian.T
    result = {"direct": [], "lag": []}
    for axis in range(chi_deltas.shape[1]):
        design = np.column_stack([predicted[1:, axis], predicted[:-1, axis]])
        (direct, lag), *_ = np.linalg.lstsq(design, chi_deltas[1:, axis], rcond=None)
        result["direct"].append(float(direct))
        result["lag"].append(float(lag))
    return result


def size_bins(moves, chi_deltas, jacobian, edges) -> list[dict]:
    """The moves binned by ``max_i |u_i|`` at ``edges`` (rad, increasing): per bin
    ``low``, ``high``, ``count`` and :func:`axis_statistics`'s ``slope_origin`` and
    ``rms_residual`` (NaN for an empty bin)."""
    moves, chi_deltas, jacobian = _check_moves(moves, chi_deltas, jacobian)
    edges = np.asarray(edges, dtype=float)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"edges must increase, at least two, got {edges!r}")
    size = np.max(np.abs(moves), axis=1)
    rows = []
    for low, high in zip(edges[:-1], edges[1:]):
        inside = (size >= low) & (size < high)
        row = {"low": float(low), "high": float(high), "count": int(inside.sum())}
        if inside.any():
            stats = axis_statistics(moves[inside], chi_deltas[inside], jacobian)
            row.update(slope_origin=stats["slope_origin"], rms_residual=stats["rms_residual"])
        else:
            nans = [float("nan")] * chi_deltas.shape[1]
            row.update(slope_origin=nans, rms_residual=list(nans))
        rows.append(row)
    return rows


def fit_recording(moves, chi_deltas, jacobian, *, size_edges) -> dict:
    """Every fit of the module docstring for one recording and one truth."""
    moves, chi_deltas, jacobian = _check_moves(moves, chi_deltas, jacobian)
    least_squares = least_squares_jacobian(moves, chi_deltas)
    lsq_residual = chi_deltas - moves @ least_squares.T
    result = {
        "axes": axis_statistics(moves, chi_deltas, jacobian),
        "least_squares_jacobian": least_squares,
        "least_squares_rms_residual": np.sqrt(np.mean(lsq_residual ** 2, axis=0)).tolist(),
        # What an estimator that fits these data exactly would score against this truth.
        "least_squares_relative_error": float(
            np.linalg.norm(np.linalg.pinv(least_squares) - np.linalg.pinv(jacobian))
            / np.linalg.norm(np.linalg.pinv(jacobian))),
        "least_squares_motion_error": float(
            np.linalg.norm(np.linalg.pinv(least_squares) @ jacobian - np.eye(moves.shape[1]))
            / math.sqrt(moves.shape[1])),
        "least_squares_gain": (np.diag(least_squares) / np.diag(jacobian)).tolist()
        if least_squares.shape[0] == least_squares.shape[1] else None,
        "size_bins": size_bins(moves, chi_deltas, jacobian, size_edges),
        "closing_gains": component_gains(moves, chi_deltas, jacobian, moves > 0),
    }
    if len(moves) >= 3:
        result["reversal_gains"] = component_gains(moves[1:], chi_deltas[1:], jacobian,
                                                   reversal_mask(moves))
        result["lag_gains"] = lag_gains(moves, chi_deltas, jacobian)
    return result


# --------------------------------------------------------------- the recordings
@dataclasses.dataclass(frozen=True)
class ResidualJob:
    """The truths and recordings of one grasp (picklable)."""

    object_name: str
    path_name: str
    seed: int
    moves: int
    dwells: tuple[float, ...]
    truth_step: float
    scenario_file: str | None = None
    scenario_text: str = "{}"


def recording_filter(scenario) -> dict:
    """The filter overrides of a recording: a filter that never converges.

    With ``exploration.strategy: information`` the moves are chosen from the posterior:
    the scenario's filter as the tempered variant (the classic one has no row covariance
    to choose them by); otherwise a 100-particle classic filter (the moves do not depend
    on it).
    """
    from ijpf_drake.scenario import FilterConfig

    if scenario.exploration.strategy == "information":
        return {"variant": "tempered", "tolerance": 1e-300, "patience": 1_000_000_000}
    never = {"n_particles": 100, "epsilon": 1e-300, "patience": 1_000_000_000}
    if "variant" in {field.name for field in dataclasses.fields(FilterConfig)}:
        never["variant"] = "classic"  # the variant that takes epsilon
    return never


def _record(job: ResidualJob, late_overrides: dict) -> tuple[np.ndarray, np.ndarray]:
    from ijpf_drake.experiments.writing import RunJob, execute_run

    scenario = common.build_scenario(object_name=job.object_name, path_name=job.path_name,
                                     seed=job.seed, scenario_file=job.scenario_file,
                                     scenario_text=job.scenario_text)
    never = recording_filter(scenario)
    overrides = {"filter": never}
    for key, value in late_overrides.items():
        overrides[key] = {**overrides.get(key, {}), **value}
    overrides["exploration"] = {**overrides.get("exploration", {}),
                                "max_iterations": int(job.moves)}
    run = execute_run(RunJob(object_name=job.object_name, path_name=job.path_name,
                             seed=job.seed, scenario_file=job.scenario_file,
                             scenario_text=job.scenario_text, late_overrides=overrides,
                             tag="residuals"))
    if run["record"]["error"]:
        raise RuntimeError(run["record"]["error"])
    return run["exploration"]


def record_residual_grasp(job: ResidualJob) -> dict:
    """Truths and recordings of one grasp (module docstring, steps 1-2); errors are recorded."""
    import traceback

    from ijpf_drake.experiments.convergence import secant_inverse_jacobian, true_inverse_jacobian

    result = {"object": job.object_name, "path": job.path_name, "seed": job.seed,
              "error": None}
    try:
        scenario = common.build_scenario(
            object_name=job.object_name, path_name=job.path_name, seed=job.seed,
            scenario_file=job.scenario_file, scenario_text=job.scenario_text)
        result["truths"] = {
            "central": true_inverse_jacobian(scenario, step=job.truth_step),
            "secant": secant_inverse_jacobian(scenario),
            "central_0.01": true_inverse_jacobian(scenario, step=0.01),
        }
        exploration = scenario.exploration
        result["protocol"] = {"amplitude": exploration.amplitude, "dwell": exploration.dwell,
                              "average_samples": exploration.average_samples,
                              "pattern": exploration.pattern, "strategy": exploration.strategy,
                              "position_noise": float(getattr(scenario.pom, "position_noise",
                                                              float("nan")))}
        recordings = {"recorded": _record(job, {})}
        for dwell in job.dwells:
            recordings[f"noise-free, dwell {dwell:g} s"] = _record(job, {
                "pom": {"position_noise": 0.0, "rotation_noise": 0.0},
                "exploration": {"dwell": float(dwell),
                                "max_wait": max(float(exploration.max_wait), float(dwell))}})
        result["recordings"] = recordings
    except Exception as error:
        result.update(error=f"{type(error).__name__}: {error}",
                      traceback=traceback.format_exc(limit=8))
    return result


def _grasp_record(grasp: dict) -> dict:
    """The JSON form of :func:`record_residual_grasp`'s result (truths as records)."""
    record = {key: grasp[key] for key in ("object", "path", "seed", "error")}
    if "truths" in grasp:
        record["truths"] = {kind: truth.as_record() for kind, truth in grasp["truths"].items()}
        record["protocol"] = grasp["protocol"]
    if "recordings" in grasp:
        record["recordings"] = {name: {"moves": np.asarray(u), "chi_deltas": np.asarray(c)}
                                for name, (u, c) in grasp["recordings"].items()}
    return record


@dataclasses.dataclass
class ResidualResults:
    """What :func:`run_residuals` returns: ``grasps`` (``residuals.json``), ``tables``,
    ``out``, ``body`` (the tables without the title and the command: a results page's
    body)."""

    grasps: list[dict]
    tables: str
    out: Path | None
    body: str = ""


def run_residuals(*, objects=DEFAULT_OBJECTS, paths=DEFAULT_PATHS, seeds=1, moves: int = 20,
                  dwells: Sequence[float] = (0.25, 0.5, 1.0),
                  truth_step: float | None = None, out=None,
                  workers: int | None = None, scenario_file=None, scenario_text: str = "{}",
                  progress: bool = True, command: str = "(Python API)",
                  from_json=None, pair_seeds: bool = False,
                  on_checked=None) -> ResidualResults:
    """Records, fits and tabulates (module docstring).

    Args:
        objects, paths, seeds: the grasps, as for ``ijpf experiment
            convergence`` (objects and paths pair up in order).
        pair_seeds: ``seeds`` is a list with one seed per pair, in order (so
            that no two grasps share their moves and POM noise), instead of
            every pair with every seed.
        on_checked: called once every input has been checked, before the first
            simulation or fit (the command layer marks there that a later error is a
            fault of the run, not bad input).
        moves: exploratory moves per recording (>= 6).
        dwells: the dwells (s) of the noise-free recordings (each > 0).
        truth_step: the central difference's step (None: the paper's 0.00025 rad).
        out: folder for ``residuals.json``, ``fits.json`` and ``tables.md`` (None: nowhere).
        from_json: a ``residuals.json`` written before: fit and tabulate it
            instead of simulating (the grasp options are then ignored).

    Raises:
        ValueError: a bad number, object or path.
    """
    import json

    from ijpf_drake.experiments.convergence import PAPER_TRUTH_STEP

    truth_step = PAPER_TRUTH_STEP if truth_step is None else float(truth_step)
    recorded_by = None
    if from_json is not None:
        data = json.loads(Path(from_json).read_text())
        grasps, recorded_by = (data, None) if isinstance(data, list) else (
            data["grasps"], data.get("command"))
    else:
        if isinstance(moves, bool) or not isinstance(moves, int) or moves < 6:
            raise ValueError(f"moves must be an integer >= 6, got {moves!r}")
        dwells = tuple(float(d) for d in dwells)
        if any(not (math.isfinite(d) and d > 0) for d in dwells):
            raise ValueError(f"dwells must be positive seconds, got {dwells!r}")
        if not (math.isfinite(truth_step) and truth_step > 0):
            raise ValueError(f"truth_step must be a positive angle, got {truth_step!r}")
        pairs = common.resolve_pairs(objects, paths)
        file = None if scenario_file is None else str(scenario_file)
        seed_list = common.resolve_seeds(seeds)
        if pair_seeds:
            if len(seed_list) != len(pairs):
                raise ValueError(f"pair_seeds needs one seed per pair ({len(pairs)} pairs), "
                                 f"got {seeds!r}")
            keys = [(name, path, seed) for (name, path), seed in zip(pairs, seed_list)]
        else:
            keys = [(name, path, seed) for name, path in pairs for seed in seed_list]
        jobs = [ResidualJob(object_name=name, path_name=path, seed=seed, moves=moves,
                            dwells=dwells, truth_step=truth_step, scenario_file=file,
                            scenario_text=scenario_text)
                for name, path, seed in keys]
        if on_checked is not None:
            on_checked()
        # As residuals.json holds them (strict JSON), so that fitting these and fitting
        # the file (from_json) is the same.
        grasps = [json.loads(dumps_strict(_grasp_record(g)))
                  for g in common.run_jobs(record_residual_grasp, jobs, workers=workers,
                                           progress=progress, description="residuals")]
    out = None if out is None else Path(out)
    if out is not None and from_json is None:
        out.mkdir(parents=True, exist_ok=True)
        common.write_json(out / "residuals.json", {"command": command, "grasps": grasps})
    fits = fit_grasps(grasps)
    source = None if from_json is None else str(from_json)
    tables = format_tables(grasps, fits, command=command, recorded_by=recorded_by,
                           source=source)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        common.write_json(out / "fits.json", fits)
        (out / "tables.md").write_text(tables)
    return ResidualResults(grasps=grasps, tables=tables, out=out,
                           body=format_tables(grasps, fits, command=None,
                                              recorded_by=recorded_by, source=source))


def fit_grasps(grasps: list[dict]) -> list[dict]:
    """:func:`fit_recording` of every recording of every grasp against every truth."""
    fits = []
    for grasp in grasps:
        if grasp.get("error") or "recordings" not in grasp:
            continue
        amplitude = float(grasp["protocol"]["amplitude"])
        edges = [0.0, amplitude / 2.0, 0.75 * amplitude, amplitude * (1.0 + 1e-9)]
        for name, recording in grasp["recordings"].items():
            u = np.asarray(recording["moves"], dtype=float)
            chi = np.asarray(recording["chi_deltas"], dtype=float)
            for kind, truth in grasp["truths"].items():
                jacobian = np.asarray(truth["jacobian"], dtype=float)
                fit = fit_recording(u, chi, jacobian, size_edges=edges)
                fit.update(object=grasp["object"], path=grasp["path"], seed=grasp["seed"],
                           recording=name, truth=kind, moves=len(u))
                fits.append(fit)
    return fits


def _xyz(values, scale: float = 1.0, digits: int = 2) -> str:
    return " / ".join("n/a" if v is None or not np.isfinite(v) else f"{scale * v:.{digits}f}"
                      for v in values)


def _grasp_name(item: dict) -> str:
    return f"{item['object']}/{item['path']}/seed {item['seed']}"


def _mean_row(label: str, rows: list[list[str]]) -> list[str] | None:
    """The mean over rows of cells written by :func:`_xyz` (None: nothing to average)."""
    if not rows:
        return None
    cells = [label]
    for column in range(1, len(rows[0])):
        try:
            parts = [[float(v) for v in row[column].split(" / ")] for row in rows]
        except ValueError:
            cells.append("")
            continue
        digits = max(len(v.split(".")[1]) if "." in v else 0
                     for v in rows[0][column].split(" / "))
        cells.append(_xyz(np.mean(parts, axis=0), digits=digits))
    return cells


#: The title of ``tables.md`` and of the results page.
TITLE = "Exploratory moves against the plant's Jacobians (simulated)"


def format_tables(grasps: list[dict], fits: list[dict], *, command: str | None,
                  recorded_by: str | None = None, source: str | None = None) -> str:
    """The Markdown of ``tables.md`` (module docstring); ``source``: the
    ``residuals.json`` fitted, ``recorded_by``: the command that wrote it;
    ``command=None``: without the title and the command line (a results page has both)."""
    from ijpf_drake.experiments.convergence import DEFAULT_TRUTH

    ok = [g for g in grasps if not g.get("error") and "recordings" in g]
    lines = [] if command is None else [f"# {TITLE}", "", f"Command: `{command}`", ""]
    if source is not None:
        lines += [f"Recordings: `{source}`"
                  + (f", written by `{recorded_by}`" if recorded_by else "") + ".", ""]
    lines += [
             f"{len(ok)} grasps: " + ", ".join(_grasp_name(g) for g in ok) + ".", ""]
    if not ok:
        return "\n".join(lines) + "\n"
    protocol = ok[0]["protocol"]
    # A POM without position noise is written as NaN, null once read back from JSON.
    position_noise = protocol["position_noise"]
    noise = noise_model_std(position_noise, protocol["average_samples"]) \
        if position_noise is not None and np.isfinite(position_noise) else float("nan")
    # Recordings made before the pattern and strategy were recorded used the walk's random moves.
    moves = (f"{protocol.get('strategy', 'random')} moves, pattern "
             f"{protocol.get('pattern', 'walk')}")  # as identification_replay.protocol_text
    lines += [f"Protocol (the scenario's): {moves}, amplitude {protocol['amplitude']:g} rad per "
              f"motor, dwell {protocol['dwell']:g} s, {protocol['average_samples']} POM samples "
              f"averaged per pose, POM noise {1e3 * protocol['position_noise']:g} mm per sample: "
              f"noise model of a POM delta {1e6 * noise:.1f} µm per axis. Units: µm, mm/rad; "
              "cells x / y / z (camera frame: x across the fingers, z along the palm normal).",
              ""]

    def fit(grasp, recording, truth):
        for item in fits:
            if (item["object"], item["path"], item["seed"], item["recording"], item["truth"]) \
                    == (grasp["object"], grasp["path"], grasp["seed"], recording, truth):
                return item
        return None

    lines += ["## The truths", "",
              "Relative difference `||J_a - J_b||_F / ||J_b||_F` of the Jacobians: "
              "secant (±amplitude, dwell, averaged) against central (±truth step, one control "
              "period), central at 0.01 rad against central; the secant's return (the moves "
              "back) against the secant; the largest return offset (pose after moving and "
              "back less before, any motor and sign, µm).", ""]
    rows = []
    for grasp in ok:
        truths = {k: np.asarray(v["jacobian"]) for k, v in grasp["truths"].items()}
        secant = grasp["truths"]["secant"]
        central = truths["central"]
        rows.append([_grasp_name(grasp), f"{grasp['truths']['central']['condition_number']:.1f}",
                     f"{np.linalg.norm(truths['secant'] - central) / np.linalg.norm(central):.3f}",
                     f"{np.linalg.norm(truths['central_0.01'] - central) / np.linalg.norm(central):.3f}",
                     f"{np.linalg.norm(np.asarray(secant['return_jacobian']) - truths['secant']) / np.linalg.norm(truths['secant']):.3f}",
                     f"{1e6 * np.abs(np.asarray(secant['return_offsets'])[..., :3]).max():.1f}"])
    lines.append(common.markdown_table(
        ["grasp", "cond(J)", "secant vs central", "central 0.01 vs central",
         "return vs secant", "return offset µm"], rows))

    recordings = list(ok[0]["recordings"])
    for recording in recordings:
        for truth in ("central", "secant"):
            rows = []
            for grasp in ok:
                item = fit(grasp, recording, truth)
                if item is None:
                    continue
                axes = item["axes"]
                rows.append([_grasp_name(grasp), _xyz(axes["rms_residual"], 1e6, 1),
                             _xyz(axes["bias"], 1e6, 1), _xyz(axes["slope"]),
                             _xyz(axes["correlation"]),
                             _xyz(item["least_squares_rms_residual"], 1e6, 1),
                             f"{item['least_squares_relative_error']:.3f}"])
            if not rows:
                continue
            rows.append(_mean_row("mean", rows))
            lines += ["", f"## {recording}: residuals against the {truth} Jacobian", "",
                      "Residual `chi - J u` per move: rms and mean (bias); least squares "
                      "`chi = a + slope J u` per axis and the correlation; the recording's own "
                      "least-squares Jacobian: the rms residual it leaves and the relative "
                      "error of its inverse against this truth (what an estimator that fits "
                      "these data exactly scores).", ""]
            lines.append(common.markdown_table(
                ["grasp", "rms residual µm", "bias µm", "slope", "correlation",
                 "own-fit rms µm", "own-fit relative error"], rows))

    noisy, clean = "recorded", f"noise-free, dwell {protocol['dwell']:g} s"
    rows = []
    for grasp in ok:
        if noisy in grasp["recordings"] and clean in grasp["recordings"]:
            difference = (np.asarray(grasp["recordings"][noisy]["chi_deltas"])
                          - np.asarray(grasp["recordings"][clean]["chi_deltas"]))
            rows.append([_grasp_name(grasp), _xyz(difference.std(axis=0), 1e6, 1),
                         f"{1e6 * noise:.1f}"])
    if rows:
        rows.append(_mean_row("mean", rows))
        lines += ["", "## The noise: recorded less noise-free (same moves, same dwell)", ""]
        lines.append(common.markdown_table(["grasp", "std µm", "noise model µm"], rows))

    for recording in recordings:
        rows = []
        for grasp in ok:
            item = fit(grasp, recording, DEFAULT_TRUTH)
            if item is None or "lag_gains" not in item:
                continue
            bins = item["size_bins"]
            rows.append([_grasp_name(grasp), _xyz(item["lag_gains"]["direct"]),
                         _xyz(item["lag_gains"]["lag"]), _xyz(item["reversal_gains"]["in"]),
                         _xyz(item["reversal_gains"]["out"]), _xyz(item["closing_gains"]["in"]),
                         _xyz(item["closing_gains"]["out"])]
                        + [_xyz(b["slope_origin"]) for b in bins])
        if not rows:
            continue
        rows.append(_mean_row("mean", rows))
        edges = ok[0]["protocol"]["amplitude"]
        lines += ["", f"## {recording}: history, direction and size, against the "
                  f"{DEFAULT_TRUTH} Jacobian", "",
                  "Gains (1: as the truth predicts). Lag: `chi_k = a J u_k + c J u_(k-1)` "
                  "(a, c). Reversing / continuing: `chi = g_r J u_r + g_c J u_c`, the move's "
                  "components that reverse the previous move of the same motor and those that "
                  "continue it. Closing / opening: the same with `u > 0` and `u < 0`. Size: "
                  "slope through the origin for moves with `max |u_i|` below "
                  f"{edges / 2:g}, {edges / 2:g}-{0.75 * edges:g} and above {0.75 * edges:g} rad.",
                  ""]
        lines.append(common.markdown_table(
            ["grasp", "direct a", "lag c", "reversing", "continuing", "closing", "opening",
             "size small", "size mid", "size large"], rows))
    return "\n".join(lines) + "\n"
