"""Chunked, resumable, parallel prior sampling and its command line."""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json

import numpy as np
import pytest
from scipy.stats import norm

from ijpf_drake.cli import main
from ijpf_drake.core.prior import InverseJacobianPrior
from ijpf_drake.prior_sampling.runner import (
    PriorSamplingConfig,
    build_prior,
    chunk_rng,
    default_output,
    inverse_jacobians,
    sample_jacobians,
)
from tests.command_line import BadInput

SMALL = PriorSamplingConfig(n_samples=300, seed=11, chunk_size=100)


@pytest.fixture(scope="module")
def reference(model, tmp_path_factory):
    workdir = tmp_path_factory.mktemp("reference")
    return sample_jacobians(SMALL, workdir=workdir, workers=1, progress=False, model=model)


def test_small_run_gives_a_valid_prior_that_loads(reference, tmp_path):
    assert reference.shape == (300, 6, 3) and np.isfinite(reference).all()
    for task_space, d in (("position", 3), ("pose", 6)):
        prior = build_prior(reference, config=SMALL, task_space=task_space, command="test")
        path = tmp_path / f"{task_space}.npz"
        prior.save(path)
        loaded = InverseJacobianPrior.load(path, n_motors=3, n_task=d)
        np.testing.assert_array_equal(loaded.mean, prior.mean)
        assert loaded.metadata.n_samples == 300
        assert loaded.metadata.perturbation_rad == 0.00025
        assert loaded.metadata.hand == "yale_model_o"
        assert "command: test" in loaded.metadata.method
        samples = inverse_jacobians(reference, task_space=task_space)
        np.testing.assert_allclose(loaded.mean, np.median(samples, axis=0))  # central90 default
        low, high = np.percentile(samples, [5.0, 95.0], axis=0)
        # The std of the normal distribution whose central 90 % interval that is.
        np.testing.assert_allclose(loaded.std, (high - low) / (2 * norm.ppf(0.95)))
        # J+ is a left inverse of J: J+ J = I for each sample.
        product = samples @ reference[:, :d]
        np.testing.assert_allclose(product, np.broadcast_to(np.eye(3), product.shape),
                                   atol=1e-6)


def test_resumed_run_equals_the_uninterrupted_one(reference, model, tmp_path):
    finished = []

    def interrupt(index):
        finished.append(index)
        if len(finished) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sample_jacobians(SMALL, workdir=tmp_path, workers=1, progress=False,
                         on_chunk=interrupt, model=model)
    assert sorted(path.name for path in tmp_path.glob("chunk_*.npz")) == [
        "chunk_00000.npz", "chunk_00001.npz"]
    resumed = []
    result = sample_jacobians(SMALL, workdir=tmp_path, workers=1, progress=False,
                              on_chunk=resumed.append, model=model)
    assert resumed == [2]
    np.testing.assert_array_equal(result, reference)


def test_result_does_not_depend_on_the_workers(reference, model, tmp_path):
    with concurrent.futures.ThreadPoolExecutor(max_workers=3) as executor:
        threaded = sample_jacobians(SMALL, workdir=tmp_path / "threads", executor=executor,
                                    progress=False, model=model)
    np.testing.assert_array_equal(threaded, reference)
    processes = sample_jacobians(SMALL, workdir=tmp_path / "processes", workers=2,
                                 progress=False, model=model)
    np.testing.assert_array_equal(processes, reference)


def test_chunks_are_seeded_by_spawned_seed_sequences():
    spawned = np.random.SeedSequence(11).spawn(3)[2]
    np.testing.assert_array_equal(np.random.default_rng(spawned).random(4),
                                  chunk_rng(11, 2).random(4))


def test_seed_changes_the_samples(reference, model, tmp_path):
    other = sample_jacobians(dataclasses.replace(SMALL, seed=12), workdir=tmp_path,
                             workers=1, progress=False, model=model)
    assert not np.allclose(other, reference)


def test_workdir_of_another_configuration_is_refused(reference, model, tmp_path):
    sample_jacobians(dataclasses.replace(SMALL, n_samples=100), workdir=tmp_path, workers=1,
                     progress=False, model=model)
    with pytest.raises(ValueError, match="another configuration"):
        sample_jacobians(SMALL, workdir=tmp_path, workers=1, progress=False, model=model)


@pytest.mark.parametrize("field, value, match", [
    ("hand", "shadow_hand", "unknown hand 'shadow_hand'"),
    ("perturbation", 0.0, "perturbation"),
    ("perturbation", -0.00025, "perturbation"),
    ("n_samples", 1, "n_samples must be an integer >= 2"),
    ("derivative", "secant", "unknown derivative"),
    ("chunk_size", 0, "chunk_size"),
])
def test_bad_configuration_is_rejected(field, value, match):
    with pytest.raises(ValueError, match=match):
        PriorSamplingConfig(**{field: value})


def test_prior_sample_command(tmp_path, capsys):
    out = tmp_path / "prior.npz"
    code = main(["prior", "sample", "--source", "quasi_static", "--task_space", "pose",
                 "--samples", "200", "--seed", "3",
                 "--out", str(out), "--workdir", str(tmp_path / "chunks"), "--workers", "1",
                 "--chunk_size", "100", "--derivative", "implicit", "--no_progress", "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["samples"] == 200
    prior = InverseJacobianPrior.load(out, n_motors=3, n_task=6)
    assert "ijpf prior sample --task_space pose --samples 200 --seed 3" in prior.metadata.method
    assert prior.metadata.extra["config"]["derivative"] == "implicit"
    assert prior.metadata.extra["statistic"] == "central90"
    assert "--statistic central90 --source quasi_static" in prior.metadata.method


def test_quasi_static_prior_without_out_leaves_the_shipped_prior_alone(tmp_path, monkeypatch):
    shipped = default_output("pose")
    before = shipped.read_bytes()
    monkeypatch.chdir(tmp_path)
    code = main(["prior", "sample", "--source", "quasi_static", "--task_space", "pose",
                 "--samples", "200", "--seed", "3", "--workdir", str(tmp_path / "chunks"),
                 "--workers", "1", "--chunk_size", "100", "--derivative", "implicit",
                 "--no_progress", "--json"])
    assert code == 0
    assert shipped.read_bytes() == before
    written = tmp_path / "out" / "priors" / "model_o_pose_quasi_static.npz"
    prior = InverseJacobianPrior.load(written, n_motors=3, n_task=6)
    assert "--source quasi_static" in prior.metadata.method


def test_prior_sample_command_passes_the_contact_stiffnesses(tmp_path, capsys):
    out = tmp_path / "prior.npz"
    code = main(["prior", "sample", "--source", "quasi_static", "--samples", "200",
                 "--contact_stiffness", "1e5", "--contact_rotational_stiffness", "3",
                 "--out", str(out), "--workdir", str(tmp_path / "chunks"), "--workers", "1",
                 "--chunk_size", "100", "--derivative", "implicit", "--no_progress", "--json"])
    assert code == 0
    prior = InverseJacobianPrior.load(out, n_motors=3, n_task=3)
    quasi_static = prior.metadata.extra["config"]["quasi_static"]
    assert quasi_static["contact_stiffness"] == 1e5
    assert quasi_static["contact_rotational_stiffness"] == 3.0
    assert "--contact_stiffness 100000.0 --contact_rotational_stiffness 3.0" in (
        prior.metadata.method)
    BadInput(capsys, ["prior", "sample", "--source", "quasi_static", "--samples", "200",
                      "--contact_rotational_stiffness", "-1", "--out", str(out),
                      "--workdir", str(tmp_path / "other"), "--no_progress"],
             "contact_rotational_stiffness")


def test_prior_sample_command_passes_the_passive_joints(tmp_path, capsys):
    out = tmp_path / "prior.npz"
    code = main(["prior", "sample", "--source", "quasi_static", "--samples", "200",
                 "--passive_joints", "on", "--out", str(out),
                 "--workdir", str(tmp_path / "chunks"), "--workers", "1",
                 "--chunk_size", "100", "--derivative", "implicit", "--no_progress", "--json"])
    assert code == 0
    prior = InverseJacobianPrior.load(out, n_motors=3, n_task=3)
    assert prior.metadata.extra["config"]["quasi_static"]["passive_joints"] is True
    assert "--contact_rotational_stiffness 30.0 --passive_joints on --chunk_size" in (
        prior.metadata.method)
    BadInput(capsys, ["prior", "sample", "--source", "quasi_static", "--samples", "200",
                      "--contact_model", "point", "--passive_joints", "on", "--out", str(out),
                      "--workdir", str(tmp_path / "other"), "--no_progress"],
             "passive_joints needs contact_model 'compliant'")
    BadInput(capsys, ["prior", "sample", "--source", "quasi_static", "--passive_joints", "yes",
                      "--out", str(out), "--no_progress"],
             "argument --passive_joints: invalid choice: 'yes'")


def test_prior_sample_command_rejects_one_sample(tmp_path, capsys):
    BadInput(capsys, ["prior", "sample", "--source", "quasi_static", "--samples", "1",
                      "--out", str(tmp_path / "p.npz"),
                      "--workdir", str(tmp_path), "--no_progress"],
             "n_samples")


def test_bench_prior_command(capsys):
    code = main(["bench", "prior", "--samples", "200", "--chunk_size", "100", "--workers", "1",
                 "--no_progress", "--json"])
    assert code == 0
    record = json.loads(capsys.readouterr().out)
    assert record["samples"] == 200
    assert record["seconds"] > 0
    assert record["samples_per_s"] == pytest.approx(200 / record["seconds"])
