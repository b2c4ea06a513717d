"""Exploratory moves: the information score, the choice among candidates, the
random move of the paper, and the synthetic comparison."""

import numpy as np
import pytest

from ijpf_drake.core.exploration import (
    COMPARED,
    STRATEGIES,
    candidate_moves,
    check_candidates,
    check_strategy,
    choose_move,
    compare_strategies,
    draw_move,
    format_comparison,
    information_gain,
    keep_within,
    orthogonal_move,
    random_move,
    run_exploration,
)
from ijpf_drake.core.synthetic import make_problem


def random_posterior(rng, *, n_motors=3, n_task=3):
    estimate = rng.normal(size=(n_motors, n_task)) * 100.0
    factors = rng.normal(size=(n_motors, n_task, n_task)) * 10.0
    row_covariance = factors @ factors.transpose(0, 2, 1)
    noise_variance = rng.uniform(1e-6, 1e-5, size=n_motors)
    return estimate, row_covariance, noise_variance


@pytest.mark.parametrize("n_task", [3, 6])
def test_scores_match_the_formula_written_out(n_task):
    rng = np.random.default_rng(0)
    estimate, row_covariance, noise_variance = random_posterior(rng, n_task=n_task)
    moves = rng.uniform(-0.02, 0.02, size=(7, 3))
    scores = information_gain(estimate=estimate, row_covariance=row_covariance,
                              noise_variance=noise_variance, moves=moves)
    expected = []
    for move in moves:
        chi = np.linalg.pinv(estimate) @ move
        expected.append(sum(0.5 * np.log(1.0 + chi @ row_covariance[k] @ chi / noise_variance[k])
                            for k in range(3)))
    assert scores.shape == (7,)
    np.testing.assert_allclose(scores, expected, rtol=1e-12)
    assert np.all(scores > 0)


def test_a_direction_the_posterior_knows_scores_lower():
    estimate = np.diag([300.0, 200.0, 400.0])
    # Every row is known to 1 rad/m along task x, unknown (100 rad/m) along y and z.
    row_covariance = np.tile(np.diag([1.0, 1e4, 1e4]), (3, 1, 1))
    noise_variance = np.full(3, 1e-6)
    along_x = estimate @ np.array([1e-4, 0.0, 0.0])  # the move that moves the POM along x
    along_y = estimate @ np.array([0.0, 1e-4, 0.0])
    known, unknown = information_gain(estimate=estimate, row_covariance=row_covariance,
                                      noise_variance=noise_variance,
                                      moves=np.array([along_x, along_y]))
    assert known < unknown
    # And choose_move prefers the unknown direction when offered both.
    choice = choose_move(estimate=estimate, row_covariance=row_covariance,
                         noise_variance=noise_variance, amplitude=0.03,
                         rng=np.random.default_rng(0), candidates=200, scale_to_amplitude=False)
    chi = np.linalg.solve(estimate, choice)
    assert abs(chi[0]) < np.linalg.norm(chi[1:])


@pytest.mark.parametrize("scale_to_amplitude", [True, False])
def test_the_chosen_move_has_the_highest_score(scale_to_amplitude):
    estimate, row_covariance, noise_variance = random_posterior(np.random.default_rng(1))
    posterior = dict(estimate=estimate, row_covariance=row_covariance,
                     noise_variance=noise_variance)
    choice = choose_move(**posterior, amplitude=0.02, rng=np.random.default_rng(5),
                         candidates=16, scale_to_amplitude=scale_to_amplitude)
    drawn = candidate_moves(amplitude=0.02, n_motors=3, candidates=16,
                            rng=np.random.default_rng(5), scale_to_amplitude=scale_to_amplitude)
    scores = information_gain(**posterior, moves=drawn)
    np.testing.assert_array_equal(choice, drawn[np.argmax(scores)])
    assert information_gain(**posterior, moves=choice[np.newaxis])[0] == scores.max()
    assert len(set(np.round(scores, 12))) == 16  # a real choice, not a tie


def test_candidates_are_uniform_within_the_amplitude_or_scaled_to_it():
    raw = candidate_moves(amplitude=0.02, n_motors=3, candidates=2000,
                          rng=np.random.default_rng(2), scale_to_amplitude=False)
    assert raw.shape == (2000, 3)
    assert np.abs(raw).max() <= 0.02
    # Uniform: the mean |component| is a / 2 within a few standard errors.
    assert abs(np.abs(raw).mean() - 0.01) < 4 * 0.02 / np.sqrt(12 * raw.size)
    scaled = candidate_moves(amplitude=0.02, n_motors=3, candidates=2000,
                             rng=np.random.default_rng(2))
    np.testing.assert_allclose(np.abs(scaled).max(axis=1), 0.02, rtol=1e-14)
    # Scaling keeps each direction.
    cosine = np.sum(raw * scaled, axis=1) / (
        np.linalg.norm(raw, axis=1) * np.linalg.norm(scaled, axis=1))
    np.testing.assert_allclose(cosine, 1.0, rtol=1e-12)


def test_every_candidate_is_made_feasible_and_the_choice_respects_the_bounds():
    posterior = dict(zip(("estimate", "row_covariance", "noise_variance"),
                         random_posterior(np.random.default_rng(3))))
    low, high = np.array([-0.005, -0.02, 0.0]), np.array([0.02, 0.001, 0.004])
    for seed in range(20):
        choice = choose_move(**posterior, amplitude=0.02, rng=np.random.default_rng(seed),
                             candidates=8, bounds=(low, high))
        assert np.all(choice >= low) and np.all(choice <= high)
    seen = []

    def feasible(move):
        seen.append(move.copy())
        return np.zeros_like(move) if move[0] > 0 else move

    choice = choose_move(**posterior, amplitude=0.02, rng=np.random.default_rng(0),
                         candidates=8, feasible=feasible)
    assert len(seen) == 8
    assert choice[0] <= 0 and np.any(choice != 0)


def test_keep_within_reflects_then_clips():
    move = keep_within(np.array([0.015, -0.015, 0.03]), low=np.array([-0.01, -0.02, -0.01]),
                       high=np.array([0.01, 0.02, 0.01]))
    np.testing.assert_array_equal(move, [-0.01, -0.015, -0.01])


def test_random_is_the_papers_uniform_draw_bit_for_bit():
    feasible_calls = []

    def feasible(move):
        feasible_calls.append(move)
        return move

    moves = [random_move(amplitude=0.02, n_motors=3, rng=rng, feasible=feasible)
             for rng in [np.random.default_rng(9)] for _ in range(3)]
    reference = np.random.default_rng(9)
    expected = [reference.uniform(-0.02, 0.02, size=3) for _ in range(3)]
    np.testing.assert_array_equal(moves, expected)
    assert len(feasible_calls) == 3
    by_name = draw_move("random", amplitude=0.02, n_motors=3, rng=np.random.default_rng(9))
    np.testing.assert_array_equal(by_name, expected[0])


@pytest.mark.parametrize("n_motors", [3, 4])
def test_orthogonal_blocks_span_the_motors_in_orthogonal_directions_at_full_amplitude(n_motors):
    rng = np.random.default_rng(5)
    for _ in range(3):  # three blocks
        block = []
        for _ in range(n_motors):
            block.append(draw_move("orthogonal", amplitude=0.06, n_motors=n_motors, rng=rng,
                                   previous=block))
        block = np.array(block)
        np.testing.assert_allclose(np.abs(block).max(axis=1), 0.06, rtol=1e-12)
        unit = block / np.linalg.norm(block, axis=1, keepdims=True)
        np.testing.assert_allclose(unit @ unit.T, np.eye(n_motors), atol=1e-12)
    # One standard normal draw per move, so seeded blocks repeat.
    again = orthogonal_move(amplitude=0.06, n_motors=3, rng=np.random.default_rng(5))
    first = np.random.default_rng(5).standard_normal(3)
    np.testing.assert_allclose(again, first * 0.06 / np.abs(first).max(), rtol=1e-15)


def test_orthogonal_moves_are_made_feasible_and_a_full_block_is_refused():
    low, high = np.array([-0.01, -0.06, -0.06]), np.array([0.01, 0.06, 0.06])
    move = orthogonal_move(amplitude=0.06, n_motors=3, rng=np.random.default_rng(1),
                           bounds=(low, high))
    assert np.all(move >= low) and np.all(move <= high)
    with pytest.raises(ValueError, match="previous must hold fewer than n_motors = 3 moves"):
        orthogonal_move(amplitude=0.06, n_motors=3, rng=np.random.default_rng(1),
                        previous=np.eye(3))


def test_orthogonal_beats_random_on_synthetic_position_problems():
    # Its gain is in the first block; by 10 moves random has caught up on some problems.
    rows = compare_strategies(condition_numbers=(10.0,), moves=(3,), n_problems=20, seed=1)
    by_name = {row["strategy"]: row for row in rows}
    assert by_name["orthogonal"]["median"][3] < 0.7 * by_name["random"]["median"][3]
    assert by_name["orthogonal"]["beats_random"][3] >= 0.7


def test_seeded_choices_repeat_and_differ_between_seeds():
    posterior = dict(zip(("estimate", "row_covariance", "noise_variance"),
                         random_posterior(np.random.default_rng(4))))

    def choose(seed):
        return draw_move("information", amplitude=0.02, n_motors=3,
                         rng=np.random.default_rng(seed), **posterior)

    np.testing.assert_array_equal(choose(1), choose(1))
    assert not np.array_equal(choose(1), choose(2))


def test_bad_names_and_values_are_rejected():
    assert check_strategy("information") == "information"
    assert STRATEGIES == ("random", "information", "orthogonal")
    for bad in ("greedy", "Random", None, 1):
        with pytest.raises(ValueError, match="unknown exploration strategy"):
            check_strategy(bad)
    for bad in (0, -3, 2.5, True, "8"):
        with pytest.raises(ValueError, match="candidates must be an integer >= 1"):
            check_candidates(bad)
    estimate, row_covariance, noise_variance = random_posterior(np.random.default_rng(0))
    good = dict(estimate=estimate, row_covariance=row_covariance, noise_variance=noise_variance)
    moves = np.zeros((2, 3))
    with pytest.raises(ValueError, match="noise_variance must be 3 positive numbers"):
        information_gain(**{**good, "noise_variance": [1e-6, 0.0, 1e-6]}, moves=moves)
    with pytest.raises(ValueError, match=r"row_covariance must have shape \(3, 3, 3\)"):
        information_gain(**{**good, "row_covariance": np.zeros((3, 2, 2))}, moves=moves)
    with pytest.raises(ValueError, match="non-finite"):
        information_gain(**{**good, "estimate": np.full((3, 3), np.nan)}, moves=moves)
    with pytest.raises(ValueError, match=r"moves must have shape \(K, 3\)"):
        information_gain(**good, moves=np.zeros((2, 4)))
    for bad in (0.0, -0.01, np.inf, "0.02"):
        with pytest.raises(ValueError, match="amplitude must be a positive number"):
            choose_move(**good, amplitude=bad, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng must be a numpy.random.Generator"):
        random_move(amplitude=0.02, n_motors=3, rng=0)
    with pytest.raises(ValueError, match="not both"):
        choose_move(**good, amplitude=0.02, rng=np.random.default_rng(0),
                    feasible=lambda move: move, bounds=(-1.0, 1.0))
    with pytest.raises(ValueError, match="needs estimate, row_covariance and noise_variance"):
        draw_move("information", amplitude=0.02, n_motors=3, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown exploration strategy 'greedy'"):
        draw_move("greedy", amplitude=0.02, n_motors=3, rng=np.random.default_rng(0))


def test_run_exploration_is_the_conjugate_posterior():
    # One move: the posterior mean of each row in closed form.
    problem = make_problem(task_space="position", condition_number=10.0,
                           rng=np.random.default_rng(0))
    error = run_exploration(problem, strategy="random", n_moves=1,
                            move_rng=np.random.default_rng(1), noise_rng=np.random.default_rng(2))
    move = np.random.default_rng(1).uniform(-problem.amplitude, problem.amplitude, size=3)
    chi = problem.observe(move, np.random.default_rng(2))
    mean = np.array(problem.prior.mean)
    posterior = np.empty_like(mean)
    for k in range(3):
        prior_covariance = np.diag(problem.prior.std[k] ** 2)
        noise_variance = np.sum(mean[k] ** 2 * problem.noise_std ** 2)
        precision = np.linalg.inv(prior_covariance) + np.outer(chi, chi) / noise_variance
        posterior[k] = np.linalg.solve(
            precision, np.linalg.solve(prior_covariance, mean[k]) + chi * move[k] / noise_variance)
    assert error.shape == (1,)
    assert error[0] == pytest.approx(problem.relative_error(posterior), rel=1e-9)


def test_information_beats_random_on_synthetic_position_problems():
    # python scripts/compare_exploration.py prints the full table (50 problems).
    rows = compare_strategies(condition_numbers=(10.0,), moves=(3, 10), n_problems=20, seed=1)
    by_name = {row["strategy"]: row for row in rows}
    for k in (3, 10):
        assert by_name["information"]["median"][k] < 0.8 * by_name["random"]["median"][k]
        assert by_name["information"]["beats_random"][k] >= 0.6
    assert by_name["random"]["beats_random"][3] == 0.0
    table = format_comparison(rows)
    assert "information" in table and "k=10 median (mean)" in table


def test_the_comparison_script_prints_one_row_per_strategy(capsys):
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "compare_exploration.py"
    spec = importlib.util.spec_from_file_location("compare_exploration", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(["--condition_numbers", "10", "--moves", "2", "--n_problems", "2"])
    lines = capsys.readouterr().out.splitlines()
    assert "2 problems per condition number" in lines[0]
    assert len(lines) == 2 + len(COMPARED)
