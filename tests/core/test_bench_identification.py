"""ijpf bench identification: the records and their keys, on a few small problems."""

from __future__ import annotations

import functools
import json

import pytest

from ijpf_drake.cli import main
from ijpf_drake.core import synthetic
from ijpf_drake.experiments import bench_identification
from ijpf_drake.experiments.bench_identification import ESTIMATORS, benchmark, make_problems
from tests.experiments.command_input import Refuses

KEYS = {"estimator", "problems", "within_1p5x_exact", "false_convergence_rate",
        "median_moves_to_converge", "min_ess", "particles", "updates_per_s",
        "within_1p5x_exact_forward", "false_convergence_rate_forward", "within_1p5x_own_model",
        "false_convergence_rate_own_model", "runs", "replicates", "within_1p5x_exact_on_average"}


def test_the_problems_are_fixed_by_the_seed_and_alternate_task_spaces():
    first, second = make_problems(4, 3), make_problems(4, 3)
    assert [p.task_space for p in first] == ["position", "pose", "position", "pose"]
    for a, b in zip(first, second):
        assert (a.jacobian == b.jacobian).all()
    assert (make_problems(6, 3)[3].jacobian == first[3].jacobian).all()


def test_the_records_have_every_key_and_the_exact_posterior_is_its_own_limit(monkeypatch):
    # A fifth of the forward references' samples (a pose's default model costs seconds).
    monkeypatch.setattr(bench_identification, "forward_posterior",
                        functools.partial(synthetic.forward_posterior, samples=40_000))
    records = benchmark(problems=4, seed=1, moves=4, max_moves=6, n_particles=400,
                        progress=False)
    assert [r["estimator"] for r in records] == list(ESTIMATORS)
    for record in records:
        assert KEYS <= set(record)
        assert record["problems"] == 4  # every estimator on both task spaces
        assert record["by_task_space"]["pose"]["problems"] == 2
    by_name = {r["estimator"]: r for r in records}
    assert by_name["exact"]["within_1p5x_exact"] == 1.0
    assert by_name["exact"]["false_convergence_rate"] is None
    assert by_name["particle_filter"]["min_ess"] >= 0.5 * 400 * 0.99
    assert by_name["rls"]["min_ess"] is None and by_name["rls"]["particles"] is None
    assert by_name["particle_filter"]["particles"] == 400
    pose = by_name["particle_filter"]["by_task_space"]["pose"]
    assert pose["median_error"] is not None and pose["within_1p5x_exact_forward"] is not None
    assert pose["within_1p5x_own_model"] is not None
    assert by_name["exact_forward"]["by_task_space"]["pose"]["min_ess"] > 200
    # The forward model's exact posterior: judged against the Gaussian one, never itself.
    assert by_name["exact_forward"]["within_1p5x_exact_forward"] is None
    assert by_name["exact_forward"]["min_ess"] > 200
    assert 0.0 <= by_name["particle_filter"]["within_1p5x_exact_forward"] <= 1.0
    assert by_name["rls"]["false_convergence_rate_forward"] is not None
    # Each particle filter is also judged against the exact posterior of its own model.
    assert by_name["exact_default"]["min_ess"] > 20
    for name in ("particle_filter", "tempered_plain"):
        assert 0.0 <= by_name[name]["within_1p5x_own_model"] <= 1.0
    assert by_name["rls"]["within_1p5x_own_model"] is None
    json.dumps(records, allow_nan=False)


def test_replicates_run_more_move_sequences_and_compare_averages():
    names = ("tempered_plain", "rls", "exact")
    one = benchmark(problems=2, seed=2, moves=3, max_moves=4, n_particles=300,
                    estimators=names, progress=False)
    three = benchmark(problems=2, seed=2, moves=3, max_moves=4, n_particles=300,
                      estimators=names, replicates=3, progress=False)
    for single, many in zip(one, three, strict=True):
        assert single["problems"] == many["problems"] == 2
        assert (single["runs"], many["runs"]) == (2, 6)
        assert single["within_1p5x_exact_on_average"] is None
        assert 0.0 <= many["within_1p5x_exact_on_average"] <= 1.0
        assert many["replicates"] == 3
    exact = {r["estimator"]: r for r in three}["exact"]
    assert exact["within_1p5x_exact_on_average"] == 1.0
    table = bench_identification.format_table(three, command=None)
    assert "3 move sequences per problem (6 runs of each estimator)" in table
    with pytest.raises(ValueError, match="replicates must be an integer >= 1"):
        benchmark(problems=1, replicates=0, progress=False)


def test_the_command_prints_json_writes_its_page_and_rejects_bad_options(capsys, tmp_path):
    page = tmp_path / "identification_bench.md"
    assert main(["bench", "identification", "--problems", "2", "--moves", "2",
                 "--max_moves", "3", "--particles", "200", "--estimators", "particle_filter,rls",
                 "--json", "--no_progress", "--report", str(page)]) == 0
    records = json.loads(capsys.readouterr().out,
                         parse_constant=lambda c: pytest.fail(f"not strict: {c}"))
    assert [r["estimator"] for r in records] == ["particle_filter", "rls"]
    text = page.read_text()
    assert text.startswith("# The identification stress benchmark\n")
    assert "| commit |" in text and "| particle_filter | 2 |" in text
    Refuses(["bench", "identification", "--estimators", "magic", "--no_progress"],
            r"unknown estimators \['magic'\]")
    with pytest.raises(ValueError, match="at most max_moves"):
        benchmark(problems=1, moves=5, max_moves=3, progress=False)


def test_an_error_inside_the_benchmark_is_a_fault_not_bad_input(capsys, monkeypatch):
    from ijpf_drake.experiments import bench_identification

    def run_problem(*args, **kwargs):
        raise ValueError("a bug deep inside an estimator")

    monkeypatch.setattr(bench_identification, "run_problem", run_problem)
    assert main(["bench", "identification", "--problems", "1", "--no_progress"]) == 3
    assert capsys.readouterr().err.splitlines()[-1] == (
        "ijpf: fault: ValueError: a bug deep inside an estimator")
    assert main(["bench", "identification", "--problems", "0", "--no_progress"]) == 2
