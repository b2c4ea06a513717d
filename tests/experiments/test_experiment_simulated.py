"""Reduced writing and convergence experiments on the simulated Model O.

One object (the yellow cylinder, the main job's), a short letter I, one
seed, 2,000 particles, in this process (``workers=1``: the settled grasp is
acquired once and cached). Where the default prior (``models/priors/model_o_position.npz``) is
not there, the test makes one around the plant's own central-difference
inverse Jacobian of this grasp (mean 20 % off, std covering it). Each runs
through its command (``ijpf experiment ...``), which also writes its results
page; the library function's return value is kept for the checks.
"""

import functools
import json
import math

import numpy as np
import pytest

from ijpf_drake.cli import main
from ijpf_drake.core.prior import InverseJacobianPrior, PriorMetadata
from ijpf_drake.diagram import ResolvePath
from ijpf_drake.experiments import common, convergence, writing
from ijpf_drake.experiments.convergence import true_inverse_jacobian
from ijpf_drake.experiments.writing import format_tables
from ijpf_drake.scenario import Scenario

OBJECT, PATH, SEED = "yellow_cylinder", "letter_I", 0
# The paper's 1 mm waypoint tolerance: 2,000 particles identify less closely
# than the default 10,000, for which the scenarios use 0.3 mm. The classic
# filter on the paper's walk of moves, 10 samples a pose, identifies in a few
# simulated seconds (the default tempered filter's returning moves of 30
# samples take about 15).
REDUCED = ("{filter: {variant: classic, n_particles: 2000}, exploration: {max_iterations: 12, "
           "pattern: walk, average_samples: 10}, path: {size: 0.004}, "
           "controller: {tolerance: 0.001}}")


def _with_duration(scenario_text: str, duration: float) -> str:
    return scenario_text[:-1] + f", duration: {duration!r}}}"


@pytest.fixture(scope="module")
def scenario_text(tmp_path_factory) -> str:
    try:
        ResolvePath(Scenario().prior_file)
        return REDUCED
    except FileNotFoundError:
        pass
    scenario = common.build_scenario(object_name=OBJECT, path_name=PATH, seed=SEED)
    truth = true_inverse_jacobian(scenario).inverse_jacobian
    signs = np.where(np.random.default_rng(0).random(truth.shape) < 0.5, -1.0, 1.0)
    mean = truth * (1.0 + 0.2 * signs)
    std = 0.3 * np.abs(truth) + 0.05 * np.abs(truth).max()
    path = tmp_path_factory.mktemp("prior") / "prior.npz"
    InverseJacobianPrior(mean=mean, std=std, metadata=PriorMetadata(
        hand="yale_model_o", task_space="position", units="rad/m", n_samples=0,
        perturbation_rad=0.01, method="test: the grasp's central differences, 20 % off")
    ).save(path)
    return REDUCED[:-1] + f", prior_file: {path}}}"


def _finite(values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _strict(path):
    """The JSON file ``path``, which must be strict (no NaN or Infinity)."""
    return json.loads(path.read_text(),
                      parse_constant=lambda c: pytest.fail(f"{path.name} is not strict: {c}"))


def _run_command(monkeypatch, module, function: str, argv: list[str]):
    """Runs ``ijpf ARGV`` (exit 0) and returns what the library's ``function`` returned."""
    returned = []
    original = getattr(module, function)

    def spy(**options):
        returned.append(original(**options))
        return returned[-1]

    monkeypatch.setattr(module, function, spy)
    assert main(argv) == 0
    (results,) = returned
    return results


def test_reduced_writing_follows_the_path(tmp_path, scenario_text, monkeypatch, capsys):
    out, page = tmp_path / "out", tmp_path / "results" / "writing.md"
    results = _run_command(monkeypatch, writing, "run_writing", [
        "experiment", "writing", "--objects", OBJECT, "--paths", PATH, "--seeds", "1",
        "--out", str(out), "--workers", "1", "--no_progress", "--report", str(page),
        "--scenario_text", _with_duration(scenario_text, 20.0)])
    tmp_path = out
    (record,) = _strict(tmp_path / "summary.json")
    assert record["error"] is None, record.get("traceback")
    assert "fault" in record and record["fault"] is None  # the run's summary.json "fault"
    assert (record["object"], record["path"], record["seed"]) == (OBJECT, PATH, SEED)
    assert record["converged"] and 1 <= record["iterations"] <= 40
    assert record["waypoints_total"] >= 4
    assert record["completed"] and record["waypoints_reached"] == record["waypoints_total"]
    assert record["stop_reason"] is None
    assert _finite(record["step_error_mm_mean"]) and _finite(record["step_error_mm_std"])
    # Each step starts up to a waypoint spacing (2 mm) from its target.
    assert all(0.0 <= value < 2.0 for value in record["step_error_mm_mean"])
    assert 0.0 < record["waypoint_error_mm_mean"] < 1.0  # reached means within 1 mm
    run = results.runs[0]
    # The POM path during control stays near the goal path (mm; control starts
    # at the centre of the path, which lies up to half its width from it).
    goal, actual = run["goal_mm"], run["actual_mm"]
    distance = np.min(np.linalg.norm(actual[:, None, :] - goal[None, :, :], axis=2), axis=1)
    assert len(actual) > 10 and float(np.max(distance)) < 3.0
    stats = results.aggregate
    assert stats["pairs"][0]["control_steps"] == len(run["step_errors_mm"]) > 0
    # Table II is of the path: the steps to its first waypoint are the approach (the 4 mm
    # I centred on where control starts: 2 mm away), counted apart.
    assert record["approach_steps"] >= 1
    assert stats["pairs"][0]["approach_steps"] == record["approach_steps"]
    assert record["control_steps"] >= len(run["step_errors_mm"]) + record["approach_steps"]
    assert record["path_size_mm"] == pytest.approx(4.0) and record["path_fitted"] is False
    assert record["path_extent_mm"][1] == pytest.approx(4.0)
    assert stats["pairs"][0]["path_as_run"]["extent_mm"] == record["path_extent_mm"]
    assert stats["icra"]["waypoints"] == record["waypoints_reached"]
    assert stats["icra"]["waypoints_total"] == record["waypoints_total"]
    tables = (tmp_path / "tables.md").read_text()
    assert "Table II" in tables and "0.453 ± 0.242" in tables and "5.43 ± 2.77" in tables
    # One run: its iterations are the range and the 95th percentile.
    assert stats["iterations"]["p95"] == record["iterations"]
    assert (f"{record['iterations']}–{record['iterations']}, 95th percentile "
            f"{record['iterations']:.1f}") in tables
    assert "## The paths as they ran" in tables and "| as asked |" in tables
    # No relaxed tolerance by default; the tables say when waypoints were relaxed.
    assert stats["waypoints_relaxed"] == record["waypoints_relaxed"] == 0
    assert "relaxed" not in tables
    relaxed = format_tables({**stats, "waypoints_relaxed": 3}, command="c", seeds=[SEED])
    assert "3 waypoints were reached only within the relaxed tolerance" in relaxed
    for name in ("runs.csv", "steps.csv", "waypoints.csv", "aggregate.json",
                 "figures/writing.png",
                 f"figures/{common.run_name(OBJECT, PATH, SEED)}.png",
                 f"runs/{common.run_name(OBJECT, PATH, SEED)}/summary.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    _strict(tmp_path / "aggregate.json")
    # The results page: title, conditions, the tables, the figure beside it.
    text = page.read_text()
    assert text.startswith(f"# {writing.TITLE}\n")
    assert "| hand parameters | sha256 `" in text and "| Drake |" in text
    assert results.body in text and "Table II" in text and "Command: `" not in text
    assert "![" in text and "(figures/writing/writing.png)" in text
    assert (page.parent / "figures" / "writing" / "writing.png").stat().st_size > 0
    assert "figures in" in capsys.readouterr().err


def test_reduced_convergence_compares_on_identical_data(tmp_path, scenario_text, monkeypatch,
                                                        capsys):
    out, page = tmp_path / "out", tmp_path / "results" / "convergence.md"
    # A list of seeds (one seed: "0,"), no figures.
    monkeypatch.setattr(convergence, "run_convergence", functools.partial(
        convergence.run_convergence, checkpoints=(1, 3, 5)))
    results = _run_command(monkeypatch, convergence, "run_convergence", [
        "experiment", "convergence", "--objects", OBJECT, "--paths", PATH, "--seeds", f"{SEED},",
        "--out", str(out), "--workers", "1", "--estimators", "particle_filter,broyden",
        "--record_moves", "5", "--no_progress", "--no_figures", "--report", str(page),
        "--scenario_text", _with_duration(scenario_text, 8.0)])
    tmp_path = out
    (grasp,) = _strict(tmp_path / "grasps.json")
    assert grasp["error"] is None
    jacobian = np.array(grasp["jacobian"])
    assert jacobian.shape == (3, 3) and np.all(np.isfinite(jacobian))
    assert 1.0 <= grasp["condition_number"] < 1e4
    assert np.array(grasp["moves"]).shape == (5, 3)
    records = _strict(tmp_path / "summary.json")
    assert [r["estimator"] for r in records] == ["particle_filter", "broyden"]
    for record in records:
        assert record["error"] is None, record.get("traceback")
        assert record["seed"] == SEED
        curve = record["relative_error_curve"]
        assert len(curve) == 6 and _finite(curve) and _finite(record["motion_error_curve"])
        # Every closed-loop run explored exactly as the recording did, up to its convergence.
        assert record["exploration_matches_recording"] is True
    particle_filter = records[0]
    # Not asserted: that the filter converges within this reduced run's 8 s and
    # 5 recorded moves (the writing test above checks a converged run).
    # The offline replay reproduces the closed-loop filter: same data, same seed.
    if particle_filter["iterations"] <= 5:
        assert particle_filter["replay_matches_closed_loop"] is True
    assert math.isfinite(particle_filter["relative_error_final"])
    tables = (tmp_path / "tables.md").read_text()
    assert "particle filter (paper)" in tables and "Broyden" in tables
    for name in ("curves.csv", "runs.csv", "aggregate.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert len(results.records) == 2
    # --no_figures: no figures, none claimed, none on the page.
    assert not (tmp_path / "figures").exists() and results.figures == []
    assert "figures" not in capsys.readouterr().err
    text = page.read_text()
    assert text.startswith(f"# {convergence.TITLE}\n") and "## Figures" not in text
    assert "| commit |" in text and "Broyden" in text and "seed 0" in text
