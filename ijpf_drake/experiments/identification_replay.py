"""Every estimator on recorded exploration of the simulated hand, against both truths.

``ijpf experiment identification`` (``--help`` lists the options)::

    ijpf experiment residuals --seeds 0,1,2,3,4,5,6,7 --pair_seeds --moves 20 \\
        --out out/experiments/residuals              # records the grasps (minutes)
    ijpf experiment identification --report docs/results/identification.md
                                                     # replays the shipped ones (seconds)

The recordings are those of :mod:`ijpf_drake.experiments.residuals`: for each
grasp the moves ``u`` and POM deltas ``chi_delta`` of the self-identification
system's exploration (``--recording``: the noisy one by default), and the
grasp's truths (the secant Jacobian at the exploration amplitude, the
central-difference one at the paper's +/-0.00025 rad). Every estimator starts
from the same prior (``--prior``, the shipped position prior), sees the same
moves one at a time, and shares one noise model: the POM delta's noise of the
recording's protocol (``sqrt(2 / k)`` times one sample's) and the motors'
``sigma`` a scenario gives it where it leaves ``filter.sigma`` out
(:func:`ijpf_drake.scenario.resolved_sigma`: 8 mrad for the tempered filter and,
as beside it in a Diagram, the baselines; 2 mrad for ``classic`` and ``paper``):

``tempered``
    :class:`~ijpf_drake.core.tempered_filter.TemperedInverseJacobianFilter`
    (its estimate for control);
``classic``
    the Diagram's default filter (Algorithm 1's filter, one weight per
    particle, roughened jitter, the scenarios' options);
``paper``
    Algorithm 1 as printed;
``rls``, ``kalman``, ``broyden``
    :func:`ijpf_drake.core.estimators.make_estimator` from the prior.

For each grasp and estimator it reports the relative error ``||B - B*||_F /
||B*||_F`` and the motion error ``||B J - I||_F / sqrt(3)`` after each of
``--moves`` (5, 10, 20), against the truth ``--truth`` (secant by default) and
the relative error against the other, whether the estimate after 10 moves is
closer to the truth than the prior mean, and the move at which the estimator
declared convergence (its own rule: the shared test of
:mod:`ijpf_drake.core.convergence` for all but ``classic`` and ``paper``).
``--report PATH`` writes the tables as a results page
(:mod:`ijpf_drake.experiments.report`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

ESTIMATORS = ("tempered", "classic", "paper", "rls", "kalman", "broyden")
"""The estimators replayed, in table order."""

_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_PRIOR = _ROOT / "models" / "priors" / "model_o_position.npz"
DEFAULT_RECORDINGS = _ROOT / "docs" / "results" / "data" / "residuals.json"
"""The shipped recordings: 8 grasps of the simulated hand, 20 moves each, written by
``ijpf experiment residuals --seeds 0,1,2,3,4,5,6,7 --pair_seeds --moves 20 --dwells 0.25,1.0``."""


def _sigma(variant: str) -> float:
    """The motors' ``sigma`` of a scenario that leaves ``filter.sigma`` out."""
    from ijpf_drake.scenario import FilterConfig, resolved_sigma

    return resolved_sigma(FilterConfig(variant=variant))


def _estimator(name: str, prior, *, seed: int, chi_noise):
    from ijpf_drake.core.estimators import make_estimator
    from ijpf_drake.core.filters import make_filter
    from ijpf_drake.core.seeds import derive_rng

    rng = derive_rng(seed, "identification_replay")
    if name == "tempered":
        return make_filter("tempered", prior, rng=rng, sigma=_sigma("tempered"),
                           chi_noise=chi_noise)
    if name == "classic":
        return make_filter("classic", prior, rng=rng, sigma=_sigma("classic"), weighting="joint")
    if name == "paper":
        return make_filter("paper", prior, rng=rng, sigma=_sigma("paper"))
    return make_estimator(name, prior, sigma=_sigma("tempered"), chi_noise=chi_noise)


def replay_grasp(grasp: dict, prior, *, recording: str, truth: str, moves, estimators) -> dict:
    """Every estimator on one grasp's recording; the per-estimator curves."""
    from ijpf_drake.core.metrics import relative_error
    from ijpf_drake.experiments.convergence import motion_error

    reference = grasp["truths"][truth]
    other = grasp["truths"]["central" if truth == "secant" else "secant"]
    target = np.asarray(reference["inverse_jacobian"], dtype=float)
    jacobian = np.asarray(reference["jacobian"], dtype=float)
    target_other = np.asarray(other["inverse_jacobian"], dtype=float)
    data = grasp["recordings"][recording]
    u_moves = np.asarray(data["moves"], dtype=float)
    chi_moves = np.asarray(data["chi_deltas"], dtype=float)
    protocol = grasp["protocol"]
    chi_noise = protocol["position_noise"] * math.sqrt(2.0 / protocol["average_samples"])
    out = {"object": grasp["object"], "path": grasp["path"], "seed": grasp["seed"],
           "protocol": protocol, "prior": relative_error(prior.mean, target), "prior_motion": motion_error(prior.mean, jacobian),
           "estimators": {}}
    for name in estimators:
        estimator = _estimator(name, prior, seed=int(grasp["seed"]), chi_noise=chi_noise)
        record = {"relative": {}, "motion": {}, "relative_other": {}, "converged_at": None}
        for k in range(min(max(moves), len(u_moves))):
            estimator.update(u_moves[k], chi_moves[k])
            if record["converged_at"] is None and estimator.converged:
                record["converged_at"] = k + 1
            if k + 1 in moves:
                estimate = estimator.estimate()
                record["relative"][k + 1] = relative_error(estimate, target)
                record["motion"][k + 1] = motion_error(estimate, jacobian)
                record["relative_other"][k + 1] = relative_error(estimate, target_other)
        out["estimators"][name] = record
    return out


def replay(path, *, recording: str = "recorded", truth: str = "secant", moves=(5, 10, 20),
           estimators=ESTIMATORS, prior_file=None) -> list[dict]:
    """Replays every grasp of the residuals file ``path``; one record per grasp."""
    from ijpf_drake.core.prior import InverseJacobianPrior

    if truth not in ("secant", "central"):
        raise ValueError(f"truth must be 'secant' or 'central', got {truth!r}")
    unknown = [name for name in estimators if name not in ESTIMATORS]
    if unknown or not estimators:
        raise ValueError(f"unknown estimators {unknown!r}; expected names from "
                         f"{list(ESTIMATORS)!r}")
    if not moves or any(k < 1 for k in moves):
        raise ValueError(f"moves must be integers >= 1, got {list(moves)!r}")
    try:
        content = json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"cannot read the recordings {str(path)!r}: {error}") from error
    grasps = content["grasps"] if isinstance(content, dict) else content
    prior = InverseJacobianPrior.load(prior_file or DEFAULT_PRIOR, n_motors=3, n_task=3)
    results = []
    for grasp in grasps:
        if grasp.get("error"):
            continue
        if recording not in grasp["recordings"]:
            raise ValueError(f"recording {recording!r} not in {str(path)!r}; it has "
                             f"{sorted(grasp['recordings'])!r}")
        results.append(replay_grasp(grasp, prior, recording=recording, truth=truth,
                                    moves=tuple(moves), estimators=estimators))
    return results


def protocol_text(protocol: dict) -> str:
    """A recording's exploration protocol in words (recordings made before the pattern and
    strategy were recorded used the walk's random moves)."""
    return (f"{protocol.get('strategy', 'random')} moves, pattern "
            f"{protocol.get('pattern', 'walk')}, amplitude {protocol['amplitude']:g} rad, "
            f"{protocol['average_samples']} POM samples averaged per pose")


#: The title of the results page.
TITLE = "Identification on recorded exploration of the simulated hand"


def format_tables(results: list[dict], *, moves, estimators, truth: str,
                  command: str | None) -> str:
    """The replay as Markdown: per grasp (named with its seed), then medians;
    ``command=None``: without the line naming the command (a results page has it)."""
    other = "central" if truth == "secant" else "secant"
    lines = [] if command is None else [f"Written by `{command}`.", ""]
    lines += [f"Relative error against the {truth} truth after k moves (motion error in "
             f"brackets); the prior mean's in the second column; 'conv' is the move at which "
             f"the estimator declared convergence (- none in {max(moves)}).", ""]
    protocols = sorted({protocol_text(result["protocol"]) for result in results
                        if result.get("protocol")})
    if protocols:
        lines += ["Exploration recorded with " + "; ".join(protocols) + ".", ""]
    header = "| grasp | prior | " + " | ".join(
        f"{name} k={k}" for name in estimators for k in moves) + " | " + " | ".join(
        f"{name} conv" for name in estimators) + " |"
    lines += [header, "|" + " --- |" * (2 + len(estimators) * (len(moves) + 1))]
    for result in results:
        cells = [f"{result['object']} / {result['path']} / seed {result['seed']}",
                 f"{result['prior']:.3f} ({result['prior_motion']:.2f})"]
        for name in estimators:
            record = result["estimators"][name]
            for k in moves:
                value = record["relative"].get(k)
                cells.append("-" if value is None else
                             f"{value:.3f} ({record['motion'][k]:.2f})")
        for name in estimators:
            at = result["estimators"][name]["converged_at"]
            cells.append("-" if at is None else str(at))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"Over the {len(results)} grasps: median relative error ({truth}; "
              f"{other} in brackets), and on how many grasps the estimate after 10 moves "
              f"is closer to the truth than the prior mean:", "",
              "| estimator | " + " | ".join(f"k={k}" for k in moves)
              + " | closer than the prior at k=10 | converged |",
              "|" + " --- |" * (3 + len(moves))]
    for name in estimators:
        cells = [name]
        for k in moves:
            values = [r["estimators"][name]["relative"].get(k) for r in results]
            others = [r["estimators"][name]["relative_other"].get(k) for r in results]
            values = [v for v in values if v is not None]
            others = [v for v in others if v is not None]
            cells.append(f"{np.median(values):.3f} ({np.median(others):.3f})" if values else "-")
        closer = sum(1 for r in results
                     if r["estimators"][name]["relative"].get(10, math.inf) < r["prior"])
        converged = sum(1 for r in results if r["estimators"][name]["converged_at"] is not None)
        cells += [f"{closer} of {len(results)}", f"{converged} of {len(results)}"]
        lines.append("| " + " | ".join(cells) + " |")
    prior = [r["prior"] for r in results]
    lines += ["", f"The prior mean: median relative error {np.median(prior):.3f}."]
    return "\n".join(lines) + "\n"
