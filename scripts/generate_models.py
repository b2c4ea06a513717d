"""Writes models/ (the Model O SDF, the objects, their tags) from the parameters.

Usage::

    /work/venv/bin/python scripts/generate_models.py [--output_dir models]

The hand's numbers live in :mod:`ijpf_drake.sim.model_o_parameters`, the
objects' in their object files ``models/objects/*.yaml`` (the catalogue,
:mod:`ijpf_drake.sim.objects`); the file formats in
:mod:`ijpf_drake.sim.model_files`. ``tests/sim/test_models.py`` checks that
the shipped files equal a fresh generation. By default the files go to the
``models/`` beside the imported ``ijpf_drake`` (the one the parameters came
from), not beside this script: in a second checkout run it with
``PYTHONPATH=.`` so that both are that checkout's.
"""

from __future__ import annotations

import argparse
import pathlib

from ijpf_drake.sim.model_files import GenerateModelFiles
from ijpf_drake.sim.objects import MODELS_DIR


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output_dir", type=pathlib.Path, default=MODELS_DIR,
                        help=f"where to write (default: {MODELS_DIR}, the models/ of the "
                             "imported ijpf_drake)")
    args = parser.parse_args()
    for relative, contents in GenerateModelFiles().items():
        path = args.output_dir / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(contents)
        print(path)


if __name__ == "__main__":
    main()
