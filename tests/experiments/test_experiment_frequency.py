"""Table III protocol on a reduced budget, and the PyTorch filter against the NumPy one."""

import json
import math

import numpy as np
import pytest

from ijpf_drake.core.particle_filter import InverseJacobianParticleFilter
from ijpf_drake.core.synthetic import make_move_sequence, make_problem
from ijpf_drake.experiments import run_frequency
from ijpf_drake.experiments.frequency import TorchParticleFilter


def test_reduced_frequency_writes_sane_results(tmp_path):
    results = run_frequency(particles=500, iterations=40, repeats=2,
                            implementations="numba,numpy,torch-cuda", out=tmp_path,
                            progress=False)
    records = json.loads((tmp_path / "summary.json").read_text())
    assert [r["implementation"] for r in records] == ["numba", "numpy", "torch-cuda"]
    for record in records[:2]:
        assert record["available"]
        assert len(record["hz"]) == 2
        assert all(math.isfinite(hz) and hz > 0 for hz in record["hz"])
        assert record["hz_mean"] == pytest.approx(np.mean(record["hz"]))
    gpu = records[2]
    if not gpu["available"]:  # the table says so instead of a number
        assert gpu["reason"].startswith("no GPU") and gpu["reason"] in results.tables
    assert "74.92 ± 2.76" in results.tables and "932.64 ± 8.43" in results.tables
    for name in ("tables.md", "timings.csv", "figures/frequency.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_frequency_rejects_bad_options():
    with pytest.raises(ValueError, match="quantum"):
        run_frequency(implementations="quantum", out=None, progress=False)
    with pytest.raises(ValueError, match="repeats"):
        run_frequency(repeats=0, out=None, progress=False)


def test_torch_filter_identifies_like_the_numpy_filter():
    pytest.importorskip("torch")
    errors = []
    for seed in range(2):
        rng = np.random.default_rng(seed)
        problem = make_problem(task_space="position", rng=rng)
        u, chi = make_move_sequence(problem, 12, rng)
        torch_filter = TorchParticleFilter(problem.prior, n_particles=2000, device="cpu",
                                           seed=seed)
        numpy_filter = InverseJacobianParticleFilter(
            problem.prior, n_particles=2000, backend="numpy", rng=np.random.default_rng(seed))
        for k in range(12):
            torch_filter.update(u[k], chi[k])
            numpy_filter.update(u[k], chi[k])
        errors.append((problem.relative_error(torch_filter.estimate()),
                       problem.relative_error(numpy_filter.estimate()),
                       problem.relative_error(problem.prior.mean)))
    for torch_error, numpy_error, prior_error in errors:
        assert torch_error < 0.5 * prior_error
        assert torch_error < numpy_error + 0.1


def test_torch_filter_is_deterministic_for_a_seed():
    pytest.importorskip("torch")
    rng = np.random.default_rng(4)
    problem = make_problem(task_space="position", rng=rng)
    u, chi = make_move_sequence(problem, 5, rng)
    estimates = []
    for _ in range(2):
        pf = TorchParticleFilter(problem.prior, n_particles=1000, device="cpu", seed=9)
        for k in range(5):
            pf.update(u[k], chi[k])
        estimates.append(pf.estimate())
    np.testing.assert_array_equal(estimates[0], estimates[1])
