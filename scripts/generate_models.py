"""Writes models/ (the Model O SDF, the objects, their tags) from the parameters.

Usage::

    /work/venv/bin/python scripts/generate_models.py [--output_dir models]

The numbers live in :mod:`ijpf_drake.sim.model_o_parameters`; the file formats
in :mod:`ijpf_drake.sim.model_files`. ``tests/sim/test_models.py`` checks that
the shipped files equal a fresh generation.
"""

from __future__ import annotations

import argparse
import pathlib

from ijpf_drake.sim.model_files import GenerateModelFiles

_DEFAULT_OUTPUT = pathlib.Path(__file__).resolve().parent.parent / "models"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output_dir", type=pathlib.Path, default=_DEFAULT_OUTPUT,
                        help="where to write (default: the repository's models/)")
    args = parser.parse_args()
    for relative, contents in GenerateModelFiles().items():
        path = args.output_dir / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(contents)
        print(path)


if __name__ == "__main__":
    main()
