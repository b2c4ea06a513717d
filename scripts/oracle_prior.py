"""Write an "oracle" prior: the simulated grasp's own inverse Jacobian, nearly certain.

Usage::

    python scripts/oracle_prior.py --object white_cuboid --out out/oracle_cuboid.npz
    ijpf run diagrams/simulation.yaml --scenario square_cuboid_truth \\
        --scenario_text '{prior_file: out/oracle_cuboid.npz, controller: {refine: none}}'

A diagnostic, not a prior for real use: the mean is the central-difference
inverse Jacobian of the settled grasp (``true_inverse_jacobian`` of
:mod:`ijpf_drake.experiments.convergence`, each motor stepped by
``--step`` rad and held for one control period), and the std is
``--std_fraction`` of each entry plus that fraction of the largest entry, so
the filter hands the controller (almost) the true inverse Jacobian. A run
with it separates what identification gets wrong from what the grasp or the
controller cannot do. The grasp is the one a run of ``--scenario`` (with
``--object`` and ``--seed``) starts from. Prints the inverse Jacobian
(rad/m) and the forward Jacobian (mm/rad).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ijpf_drake.experiments import common
from ijpf_drake.experiments.convergence import ORACLE_STD_FRACTION, ORACLE_STEP, oracle_prior


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--object", default="white_cuboid", help="simulated object")
    parser.add_argument("--path", default="square",
                        help="path whose base scenario is used (default: square)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the scenario")
    parser.add_argument("--step", type=float, default=ORACLE_STEP,
                        help=f"motor step (rad, > 0, default {ORACLE_STEP:g})")
    parser.add_argument("--std_fraction", type=float, default=ORACLE_STD_FRACTION,
                        help=f"prior std as a fraction of each entry (> 0, default "
                             f"{ORACLE_STD_FRACTION:g})")
    parser.add_argument("--scenario_text", default="{}", help="YAML overrides")
    parser.add_argument("--out", required=True, help="the prior file to write (.npz)")
    args = parser.parse_args(argv)
    scenario = common.build_scenario(object_name=args.object, path_name=args.path,
                                     seed=args.seed, scenario_text=args.scenario_text)
    command = "python scripts/oracle_prior.py " + " ".join(sys.argv[1:] if argv is None else argv)
    try:
        prior, truth = oracle_prior(
            scenario, step=args.step, std_fraction=args.std_fraction,
            method=f"oracle: central differences of the settled {args.object} grasp ({command})")
    except ValueError as error:
        parser.error(str(error))
    mean = prior.mean
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    prior.save(out)
    np.set_printoptions(precision=2, suppress=True)
    print(f"inverse Jacobian (rad/m):\n{mean}")
    print(f"Jacobian (mm/rad):\n{truth.jacobian * 1e3}")
    print(f"condition number {np.linalg.cond(truth.jacobian):.1f}; wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
