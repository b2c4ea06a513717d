"""Write "ICRA" as in the paper's Fig. 4 and print Table II and the waypoint error.

Usage::

    python scripts/write_icra.py --seeds 3 --out out/write_icra
    python scripts/write_icra.py --seeds 1 --scenario_text '{filter: {n_particles: 2000}}'

One letter per object, as in the paper (I: yellow cylinder, C: blue oval,
R: red hexagon, A: white cuboid), each self-identified and written for every
seed, through the Python API of :mod:`ijpf_drake.experiments`
(``ijpf experiment writing --paths letter_I,letter_C,letter_R,letter_A`` runs
the same). The output folder receives ``summary.json``, ``tables.md`` and
``figures/fig4_icra.png``.
"""

import argparse
import sys

from ijpf_drake.experiments import run_writing

ICRA = {"letter_I": "yellow_cylinder", "letter_C": "blue_oval", "letter_R": "red_hexagon",
        "letter_A": "white_cuboid"}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..K-1 (default: 3)")
    parser.add_argument("--out", default="out/write_icra", help="output folder")
    parser.add_argument("--workers", type=int, default=None, help="worker processes")
    parser.add_argument("--scenario_text", default="{}", help="YAML overrides for every run")
    args = parser.parse_args()
    results = run_writing(objects=list(ICRA.values()), paths=list(ICRA), seeds=args.seeds,
                          out=args.out, workers=args.workers, scenario_text=args.scenario_text,
                          command="python scripts/write_icra.py " + " ".join(sys.argv[1:]))
    icra = results.aggregate["icra"]
    print(results.tables)
    print(f"ICRA waypoint error: {icra['waypoint_error_mm_mean']:.3f} ± "
          f"{icra['waypoint_error_mm_std']:.3f} mm over {icra['waypoints']} waypoints "
          f"(paper 0.453 ± 0.242 mm); figure: {results.out}/figures/fig4_icra.png")
    return 0 if all(record["completed"] for record in results.records) else 1


if __name__ == "__main__":
    sys.exit(main())
