"""ijpf experiment identification: replaying recordings of exploration, on a made-up grasp."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ijpf_drake.cli import main
from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.experiments.identification_replay import DEFAULT_PRIOR, replay
from tests.experiments.command_input import Refuses


def _recordings(tmp_path, *, noise=2.24e-5, moves=12, scale=0.5):
    """A residuals.json of one linear grasp whose truth is the shipped prior's mean, perturbed
    by ``scale`` relative per entry; the POM deltas have the simulated camera's noise."""
    prior = InverseJacobianPrior.load(DEFAULT_PRIOR, n_motors=3, n_task=3)
    rng = np.random.default_rng(0)
    truth = np.asarray(prior.mean) * (1.0 + scale * rng.standard_normal((3, 3)))
    jacobian = np.linalg.inv(truth)
    u = rng.uniform(-0.02, 0.02, (moves, 3))
    chi = u @ jacobian.T + noise * rng.standard_normal((moves, 3))
    record = {"kind": "secant", "jacobian": jacobian.tolist(),
              "inverse_jacobian": truth.tolist()}
    grasp = {"object": "made_up", "path": "letter_I", "seed": 3, "error": None,
             "truths": {"secant": record, "central": dict(record, kind="central")},
             "protocol": {"amplitude": 0.02, "dwell": 0.25, "average_samples": 10,
                          "position_noise": noise / np.sqrt(0.2)},
             "recordings": {"recorded": {"moves": u.tolist(), "chi_deltas": chi.tolist()}}}
    path = tmp_path / "residuals.json"
    path.write_text(json.dumps({"command": "made up", "grasps": [grasp]}))
    return path, prior, truth


def test_the_forward_model_beats_the_regression_of_moves_on_noisy_pom_deltas(tmp_path):
    # At the Model O's signal-to-noise ratio the regression of u on the noisy chi_delta
    # (RLS, Kalman) is attenuated well past the prior; the tempered filter's forward
    # model is not.
    path, prior, truth = _recordings(tmp_path)
    [result] = replay(path, moves=(3, 12), estimators=("tempered", "rls"))
    assert result["object"] == "made_up"
    error = result["estimators"]["tempered"]["relative"][12]
    assert error < result["prior"]
    assert error < 0.6 * result["estimators"]["rls"]["relative"][12]
    assert set(result["estimators"]["tempered"]["motion"]) == {3, 12}


def test_the_command_writes_its_page_and_rejects_bad_input(tmp_path, capsys):
    path, _, _ = _recordings(tmp_path)
    page = tmp_path / "results" / "identification.md"
    assert main(["experiment", "identification", "--recordings", str(path), "--moves", "2,4",
                 "--estimators", "tempered,kalman", "--report", str(page)]) == 0
    text = page.read_text()
    assert text.startswith("# Identification on recorded exploration")
    assert "| hand parameters | sha256 `" in text and "| commit |" in text
    assert "| tempered |" in text and "closer than the prior" in text
    assert "| made_up / letter_I / seed 3 |" in text  # every row names the seed that ran
    # A recording without its pattern and strategy was made by the walk's random moves.
    assert ("Exploration recorded with random moves, pattern walk, amplitude 0.02 rad, "
            "10 POM samples averaged per pose.") in text
    content = json.loads(path.read_text())
    content["grasps"][0]["protocol"].update(pattern="return", strategy="information")
    path.write_text(json.dumps(content))
    assert main(["experiment", "identification", "--recordings", str(path), "--moves", "2",
                 "--estimators", "rls", "--report", str(page)]) == 0
    assert "recorded with information moves, pattern return," in page.read_text()
    capsys.readouterr()
    assert main(["experiment", "identification", "--recordings", str(path), "--moves", "2",
                 "--estimators", "tempered", "--json"]) == 0
    [record] = json.loads(capsys.readouterr().out, parse_constant=_refuse)
    assert record["seed"] == 3
    Refuses(["experiment", "identification", "--recordings", str(tmp_path / "none.json")],
            "cannot read the recordings")
    Refuses(["experiment", "identification", "--recordings", str(path), "--moves", "2,x"],
            "--moves must be comma-separated integers")
    with pytest.raises(ValueError, match="unknown estimators"):
        replay(path, estimators=("oracle",))
    with pytest.raises(ValueError, match="recording 'noise-free'"):
        replay(path, recording="noise-free")


def _refuse(constant):
    raise ValueError(f"not strict JSON: {constant}")
