"""Failure rates of the particle filter's jitter modes and likelihoods.

The same as ``ijpf bench filter --study``; extra options are passed on, e.g.
``python scripts/filter_failure_rates.py --study_seeds 25 --json``.
"""

from __future__ import annotations

import sys

from ijpf_drake import cli


def main() -> int:
    return cli.main(["bench", "filter", "--study", *sys.argv[1:]])


if __name__ == "__main__":
    sys.exit(main())
