"""The exploration strategies compared on the exact per-row Bayesian posterior.

    python scripts/compare_exploration.py [--task_space position|pose] [--n_problems 50]

prints :func:`ijpf_drake.core.exploration.compare_strategies`' table: the
relative error after k moves of each strategy, and how often it beats random.
"""

import argparse

from ijpf_drake.core import exploration


def main(argv=None) -> None:
    """Print the table of ijpf_drake.core.exploration.compare_strategies."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--task_space", default="position", choices=("position", "pose"))
    parser.add_argument("--condition_numbers", type=float, nargs="+", default=[1.0, 10.0, 100.0])
    parser.add_argument("--moves", type=int, nargs="+", default=[3, 5, 10])
    parser.add_argument("--n_problems", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--candidates", type=int, default=exploration.DEFAULT_CANDIDATES)
    args = parser.parse_args(argv)
    rows = exploration.compare_strategies(task_space=args.task_space,
                              condition_numbers=args.condition_numbers, moves=args.moves,
                              n_problems=args.n_problems, seed=args.seed,
                              candidates=args.candidates)
    print(f"relative error of the exact per-row Bayesian posterior after k moves; task space "
          f"{args.task_space!r}, {args.n_problems} problems per condition number, "
          f"{args.candidates} candidates, seed {args.seed}")
    print(exploration.format_comparison(rows))


if __name__ == "__main__":
    main()
