"""The fits of ``ijpf experiment residuals`` on synthetic moves with known answers (no simulation)."""

import json

import numpy as np
import pytest

from ijpf_drake.experiments import residuals
from ijpf_drake.experiments.convergence import TrueJacobian, error_curves, replay

JACOBIAN = 1e-3 * np.array([[-1.1, 1.1, 0.0], [-3.0, -3.0, 2.9], [-1.05, -1.05, -0.5]])


def _moves(n, rng, amplitude=0.02):
    return rng.uniform(-amplitude, amplitude, size=(n, 3))


def test_axis_statistics_recover_a_known_slope_and_bias():
    rng = np.random.default_rng(0)
    u = _moves(4000, rng)
    slope, bias, noise = np.array([1.7, 1.0, 0.8]), np.array([2e-6, -5e-6, 0.0]), 1e-5
    chi = slope * (u @ JACOBIAN.T) + bias + noise * rng.standard_normal((len(u), 3))
    stats = residuals.axis_statistics(u, chi, JACOBIAN)
    predicted = u @ JACOBIAN.T
    # Standard errors of the slope: noise / (sqrt(n) rms(predicted)); 5 of them.
    tolerance = 5 * noise / (np.sqrt(len(u)) * predicted.std(axis=0))
    assert np.all(np.abs(np.array(stats["slope"]) - slope) < tolerance)
    assert np.all(np.abs(np.array(stats["intercept"]) - bias) < 5 * noise / np.sqrt(len(u)))
    # The residual's mean is the bias plus the slope error times the (zero) mean prediction.
    assert np.all(np.abs(np.array(stats["bias"]) - bias) < 5 * np.array(stats["rms_residual"])
                  / np.sqrt(len(u)))
    # y is predicted exactly up to the noise and the bias.
    assert stats["rms_residual"][1] == pytest.approx(np.hypot(noise, 5e-6), rel=0.05)
    expected = 1.0 / np.sqrt(1.0 + (noise / (slope * predicted.std(axis=0))) ** 2)
    np.testing.assert_allclose(stats["correlation"], expected, atol=0.025)  # 5 standard errors


def test_least_squares_jacobian_is_exact_without_noise_and_scores_zero():
    rng = np.random.default_rng(1)
    u = _moves(12, rng)
    chi = u @ JACOBIAN.T
    np.testing.assert_allclose(residuals.least_squares_jacobian(u, chi), JACOBIAN, atol=1e-15)
    fit = residuals.fit_recording(u, chi, JACOBIAN, size_edges=[0, 0.01, 0.0201])
    assert fit["least_squares_relative_error"] == pytest.approx(0.0, abs=1e-9)
    assert fit["least_squares_motion_error"] == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(fit["axes"]["slope_origin"], 1.0)
    assert np.allclose(fit["lag_gains"]["lag"], 0.0, atol=1e-9)
    with pytest.raises(ValueError, match="at least 3 moves"):
        residuals.least_squares_jacobian(u[:2], chi[:2])


def test_reversal_gains_and_lag_gains_recover_a_synthetic_hysteresis():
    rng = np.random.default_rng(2)
    u = _moves(60, rng)
    reversing = residuals.reversal_mask(u)
    # A move's component that reverses the previous move of its motor lands at 0.6
    # of the Jacobian's prediction, one that continues it at 1.4.
    effective = np.where(reversing, 0.6, 1.4) * u[1:]
    chi = np.vstack([u[:1] @ JACOBIAN.T, effective @ JACOBIAN.T])
    gains = residuals.component_gains(u[1:], chi[1:], JACOBIAN, reversing)
    np.testing.assert_allclose(gains["in"], 0.6, rtol=1e-9)
    np.testing.assert_allclose(gains["out"], 1.4, rtol=1e-9)
    assert gains["count_in"] + gains["count_out"] == u[1:].size
    # chi_k = J u_k + 0.3 J u_(k-1): the lag fit finds 1 and 0.3 exactly.
    lagged = u @ JACOBIAN.T
    lagged[1:] += 0.3 * (u[:-1] @ JACOBIAN.T)
    lag = residuals.lag_gains(u, lagged, JACOBIAN)
    np.testing.assert_allclose(lag["direct"], 1.0, rtol=1e-9)
    np.testing.assert_allclose(lag["lag"], 0.3, rtol=1e-9)


def test_reversal_mask_and_size_bins():
    u = np.array([[0.01, -0.01, 0.0], [0.02, 0.01, 0.01], [-0.005, 0.01, -0.01]])
    np.testing.assert_array_equal(residuals.reversal_mask(u),
                                  [[False, True, False], [True, False, True]])
    rng = np.random.default_rng(3)
    moves = _moves(50, rng)
    chi = 2.0 * moves @ JACOBIAN.T
    bins = residuals.size_bins(moves, chi, JACOBIAN, [0.0, 0.01, 0.015, 0.0201])
    assert sum(b["count"] for b in bins) == 50
    for row in bins:
        if row["count"]:
            np.testing.assert_allclose(row["slope_origin"], 2.0)
    with pytest.raises(ValueError, match="edges must increase"):
        residuals.size_bins(moves, chi, JACOBIAN, [0.01, 0.0])


def test_noise_model_and_bad_values():
    assert residuals.noise_model_std(5e-5, 10) == pytest.approx(5e-5 * np.sqrt(0.2))
    with pytest.raises(ValueError, match="average_samples"):
        residuals.noise_model_std(5e-5, 0)
    with pytest.raises(ValueError, match="position_noise"):
        residuals.noise_model_std(-1.0, 10)
    with pytest.raises(ValueError, match="jacobian"):
        residuals.axis_statistics(np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="moves must be an integer"):
        residuals.run_residuals(moves=2)


def _synthetic_grasp(rng, *, seed, gain):
    u = _moves(20, rng)
    noise = 5e-5 * np.sqrt(0.2)
    truth = TrueJacobian(jacobian=JACOBIAN, inverse_jacobian=np.linalg.pinv(JACOBIAN),
                         motor_goals=np.zeros(3), step=0.00025, settle_time=0.3)
    clean = gain * u @ JACOBIAN.T
    return {"object": "synthetic", "path": "letter_I", "seed": seed, "error": None,
            "protocol": {"amplitude": 0.02, "dwell": 0.25, "average_samples": 10,
                         "position_noise": 5e-5},
            "truths": {"central": truth.as_record(), "central_0.01": truth.as_record(),
                       "secant": TrueJacobian(
                           jacobian=JACOBIAN, inverse_jacobian=np.linalg.pinv(JACOBIAN),
                           motor_goals=np.zeros(3), step=0.02, settle_time=0.25, kind="secant",
                           average_samples=10, return_jacobian=0.9 * JACOBIAN,
                           return_offsets=np.full((3, 2, 3), 1e-6)).as_record()},
            "recordings": {
                "recorded": {"moves": u, "chi_deltas": clean + noise * rng.standard_normal(
                    clean.shape)},
                "noise-free, dwell 0.25 s": {"moves": u, "chi_deltas": clean}}}


def test_tables_from_a_residuals_json(tmp_path):
    rng = np.random.default_rng(4)
    grasps = [_synthetic_grasp(rng, seed=0, gain=1.0), _synthetic_grasp(rng, seed=1, gain=1.5)]
    source = tmp_path / "residuals.json"
    source.write_text(json.dumps(grasps, default=lambda a: np.asarray(a).tolist()))
    results = residuals.run_residuals(from_json=source, out=tmp_path / "out",
                                      command="ijpf experiment residuals --test")
    assert (tmp_path / "out" / "tables.md").read_text() == results.tables
    assert "ijpf experiment residuals --test" in results.tables
    assert results.body in results.tables and "--test" not in results.body
    # Recordings without their pattern and strategy were the walk's random moves.
    assert ("Protocol (the scenario's): random moves, pattern walk, amplitude 0.02 rad per "
            "motor, dwell 0.25 s") in results.tables
    # The truths' table: the truths are the same Jacobian (0 apart), the secant's
    # return is 10 % off, its offsets 1 µm.
    condition = np.linalg.cond(JACOBIAN)
    assert (f"| synthetic/letter_I/seed 0 | {condition:.1f} | 0.000 | 0.000 | 0.100 | 1.0 |"
            in results.tables)
    fits = json.loads((tmp_path / "out" / "fits.json").read_text())
    assert len(fits) == 2 * 2 * len(residuals.TRUTH_LABELS)
    clean = [f for f in fits if f["recording"].startswith("noise-free") and
             f["truth"] == "central"]
    # The noise-free recordings are the gain times the truth's prediction.
    np.testing.assert_allclose([f["axes"]["slope"] for f in clean], [[1.0] * 3, [1.5] * 3])
    np.testing.assert_allclose([f["axes"]["rms_residual"][0] for f in clean][0], 0.0,
                               atol=1e-12)


def test_replay_reports_every_truth():
    from ijpf_drake.core.estimators import make_estimator
    from ijpf_drake.core.synthetic import make_move_sequence, make_problem

    rng = np.random.default_rng(5)
    problem = make_problem(task_space="position", rng=rng)
    u, chi = make_move_sequence(problem, 5, rng)
    truth = TrueJacobian(jacobian=problem.jacobian, inverse_jacobian=problem.inverse_jacobian,
                         motor_goals=np.zeros(3), step=0.02, settle_time=0.25, kind="secant")
    doubled = TrueJacobian(jacobian=2 * problem.jacobian,
                           inverse_jacobian=np.linalg.pinv(2 * problem.jacobian),
                           motor_goals=np.zeros(3), step=0.00025, settle_time=0.3)
    curves = replay(make_estimator("rls", problem.prior), u, chi, truth,
                    truths={"secant": truth, "central": doubled})
    assert curves["relative_error_curve_secant"] == curves["relative_error_curve"]
    assert curves["relative_error_curve_central"] != curves["relative_error_curve"]
    # An estimate equal to the truth's inverse: zero against it, 0.5 against twice the Jacobian.
    exact = error_curves([problem.inverse_jacobian], {"central": doubled, "secant": truth})
    assert exact["relative_error_curve_secant"] == [pytest.approx(0.0, abs=1e-12)]
    assert exact["motion_error_curve_central"] == [pytest.approx(1.0)]


def test_the_command_writes_its_page_from_a_residuals_json(tmp_path):
    from ijpf_drake.cli import main

    rng = np.random.default_rng(4)
    source = tmp_path / "residuals.json"
    source.write_text(json.dumps([_synthetic_grasp(rng, seed=7, gain=1.0)],
                                 default=lambda a: np.asarray(a).tolist()))
    page = tmp_path / "results" / "residuals.md"
    assert main(["experiment", "residuals", "--from_json", str(source), "--out",
                 str(tmp_path / "out"), "--report", str(page), "--no_progress"]) == 0
    text = page.read_text()
    assert text.startswith(f"# {residuals.TITLE}\n")
    assert "| hand parameters | sha256 `" in text
    assert "| synthetic/letter_I/seed 7 |" in text  # the rows name the seed
    assert text.count("Command: `") == 0  # the command is in the conditions, once
    for name in ("fits.json",):
        json.loads((tmp_path / "out" / name).read_text(),
                   parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))


def test_recordings_with_information_moves_choose_them_with_the_tempered_filter():
    from ijpf_drake.experiments.common import build_scenario

    random = build_scenario(object_name="yellow_cylinder", path_name="letter_I", seed=0)
    assert residuals.recording_filter(random)["variant"] == "classic"
    informed = build_scenario(object_name="yellow_cylinder", path_name="letter_I", seed=0,
                              scenario_text="{exploration: {strategy: information}, filter: {variant: tempered}}")
    overrides = residuals.recording_filter(informed)
    assert overrides["variant"] == "tempered" and "n_particles" not in overrides
    # The scenario accepts them (the check refuses an option the variant does not take).
    recorded = build_scenario(object_name="yellow_cylinder", path_name="letter_I", seed=0,
                              scenario_text="{exploration: {strategy: information}, filter: {variant: tempered}}",
                              late_overrides={"filter": overrides})
    assert recorded.filter.variant == "tempered" and recorded.filter.patience == 1_000_000_000
