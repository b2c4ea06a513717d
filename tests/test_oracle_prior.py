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


JACOBIAN = np.array([[-1.4, 1.4, 0.0], [-12.0, -12.0, 20.0], [0.3, 0.3, -2.0]]) * 1e-3


def _fake_truth(seen):
    """A stand-in for the central-difference Jacobian of the settled grasp (no simulation)."""
    from ijpf_drake.experiments import convergence

    def fake_truth(scenario, *, step):
        seen["object"], seen["step"] = scenario.station.object_name, step
        return convergence.TrueJacobian(jacobian=JACOBIAN, inverse_jacobian=np.linalg.pinv(JACOBIAN),
                                        motor_goals=np.zeros(3), step=step, settle_time=0.3)
    return fake_truth


def test_oracle_prior_is_the_grasp_inverse_jacobian(tmp_path, monkeypatch):
    from ijpf_drake.experiments import convergence

    jacobian = JACOBIAN
    seen = {}
    fake_truth = _fake_truth(seen)

    module = _script()
    monkeypatch.setattr(convergence, "true_inverse_jacobian", fake_truth)
    out = tmp_path / "oracle.npz"
    assert module.main(["--object", "blue_oval", "--step", "0.02", "--out", str(out)]) == 0
    assert seen == {"object": "blue_oval", "step": 0.02}
    prior = InverseJacobianPrior.load(out)
    np.testing.assert_allclose(prior.mean, np.linalg.pinv(jacobian))
    assert np.all(prior.std > 0) and np.all(prior.std <= 2e-3 * np.abs(prior.mean).max() + 1e-12)
    assert prior.metadata.method.startswith("oracle")


def test_oracle_prior_refuses_a_pose_task_space_and_a_bad_fraction():
    from ijpf_drake.experiments import common, convergence

    pose = common.build_scenario(object_name="blue_oval", path_name="letter_I", seed=0,
                                 scenario_text="{task_space: pose}")
    with pytest.raises(ValueError, match="oracle prior is for task space 'position'"):
        convergence.oracle_prior(pose)
    position = common.build_scenario(object_name="blue_oval", path_name="letter_I", seed=0)
    with pytest.raises(ValueError, match="std_fraction must be a positive number"):
        convergence.oracle_prior(position, std_fraction=float("nan"))


def test_an_oracle_writing_run_starts_from_the_grasp_inverse_jacobian(
        tmp_path, monkeypatch):
    import ijpf_drake.run
    from ijpf_drake.experiments import convergence, writing

    seen = {}
    monkeypatch.setattr(convergence, "true_inverse_jacobian", _fake_truth(seen))

    def fake_run(*, scenario, **_):
        seen["scenario"] = scenario
        raise RuntimeError("stop before simulating")

    monkeypatch.setattr(ijpf_drake.run, "run", fake_run)
    job = writing.RunJob(object_name="blue_oval", path_name="letter_C", seed=1, oracle=True,
                         scenario_text="{controller: {refine: particle_filter, "
                                       "reidentify: {after: 2}}}",
                         run_dir=str(tmp_path / "run"))
    record = writing.execute_run(job)["record"]
    assert record["error"] == "RuntimeError: stop before simulating"
    scenario = seen["scenario"]
    assert seen["object"] == "blue_oval" and seen["step"] == convergence.ORACLE_STEP
    assert scenario.prior_file == str(tmp_path / "run" / "oracle_prior.npz")
    assert scenario.controller.refine == "rls" and scenario.controller.reidentify.after == 0
    np.testing.assert_allclose(InverseJacobianPrior.load(scenario.prior_file).mean,
                               np.linalg.pinv(JACOBIAN))
    with pytest.raises(ValueError, match="oracle runs are for task space 'position'"):
        writing.run_writing(objects="blue_oval", paths="letter_C", seeds=1,
                            scenario_text="{task_space: pose}", oracle=True)
