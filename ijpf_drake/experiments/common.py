"""What the experiments of ``ijpf experiment ...`` share: pairs, scenarios, workers, tables.

Recommended import::

    from ijpf_drake.experiments import common

- :data:`PAPER_PAIRS`: the paper's object/path pairs (Fig. 4, Fig. 5,
  Table II) with the paper's numbers, and :func:`resolve_pairs`, which turns
  ``--objects`` / ``--paths`` into a list of ``(object, path)`` pairs;
- :func:`build_scenario`: the :class:`~ijpf_drake.scenario.Scenario` of one
  run (object, path, seed) from a scenario file plus YAML overrides;
- :func:`run_jobs`: independent jobs over a process pool or a Dask cluster
  (:mod:`ijpf_drake.cluster`), in job order, with a progress bar, resumable;
- :func:`format_pm`, :func:`markdown_table`, :func:`write_csv`,
  :func:`write_json` (strict JSON, :func:`ijpf_drake.core.records.dumps_strict`): the output files.

Seeds. A run's scenario ``random_seed`` is the experiment's seed itself, so
``--seeds 3`` runs seeds 0, 1 and 2 (``--seeds 1,4,7`` those three) and every
record names its seed; seed 1 of any experiment is the same
grasp, the same exploratory moves and the same POM noise as seed 1 of any
other (``ijpf run ... --scenario_text '{random_seed: 1}'`` reproduces it).
A run does not depend on which worker runs it or on how many there are.
"""

from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import json
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from ijpf_drake.core import records

#: The repository's scenario file of simulated runs.
SIMULATION_SCENARIOS = Path(__file__).resolve().parents[2] / "diagrams" / "simulation.yaml"

#: The scenario of :data:`SIMULATION_SCENARIOS` a pair that is not the paper's starts from.
DEFAULT_BASE_SCENARIO = "write_I_cylinder_truth"

#: The object that writes a path the paper did not write (the main job's).
DEFAULT_OBJECT = "yellow_cylinder"

#: The paper's iterations to converge, mean and std (Section IV-A).
PAPER_ITERATIONS = (5.43, 2.77)

#: The paper's iterations to converge of the earlier VLR particle filter [18].
PAPER_VLR_ITERATIONS = (15.1, 3.6)

#: The paper's waypoint L2 error over all waypoints of "ICRA", mm (Section IV-D).
PAPER_ICRA_WAYPOINT_MM = (0.453, 0.242)

#: The letters of "ICRA": the paths whose waypoints the paper's waypoint error pools.
ICRA_PATHS = ("letter_I", "letter_C", "letter_R", "letter_A")


@dataclasses.dataclass(frozen=True)
class PaperPair:
    """One writing experiment of the paper.

    Attributes:
        label: the experiment's name in Table II.
        object_name: the object (``ijpf_drake.sim.OBJECT_NAMES``).
        path_name: the path (``ijpf_drake.core.paths``).
        scenario_name: the scenario of :data:`SIMULATION_SCENARIOS` that holds
            the path's size and spacing.
        table2_mm: Table II, ``((x mean, x std), (y mean, y std), (z mean, z std))``,
            the per-step absolute error in mm.
    """

    label: str
    object_name: str
    path_name: str
    scenario_name: str
    table2_mm: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]


PAPER_PAIRS: tuple[PaperPair, ...] = (
    PaperPair("I", "yellow_cylinder", "letter_I", "write_ICRA_I_cylinder_truth",
              ((0.773, 0.406), (0.272, 0.192), (0.255, 0.115))),
    PaperPair("C", "blue_oval", "letter_C", "write_ICRA_C_oval_truth",
              ((0.357, 0.243), (0.098, 0.084), (0.271, 0.176))),
    PaperPair("R", "red_hexagon", "letter_R", "write_ICRA_R_hexagon_truth",
              ((0.358, 0.238), (0.397, 0.253), (0.325, 0.239))),
    PaperPair("A", "white_cuboid", "letter_A", "write_ICRA_A_cuboid_truth",
              ((0.511, 0.27), (0.207, 0.13), (0.242, 0.108))),
    PaperPair("Small Heart", "blue_prism", "heart_small", "heart_small_prism_truth",
              ((0.314, 0.19), (0.212, 0.192), (0.174, 0.099))),
    PaperPair("Big Heart", "blue_prism", "heart_big", "heart_big_prism_truth",
              ((0.515, 0.343), (0.341, 0.189), (0.215, 0.121))),
    PaperPair("Star", "yellow_pear", "star", "star_pear_truth",
              ((0.787, 0.454), (0.3, 0.19), (0.199, 0.116))),
    PaperPair("Brush", "brush", "brush", "brush_pattern_truth",
              ((0.456, 0.285), (0.771, 0.258), (0.23, 0.175))),
)


def paper_pair(object_name: str, path_name: str) -> PaperPair | None:
    """The paper's experiment with this object and path, or None."""
    for pair in PAPER_PAIRS:
        if (pair.object_name, pair.path_name) == (object_name, path_name):
            return pair
    return None


def pair_label(object_name: str, path_name: str) -> str:
    """The Table II label of a paper pair, else ``"<path> (<object>)"``."""
    pair = paper_pair(object_name, path_name)
    return pair.label if pair is not None else f"{path_name} ({object_name})"


def _split(names) -> list[str] | None:
    if names is None:
        return None
    if isinstance(names, str):
        names = names.split(",")
    result = [str(name).strip() for name in names if str(name).strip()]
    if not result:
        raise ValueError(f"expected at least one name, got {names!r}")
    return result


def check_object_name(name: str) -> str:
    """``name`` if it is a simulated object, else ValueError listing the known ones."""
    from ijpf_drake.sim.objects import OBJECT_NAMES

    known = list(OBJECT_NAMES)
    if name not in known:
        raise ValueError(f"unknown object {name!r}; expected one of {known!r}")
    return name


def check_path_name(name: str) -> str:
    """``name`` if :func:`ijpf_drake.core.paths.make_path` knows it, else ValueError."""
    from ijpf_drake.core.paths import make_path

    make_path(name)  # raises ValueError naming the path
    return name


def resolve_pairs(objects=None, paths=None, *, cross: bool = False) -> list[tuple[str, str]]:
    """The ``(object, path)`` pairs to run.

    ``objects`` and ``paths`` are comma-separated strings or lists of names:

    - neither given: the paper's pairs (:data:`PAPER_PAIRS`);
    - only ``paths``: each path with the paper's object for it
      (:data:`DEFAULT_OBJECT` for a path the paper did not write);
    - only ``objects``: each object with the paper's paths for it
      (``letter_I`` for an object the paper did not write with);
    - both: element by element when the lists have the same length, a list
      of one name goes with every name of the other, and ``cross=True``
      takes every combination.

    A name given twice in one list is refused, except where the lists pair
    element by element (same length, no ``cross``) with different partners:
    what is refused is a pair that would run twice.

    Raises:
        ValueError: an unknown object or path, a pair named twice, or two
            lists of different lengths (both longer than one) without ``cross``.
    """
    objects, paths = _split(objects), _split(paths)
    element_wise = (objects is not None and paths is not None and not cross
                    and len(objects) == len(paths) > 1)
    if not element_wise:
        _refuse_repeats("objects", objects)
        _refuse_repeats("paths", paths)
    if objects is None and paths is None:
        pairs = [(pair.object_name, pair.path_name) for pair in PAPER_PAIRS]
    elif objects is None:
        pairs = []
        for path in paths:
            matches = [pair.object_name for pair in PAPER_PAIRS if pair.path_name == path]
            pairs.append((matches[0] if matches else DEFAULT_OBJECT, path))
    elif paths is None:
        pairs = []
        for name in objects:
            matches = [pair.path_name for pair in PAPER_PAIRS if pair.object_name == name]
            pairs.extend((name, path) for path in (matches or ["letter_I"]))
    elif cross:
        pairs = [(name, path) for name in objects for path in paths]
    elif len(objects) == len(paths):
        pairs = list(zip(objects, paths))
    elif len(objects) == 1:
        pairs = [(objects[0], path) for path in paths]
    elif len(paths) == 1:
        pairs = [(name, paths[0]) for name in objects]
    else:
        raise ValueError(
            f"objects {objects!r} and paths {paths!r} differ in length; give lists of the "
            "same length (paired in order), one name for either, or cross=True (--cross)")
    seen = set()
    for pair in pairs:
        if pair in seen:
            raise ValueError(f"the pair object {pair[0]!r} with path {pair[1]!r} is named twice "
                             f"(objects {objects!r}, paths {paths!r}); name each pair once")
        seen.add(pair)
    for name, path in pairs:
        check_object_name(name)
        check_path_name(path)
    return pairs


def _refuse_repeats(kind: str, names: list[str] | None) -> None:
    for index, name in enumerate(names or ()):
        if name in names[:index]:
            raise ValueError(f"{kind}: {name!r} is named twice in {names!r}; name each once")


def resolve_seeds(seeds) -> list[int]:
    """``seeds``: an int K (seeds 0..K-1) or a sequence of seeds (ints >= 0, each once)."""
    if isinstance(seeds, bool):
        raise ValueError(f"seeds must be a count or a list of seeds, got {seeds!r}")
    if isinstance(seeds, (int, np.integer)):
        if seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {seeds!r}")
        return list(range(int(seeds)))
    result = [int(seed) for seed in seeds]
    if not result or any(seed < 0 for seed in result) or any(
            float(seed) != float(given) for seed, given in zip(result, seeds)):
        raise ValueError(f"seeds must be non-negative integers, got {seeds!r}")
    repeated = sorted({seed for index, seed in enumerate(result) if seed in result[:index]})
    if repeated:
        raise ValueError(f"seeds {repeated!r} are named twice in {result!r}; name each once")
    return result


def base_scenario_name(path_name: str, scenario_file) -> str:
    """The scenario of ``scenario_file`` that a run of ``path_name`` starts from.

    The paper's scenario of that path where the file has it (it holds the
    path's size and spacing), else :data:`DEFAULT_BASE_SCENARIO` where the file
    has that, else the file's first scenario.
    """
    from ijpf_drake.scenario import scenario_names

    names = scenario_names(scenario_file)
    for pair in PAPER_PAIRS:
        if pair.path_name == path_name and pair.scenario_name in names:
            return pair.scenario_name
    return DEFAULT_BASE_SCENARIO if DEFAULT_BASE_SCENARIO in names else names[0]


def build_scenario(*, object_name: str, path_name: str, seed: int, scenario_file=None,
                   scenario_text: str = "{}", overrides: dict | None = None,
                   late_overrides: dict | None = None):
    """The :class:`~ijpf_drake.scenario.Scenario` of one run.

    Layers, each on top of the one before: the scenario
    :func:`base_scenario_name` picks from ``scenario_file`` (default
    :data:`SIMULATION_SCENARIOS`); ``random_seed = seed``, the object and the
    path name; ``overrides`` (a dict in the YAML schema, what the experiment
    itself changes, e.g. the estimator); ``scenario_text`` (the user's YAML
    overrides, e.g. ``"{filter: {n_particles: 2000}}"``); ``late_overrides``
    (what the experiment must set whatever the user asked, e.g. the prior of a
    frozen estimate).
    """
    from ijpf_drake.scenario import ApplyScenarioOverrides, LoadScenario

    scenario_file = SIMULATION_SCENARIOS if scenario_file is None else Path(scenario_file)
    base = base_scenario_name(path_name, scenario_file)
    # JSON is YAML: a quoted name survives characters such as the ':' of "text:ICRA".
    # An untagged station mapping is a !SimulationStation, merged into the base's.
    own = {"random_seed": int(seed), "station": {"object_name": object_name},
           "path": {"name": path_name}}
    scenario = LoadScenario(filename=scenario_file, scenario_name=base,
                            scenario_text=json.dumps(own))
    for text in (json.dumps(overrides) if overrides else None, scenario_text,
                 json.dumps(late_overrides) if late_overrides else None):
        if text and text.strip() not in ("", "{}"):
            scenario = ApplyScenarioOverrides(scenario, text)
    return scenario


def run_name(object_name: str, path_name: str, seed: int, suffix: str = "") -> str:
    """A folder name for one run: ``<object>__<path>__s<seed>[__suffix]`` (safe characters)."""
    text = f"{object_name}__{path_name}__s{seed}" + (f"__{suffix}" if suffix else "")
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in text)


def default_workers(n_jobs: int) -> int:
    """One worker per local core, no more than there are jobs."""
    return max(1, min(os.cpu_count() or 1, n_jobs))


def _die_with_parent() -> None:
    """On Linux, has the kernel send this process SIGTERM when its parent dies.

    A run that is killed (SIGTERM, SIGKILL, a closed terminal) then takes its
    workers with it instead of leaving them to finish their simulations.
    """
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    libc = ctypes.CDLL(None, use_errno=True)
    pr_set_pdeathsig = 1
    if libc.prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0) != 0:
        return  # not fatal: the worker still runs, it just outlives a killed parent
    if os.getppid() == 1:  # the parent died before the call
        os._exit(1)


def _initialise_worker(numba_threads: int) -> None:
    """Keeps a worker's numba pool to its share of the cores; dies with its parent."""
    _die_with_parent()
    try:
        import numba

        numba.set_num_threads(max(1, min(numba_threads, numba.config.NUMBA_NUM_THREADS)))
    except ImportError:
        pass


def _stop_workers(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """Cancels the jobs not yet started and terminates the running ones."""
    pool.shutdown(wait=False, cancel_futures=True)
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()


def run_jobs(function: Callable, jobs: Sequence, *, workers: int | None = None,
             progress: bool = True, description: str = "runs", executor=None,
             resume_dir=None) -> list:
    """``[function(job) for job in jobs]``, over ``workers`` processes, in job order.

    ``workers=None`` uses :func:`default_workers`; ``workers=1`` runs in this
    process (no pool). Worker processes are spawned (not forked: Drake and
    numba's thread pool do not survive a fork) and each gets
    ``cpu_count // workers`` numba threads. ``function`` must be a module-level
    function and the jobs picklable. A progress bar (tqdm, on stderr) counts
    finished jobs. An exception here (a job's, or Ctrl-C) cancels the jobs not
    yet started; on Linux the workers also die when this process is killed.

    ``executor`` (e.g. a Dask cluster's, :func:`ijpf_drake.cluster.open_executor`)
    runs the jobs instead of the local pool (``workers`` is then unused). A
    job with a ``run_dir`` (a dataclass field) writes it on the worker into a
    temporary folder; its files come back with the result and are written
    here under ``run_dir`` (and the result's strings that name the temporary
    folder name ``run_dir`` again), so the workers need no shared disk. A job
    that raises stops the run with a :class:`~ijpf_drake.cluster.ChunkFailed`
    naming the job (after the cluster's retries).

    ``resume_dir``: each finished job's result is kept there (a pickle named
    by the job's index and a hash of ``function`` and the job), and a job
    whose result is there is not run again: an interrupted run, started
    again with the same jobs, runs only those it had not finished. The
    caller removes the folder once its outputs are written.
    """
    from tqdm import tqdm

    from ijpf_drake.cluster import chunk_failure

    jobs = list(jobs)
    if workers is None:
        workers = default_workers(len(jobs))
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    results: list = [None] * len(jobs)
    keys = [_job_key(function, job) for job in jobs]
    pending = list(range(len(jobs)))
    if resume_dir is not None:
        resume_dir = Path(resume_dir)
        resume_dir.mkdir(parents=True, exist_ok=True)
        pending = []
        for index, key in enumerate(keys):
            found, value = _load_result(resume_dir, index, key)
            if found:
                results[index] = value
            else:
                pending.append(index)
        if progress and len(pending) < len(jobs):
            print(f"{description}: {len(jobs) - len(pending)} of {len(jobs)} jobs resumed "
                  f"from {resume_dir} (delete it to run them again)", file=sys.stderr)

    def finish(index: int, value) -> None:
        results[index] = value
        if resume_dir is not None:
            _save_result(resume_dir, index, keys[index], value)
        bar.update(1)

    with tqdm(total=len(jobs), initial=len(jobs) - len(pending), desc=description, unit="run",
              disable=not progress, file=sys.stderr) as bar:
        if executor is not None:
            futures = {executor.submit(_run_shipping_files, function, jobs[index]): index
                       for index in pending}
            try:
                for future in concurrent.futures.as_completed(futures):
                    index = futures[future]
                    try:
                        value, files = future.result()
                    except Exception as error:
                        raise chunk_failure(f"{description} job {index} ({jobs[index]!r})",
                                            error, executor) from error
                    _write_files(jobs[index], files)
                    finish(index, value)
            except BaseException:
                for future in futures:
                    future.cancel()
                raise
            return results
        if workers == 1 or len(pending) <= 1:
            for index in pending:
                finish(index, function(jobs[index]))
            return results
        threads = max(1, (os.cpu_count() or 1) // workers)
        with concurrent.futures.ProcessPoolExecutor(
                max_workers=int(min(workers, len(pending))),
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_initialise_worker, initargs=(threads,)) as pool:
            futures = {pool.submit(function, jobs[index]): index for index in pending}
            try:
                for future in concurrent.futures.as_completed(futures):
                    finish(futures[future], future.result())
            except BaseException:
                _stop_workers(pool)
                raise
    return results


def remove_resume_dir(resume_dir) -> None:
    """Removes a :func:`run_jobs` ``resume_dir`` (None: nothing) once the outputs are written."""
    import shutil

    if resume_dir is not None:
        shutil.rmtree(resume_dir, ignore_errors=True)


def _job_key(function: Callable, job) -> str:
    """A hash of the function's name and the job (what a kept result must match)."""
    import hashlib
    import pickle

    name = f"{function.__module__}.{function.__qualname__}"
    return hashlib.sha256(pickle.dumps((name, repr(job)))).hexdigest()[:16]


def _result_path(resume_dir: Path, index: int, key: str) -> Path:
    return resume_dir / f"job_{index:05d}_{key}.pkl"


def _save_result(resume_dir: Path, index: int, key: str, value) -> None:
    """One job's result, atomically (a temporary file, then a rename)."""
    import pickle

    path = _result_path(resume_dir, index, key)
    temporary = path.with_suffix(".partial")
    with open(temporary, "wb") as handle:
        pickle.dump(value, handle, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(temporary, path)


def _load_result(resume_dir: Path, index: int, key: str) -> tuple[bool, object]:
    import pickle

    path = _result_path(resume_dir, index, key)
    if not path.exists():
        return False, None
    try:
        with open(path, "rb") as handle:
            return True, pickle.load(handle)
    except (OSError, EOFError, pickle.UnpicklingError):
        return False, None


def _run_shipping_files(function: Callable, job):
    """On a worker: ``function(job)`` with the job's ``run_dir`` in a temporary
    folder; returns ``(result, {relative path: bytes})`` (see :func:`run_jobs`)."""
    import shutil
    import tempfile

    run_dir = getattr(job, "run_dir", None) if dataclasses.is_dataclass(job) else None
    if run_dir is None:
        return function(job), {}
    temporary = Path(tempfile.mkdtemp(prefix="ijpf_job_"))
    try:
        value = function(dataclasses.replace(job, run_dir=str(temporary)))
        files = {str(path.relative_to(temporary)): path.read_bytes()
                 for path in sorted(temporary.rglob("*")) if path.is_file()}
    finally:
        shutil.rmtree(temporary, ignore_errors=True)
    return _renamed(value, str(temporary), str(run_dir)), files


def _renamed(value, old: str, new: str):
    """``value`` with every string that is ``old`` or starts with ``old/`` renamed to ``new``."""
    if isinstance(value, str):
        if value == old or value.startswith(old + os.sep):
            return new + value[len(old):]
        return value
    if isinstance(value, dict):
        return {key: _renamed(item, old, new) for key, item in value.items()}
    if isinstance(value, list):
        return [_renamed(item, old, new) for item in value]
    if isinstance(value, tuple) and not hasattr(value, "_fields"):
        return tuple(_renamed(item, old, new) for item in value)
    return value


def _write_files(job, files: dict) -> None:
    """Writes the files a worker sent back under the job's ``run_dir``."""
    if not files:
        return
    root = Path(job.run_dir)
    for relative, data in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def format_pm(mean, std, digits: int = 3) -> str:
    """``"mean +/- std"`` with ``digits`` decimals (``"n/a"`` for a non-finite mean)."""
    if mean is None or not np.isfinite(mean):
        return "n/a"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def mean_std_or_nan(values) -> tuple[float, float]:
    """Mean and population std of a flat list of numbers (NaN, NaN for none)."""
    array = np.asarray([v for v in values if v is not None], dtype=float)
    array = array[np.isfinite(array)]
    if array.size == 0:
        return float("nan"), float("nan")
    return float(array.mean()), float(array.std())


def markdown_table(header: Sequence[str], rows: Iterable[Sequence]) -> str:
    """A GitHub Markdown table."""
    lines = ["| " + " | ".join(str(cell) for cell in header) + " |",
             "|" + "|".join(" --- " for _ in header) + "|"]
    lines.extend("| " + " | ".join(str(cell) for cell in row) + " |" for row in rows)
    return "\n".join(lines)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence]) -> None:
    """Writes one CSV file (numbers as Python writes them)."""
    with open(path, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        writer.writerows(rows)


def write_json(path: Path, value) -> None:
    """Writes ``value`` as indented strict JSON (:func:`ijpf_drake.core.records.dumps_strict`:
    ``null``, never ``NaN``)."""
    Path(path).write_text(records.dumps_strict(value, indent=2))


def invoked_command() -> str:
    """The command line of this process as ``ijpf ...``, for the tables it writes."""
    import shlex

    return "ijpf " + shlex.join(sys.argv[1:])


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only, no screen)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: Which two camera axes a path plane draws (as in :mod:`ijpf_drake.core.paths`).
PLANE_AXES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def draw_path(axes, goal_mm: np.ndarray, actual_mm: Sequence[np.ndarray], *, plane: str,
              title: str = "") -> None:
    """Goal path (red) and the POM's paths (green, one per run), in the path plane, mm.

    The axes are centred on the goal's first waypoint, so panels of
    different grasps compare.
    """
    first, second = PLANE_AXES[plane]
    origin = goal_mm[0] if len(goal_mm) else np.zeros(3)
    alpha = 1.0 if len(actual_mm) <= 1 else max(0.25, 1.0 / len(actual_mm) ** 0.5)
    for index, actual in enumerate(actual_mm):
        if len(actual):
            axes.plot(actual[:, first] - origin[first], actual[:, second] - origin[second],
                      "-", color="tab:green", linewidth=1.0, alpha=alpha,
                      label="POM" if index == 0 else None)
    if len(goal_mm):
        axes.plot(goal_mm[:, first] - origin[first], goal_mm[:, second] - origin[second],
                  ".-", color="tab:red", linewidth=1.0, markersize=3, label="goal")
    if plane == "xy" and not axes.yaxis_inverted():
        axes.invert_yaxis()  # image y points down: the path as the camera sees it
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_xlabel(f"{'xyz'[first]} (mm)")
    axes.set_ylabel(f"{'xyz'[second]} (mm)")
    axes.set_title(title, fontsize=9)
