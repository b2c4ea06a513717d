"""Options that the ``ijpf experiment ...`` and ``ijpf bench ...`` commands share.

Every multi-word flag is spelled with underscores (Drake's style). Values
that argparse cannot check alone are parsed by the functions below, which
raise ``ValueError`` with a one-line message naming the flag and what it
expects.

The Dask options (``--cluster``, ``--scheduler``) and the sampler's options
of ``ijpf bench prior`` come from elsewhere; :func:`add_cluster_arguments`,
:func:`executor_from_args`, :func:`add_sampling_arguments` and
:func:`sampling_config` are the one place these commands reach them.
"""

from __future__ import annotations

import argparse


def parse_seeds(text: str) -> int | list[int]:
    """A ``--seeds`` value: a count K (``"3"``: seeds 0, 1, 2) or comma-separated seeds
    (``"1,4,7"``; one seed alone with a trailing comma, ``"4,"``).

    Raises:
        ValueError: anything else (a seed named twice is refused later, by
            :func:`ijpf_drake.experiments.common.resolve_seeds`).
    """
    text = str(text).strip()
    items = [item.strip() for item in text.split(",") if item.strip()]
    try:
        values = [int(item) for item in items]
    except ValueError:
        values = []
    if not values:
        raise ValueError(f"--seeds must be a count (3: seeds 0, 1, 2) or comma-separated seeds "
                         f"(1,4,7; one seed: 4,), got {text!r}")
    return values if "," in text else values[0]


def parse_numbers(flag: str, text: str, kind=int) -> list:
    """A comma-separated list of numbers (``kind`` int or float) for ``flag``."""
    try:
        return [kind(item) for item in str(text).split(",") if item.strip()]
    except ValueError:
        noun = "integers" if kind is int else "numbers"
        raise ValueError(f"{flag} must be comma-separated {noun}, got {text!r}") from None


def parse_names(text: str) -> tuple[str, ...]:
    """A comma-separated list of names."""
    return tuple(name.strip() for name in str(text).split(",") if name.strip())


def add_grasp_arguments(parser: argparse.ArgumentParser, *, seeds: str,
                        objects: str | None = None, paths: str | None = None,
                        cross: bool = True) -> None:
    """``--objects``, ``--paths``, ``--cross`` (where ``cross``) and ``--seeds``."""
    parser.add_argument("--objects", default=objects,
                        help="objects, comma-separated, each named once "
                             + ("(default: the paper's pairs)" if objects is None else
                                f"(default: {objects})"))
    parser.add_argument("--paths", default=paths,
                        help="paths, comma-separated, e.g. letter_I,heart_small,text:ICRA "
                             + ("(default: the paper's pairs)" if paths is None else
                                "(default: the paper's path of each object)"))
    if cross:
        parser.add_argument("--cross", action="store_true",
                            help="every object with every path (default: paired in order)")
    parser.add_argument("--seeds", default=seeds,
                        help="a count K (seeds 0..K-1) or comma-separated seeds, e.g. 1,4,7 "
                             f"(one seed: 4,) (default: {seeds})")


def add_run_arguments(parser: argparse.ArgumentParser, *, out: str,
                      figures: bool = True, replay: bool = True) -> None:
    """``--out``, ``--workers``, ``--scenario_file``, ``--scenario_text``, ``--no_figures``
    (where ``figures``), ``--replay`` (where ``replay``) and ``--no_progress``."""
    parser.add_argument("--out", default=out, help=f"output folder (default: {out})")
    parser.add_argument("--workers", type=int, default=None,
                        help="worker processes (default: one per core)")
    parser.add_argument("--scenario_file", default=None,
                        help="scenario file the runs start from (default: diagrams/simulation.yaml)")
    parser.add_argument("--scenario_text", default="{}",
                        help="YAML overrides for every run, e.g. '{filter: {n_particles: 2000}}'")
    if figures:
        parser.add_argument("--no_figures", action="store_true", help="write no PNGs")
    if replay:
        parser.add_argument("--replay", action="store_true",
                            help="each run also writes runs/<run>/replay.html (Meshcat)")
    parser.add_argument("--no_progress", action="store_true", help="no progress bar")


def add_report_argument(parser: argparse.ArgumentParser, *, example: str) -> None:
    """``--report PATH``: the command's results page (:mod:`ijpf_drake.experiments.report`)."""
    parser.add_argument("--report", default=None, metavar="PATH",
                        help=f"also write the results page (tables, figures, conditions) "
                             f"here, e.g. {example}")


def add_sampling_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the prior sampler (as ``ijpf prior sample`` has them)."""
    from ijpf_drake.commands.prior_sample import add_sampling_arguments as add

    add(parser)


def sampling_config(args: argparse.Namespace):
    """The :class:`~ijpf_drake.prior_sampling.runner.PriorSamplingConfig` of those options."""
    from ijpf_drake.commands.prior_sample import config_from_args

    return config_from_args(args)
