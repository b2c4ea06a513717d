"""The paper's Table III: particle-filter iterations per second, CPU and GPU.

``ijpf experiment frequency`` (``--help`` lists the options)::

    ijpf experiment frequency --out out/frequency                      # the paper's protocol
    ijpf experiment frequency --implementations numba,numpy,torch-cuda --repeats 20

or from Python::

    from ijpf_drake.experiments import run_frequency
    results = run_frequency(out="out/frequency")
    print(results.tables)

The protocol is the paper's (Section IV-E): the motor moves and POM changes
are precomputed (a synthetic grasp of :mod:`ijpf_drake.core.synthetic`, the
moves of :func:`~ijpf_drake.core.synthetic.make_move_sequence`), the clock
starts before the initial particles are drawn and stops when ``iterations``
updates are done (10,000), the frequency is iterations over that time, and
the mean ± std is over ``repeats`` runs (20) of ``particles`` particles
(10,000). Each repetition draws its particles with seed ``seed + r``.

Implementations (``implementations``):

``numba``
    :class:`~ijpf_drake.core.particle_filter.InverseJacobianParticleFilter`,
    the project's CPU filter (fused numba kernels, float32 particles, all
    cores) with ``weighting="joint"``, Algorithm 1 as the paper times it and
    as the GPU row runs it, timed by :func:`ijpf_drake.experiments.bench_filter.time_fast`
    (the function of ``ijpf bench filter``); the kernels are compiled before
    the first timed run.
``numpy``
    the same filter on its plain NumPy backend (float64), single-threaded
    apart from NumPy's own BLAS.
``torch-cuda``
    the same filter and options on its torch backend
    (``backend="torch", device="cuda"``: every array on the GPU, float32
    particles, float64 weights, the update compiled and captured as a CUDA
    graph), timed by the same function. Each update reads its statistics
    back to the host, as a filter that must report convergence does, so the
    clock stops with the GPU done. Where PyTorch is not installed or sees no
    CUDA device, the table says "no GPU" and why; no number is made up.
``torch-cpu``
    the torch backend on the CPU (``device="cpu"``, plain eager torch; for
    checking the code path on a machine without a GPU).

The repetitions run one after the other, never in parallel: they are timings
(the numba filter already uses every core). The CPU load average before and
after is recorded next to the numbers, since other work on the machine slows
them down.

What ``out`` receives: ``summary.json`` (one record per implementation:
``implementation``, ``device``, ``available``, ``reason``, ``hz_mean``,
``hz_std``, ``hz``, the per-repetition list, ``seconds``, ``particles``,
``iterations``, ``repeats``, ``threads``, ``load_average``), ``timings.csv``
(one row per repetition), ``tables.md`` (Table III next to the paper's) and
``figures/frequency.png``.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import sys
from pathlib import Path

import numpy as np

from ijpf_drake.experiments import common

#: Implementations that :func:`run_frequency` knows (module docstring).
IMPLEMENTATIONS = ("numba", "numpy", "torch-cuda", "torch-cpu")

#: Table III of the paper: (row, mean Hz, std Hz or None).
PAPER_TABLE3 = (
    ("Inverse Jacobian CPU (i7-11700)", 74.92, 2.76),
    ("Inverse Jacobian GPU (RTX 3060)", 932.64, 8.43),
    ("VLR Particle Filter CPU [17], [18] (Threadripper 1950X)", 0.1666, None),
)

_LABELS = {"numba": "Inverse Jacobian CPU (numba, float32)",
           "numpy": "Inverse Jacobian CPU (NumPy, float64)",
           "torch-cuda": "Inverse Jacobian GPU (PyTorch CUDA, float32)",
           "torch-cpu": "Inverse Jacobian CPU (PyTorch, float32)"}


def _torch_status(device: str) -> tuple[bool, str]:
    """Whether ``device`` ("cuda" or "cpu") can run the torch filter, and why not."""
    try:
        import torch
    except ImportError:
        return False, "no GPU: PyTorch is not installed (pip install -e '.[gpu]')"
    if device == "cuda" and not torch.cuda.is_available():
        return False, f"no GPU: PyTorch {torch.__version__} sees no CUDA device"
    return True, ""


def _time_one(implementation: str, problem, moves, *, n_particles: int, seed: int) -> float:
    from ijpf_drake.experiments.bench_filter import time_fast

    if implementation == "numba":
        return time_fast(problem, moves, n_particles=n_particles, dtype=np.float32,
                         backend="numba", seed=seed, weighting="joint")
    if implementation == "numpy":
        return time_fast(problem, moves, n_particles=n_particles, dtype=np.float64,
                         backend="numpy", seed=seed, weighting="joint")
    return time_fast(problem, moves, n_particles=n_particles, dtype=np.float32,
                     backend="torch", seed=seed, weighting="joint",
                     device="cuda" if implementation == "torch-cuda" else "cpu")


def _device_name(implementation: str) -> str:
    if implementation == "torch-cuda":
        import torch

        return torch.cuda.get_device_name(0)
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{name}, {os.cpu_count()} logical cores"


def _threads(implementation: str) -> int | None:
    if implementation == "numba":
        import numba

        return int(numba.get_num_threads())
    if implementation.startswith("torch"):
        import torch

        return int(torch.get_num_threads()) if implementation == "torch-cpu" else None
    return 1


@dataclasses.dataclass
class FrequencyResults:
    """What :func:`run_frequency` returns: ``records`` (``summary.json``), ``tables``, ``out``."""

    records: list[dict]
    tables: str
    out: Path | None


#: The title of ``tables.md`` and of the results page.
TITLE = "Table III: particle-filter frequency"


def format_tables(records: list[dict], *, command: str | None) -> str:
    """The Markdown of ``tables.md``: Table III, ours next to the paper's;
    ``command=None``: without the title and the command line (a results page has both)."""
    first = next((r for r in records if r["available"]), records[0])
    lines = [] if command is None else [f"# {TITLE}", "", f"Command: `{command}`", ""]
    lines += [f"Protocol: {first['particles']:,} particles, clock from before the initial "
             f"particles are drawn to {first['iterations']:,} iterations, {first['repeats']} "
             "repetitions, mean ± std of iterations / second; precomputed synthetic moves "
             "(task space position, 3 motors). Load average (1 min) before / after each "
             "implementation in the last column: other work on the machine lowers the numbers.",
             ""]
    rows = []
    for record in records:
        if record["available"]:
            hz = common.format_pm(record["hz_mean"], record["hz_std"], 2)
            spread = (f"{np.median(record['hz']):.1f} [{min(record['hz']):.1f}, "
                      f"{max(record['hz']):.1f}]")
            load = " / ".join(f"{v:.2f}" for v in record["load_average"])
        else:
            hz, spread, load = record["reason"], "—", "—"
        threads = "—" if record["threads"] is None else record["threads"]
        rows.append([_LABELS[record["implementation"]] + " (ours)", record["device"] or "—",
                     threads, hz, spread, load])
    for label, mean, std in PAPER_TABLE3:
        rows.append([label + " (paper)", "—", "—",
                     f"{mean:.2f} ± {std:.2f}" if std is not None else f"~{mean}", "—", "—"])
    lines.append(common.markdown_table(["filter", "device", "threads", "frequency (Hz)",
                                        "median [min, max] (Hz)", "load before / after"],
                                       rows))
    return "\n".join(lines) + "\n"


def run_frequency(*, particles: int = 10_000, iterations: int = 10_000, repeats: int = 20,
                  implementations=("numba", "torch-cuda"), seed: int = 0, out=None,
                  progress: bool = True, figures: bool = True,
                  command: str = "(Python API)") -> FrequencyResults:
    """Times the implementations by the paper's protocol (module docstring), writes ``out``.

    Args:
        particles: N (the paper: 10,000).
        iterations: updates per timed run (the paper: 10,000).
        repeats: timed runs per implementation (the paper: 20).
        implementations: names of :data:`IMPLEMENTATIONS` (list or comma-separated).
        seed: seeds the synthetic grasp, its moves and (``seed + r``) the particles.
        out: output folder (None: write nothing).

    Raises:
        ValueError: a count < 1 or an unknown implementation.
    """
    from tqdm import tqdm

    from ijpf_drake.core.synthetic import make_move_sequence, make_problem

    if isinstance(implementations, str):
        implementations = [name.strip() for name in implementations.split(",") if name.strip()]
    unknown = [name for name in implementations if name not in IMPLEMENTATIONS]
    if unknown or not implementations:
        raise ValueError(f"unknown implementations {unknown or implementations!r}; expected "
                         f"names of {list(IMPLEMENTATIONS)!r}")
    for name, value in (("particles", particles), ("iterations", iterations),
                        ("repeats", repeats)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    rng = np.random.default_rng(seed)
    problem = make_problem(task_space="position", rng=rng)
    moves = make_move_sequence(problem, iterations, rng)
    warm_moves = (moves[0][:3], moves[1][:3])
    records = []
    available = {name: (_torch_status("cuda" if name == "torch-cuda" else "cpu")
                        if name.startswith("torch") else (True, ""))
                 for name in implementations}
    total = sum(repeats for name in implementations if available[name][0])
    with tqdm(total=total, desc="frequency", unit="run", disable=not progress,
              file=sys.stderr) as bar:
        for name in implementations:
            ok, reason = available[name]
            record = {"implementation": name, "label": _LABELS[name], "available": ok,
                      "reason": reason, "particles": int(particles),
                      "iterations": int(iterations), "repeats": int(repeats), "seed": seed,
                      "device": None, "threads": None, "hz": [], "seconds": [],
                      "hz_mean": None, "hz_std": None, "load_average": None}
            if ok:
                # Compile the numba kernels, and the torch step at the timed N (a CUDA
                # graph per filter is captured in its first update), outside every
                # timed run.
                _time_one(name, problem, warm_moves, seed=seed,
                          n_particles=particles if name.startswith("torch")
                          else min(particles, 1000))
                load_before = os.getloadavg()[0]
                seconds = []
                for r in range(repeats):
                    seconds.append(_time_one(name, problem, moves, n_particles=particles,
                                             seed=seed + r))
                    bar.update(1)
                hz = [iterations / s for s in seconds]
                record.update(device=_device_name(name), threads=_threads(name),
                              seconds=seconds, hz=hz, hz_mean=float(np.mean(hz)),
                              hz_std=float(np.std(hz)),
                              load_average=[load_before, os.getloadavg()[0]])
            records.append(record)
    tables = format_tables(records, command=command)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        common.write_json(out / "summary.json", records)
        common.write_csv(out / "timings.csv", ["implementation", "repeat", "seconds", "hz"],
                         ([r["implementation"], k, s, h] for r in records
                          for k, (s, h) in enumerate(zip(r["seconds"], r["hz"]))))
        (out / "tables.md").write_text(tables)
        if figures:
            _plot(records, out / "figures" / "frequency.png")
    return FrequencyResults(records=records, tables=tables, out=out)


def _plot(records: list[dict], filename: Path) -> None:
    plt = common.pyplot()
    filename.parent.mkdir(parents=True, exist_ok=True)
    labels = [f"{_LABELS[r['implementation']]}\n(ours)" for r in records if r["available"]]
    labels += [f"{label}\n(paper)" for label, _, _ in PAPER_TABLE3]
    means = [r["hz_mean"] for r in records if r["available"]] + [m for _, m, _ in PAPER_TABLE3]
    stds = [r["hz_std"] for r in records if r["available"]] + [s or 0.0 for _, _, s in
                                                              PAPER_TABLE3]
    colours = ["tab:green"] * (len(labels) - len(PAPER_TABLE3)) + ["tab:grey"] * len(
        PAPER_TABLE3)
    figure, axis = plt.subplots(figsize=(8, 0.6 * len(labels) + 1.5))
    axis.barh(range(len(labels)), means, xerr=stds, color=colours)
    axis.set_yticks(range(len(labels)), labels, fontsize=7)
    axis.set_xscale("log")
    particles = records[0]["particles"]
    axis.set_xlabel(f"filter iterations per second (Hz); ours: {particles:,} particles, "
                    "paper: 10,000")
    missing = [r["reason"] for r in records if not r["available"]]
    axis.set_title("Table III" + (f" ({'; '.join(missing)})" if missing else ""), fontsize=8)
    axis.invert_yaxis()
    figure.tight_layout()
    figure.savefig(filename, dpi=130)
    plt.close(figure)
