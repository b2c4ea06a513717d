"""scripts/oracle_prior.py: the grasp's own inverse Jacobian as a nearly certain prior."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from ijpf_drake.core.prior import InverseJacobianPrior

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "oracle_prior.py"


def _script():
    spec = importlib.util.spec_from_file_location("oracle_prior", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bad_std_fraction_is_rejected(tmp_path):
    with pytest.raises(SystemExit):
        _script().main(["--std_fraction", "0", "--out", str(tmp_path / "p.npz")])


def test_oracle_prior_is_the_grasp_inverse_jacobian(tmp_path, monkeypatch):
    from ijpf_drake.experiments import convergence

    jacobian = np.array([[-1.4, 1.4, 0.0], [-12.0, -12.0, 20.0], [0.3, 0.3, -2.0]]) * 1e-3
    seen = {}

    def fake_truth(scenario, *, step):
        seen["object"], seen["step"] = scenario.station.object_name, step
        return convergence.TrueJacobian(jacobian=jacobian, inverse_jacobian=np.linalg.pinv(jacobian),
                                        motor_goals=np.zeros(3), step=step, settle_time=0.3)

    module = _script()
    monkeypatch.setattr(module, "true_inverse_jacobian", fake_truth)
    out = tmp_path / "oracle.npz"
    assert module.main(["--object", "blue_oval", "--step", "0.02", "--out", str(out)]) == 0
    assert seen == {"object": "blue_oval", "step": 0.02}
    prior = InverseJacobianPrior.load(out)
    np.testing.assert_allclose(prior.mean, np.linalg.pinv(jacobian))
    assert np.all(prior.std > 0) and np.all(prior.std <= 2e-3 * np.abs(prior.mean).max() + 1e-12)
    assert prior.metadata.method.startswith("oracle")
