"""Priors and experiments on a Dask cluster give what the local process pool gives.

The cluster tests need Dask's distributed scheduler (``pip install -e
".[cluster]"``, which .ci/run installs) and are skipped without it; they share
one two-worker ``LocalCluster``.
"""

import argparse
import json

import numpy as np
import pytest

from ijpf_drake import cluster, commands
from ijpf_drake.experiments import common
from ijpf_drake.experiments.writing import run_writing
from ijpf_drake.prior_sampling.dynamic import DynamicSamplerConfig, random_grasps
from ijpf_drake.prior_sampling.runner import PriorSamplingConfig, sample_jacobians
from ijpf_drake.prior_sampling.validation import measure_grasps

# A run that grasps, identifies and takes its first control steps (control
# starts about 4.3 s after the grasp in the main job).
# The classic filter on the paper's walk of moves, 10 samples a pose: identified in
# a few simulated seconds (the default tempered filter's 30-sample returning moves
# take about 15).
SHORT_RUN = ("{duration: 5.5, filter: {variant: classic}, "
             "exploration: {pattern: walk, average_samples: 10}}")


@pytest.mark.parametrize("text", ["local:0", "local", "local:-2", "local:x", "slurm:4", ""])
def test_bad_cluster_values_are_refused_in_one_line(text):
    with pytest.raises(ValueError, match=r"--cluster must be local:N.*" + repr(text)):
        cluster.parse_cluster(text)


def test_cluster_options_are_checked_by_the_parser(capsys):
    parser = argparse.ArgumentParser(prog="ijpf prior sample")
    commands.add_cluster_arguments(parser)
    assert parser.parse_args([]).cluster is None
    with pytest.raises(SystemExit):
        parser.parse_args(["--cluster", "local:0"])
    assert "argument --cluster: --cluster must be local:N" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser.parse_args(["--cluster", "local:1", "--scheduler", "tcp://127.0.0.1:8786"])
    assert "not allowed with" in capsys.readouterr().err


def test_no_cluster_is_no_executor():
    with cluster.open_executor() as executor:
        assert executor is None


pytest.importorskip("distributed", reason="Dask's distributed scheduler is not installed "
                    "(the cluster extra: pip install -e '.[cluster]')")


@pytest.fixture(scope="module")
def executor():
    with cluster.open_executor(cluster="local:2") as executor:
        yield executor


def test_an_unreachable_scheduler_ends_the_command_in_one_line(monkeypatch):
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT", 1.0)
    args = argparse.Namespace(scheduler="tcp://127.0.0.1:9", cluster=None)
    with pytest.raises(commands.UsageError) as stop:
        with commands.executor_from_args(args):
            pass
    message = str(stop.value)
    assert message.startswith("cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'")
    assert "\n" not in message


def test_quasi_static_prior_on_the_cluster_equals_the_process_pool_and_resumes(
        tmp_path, executor):
    config = PriorSamplingConfig(n_samples=60, seed=3, chunk_size=15)
    pool = sample_jacobians(config, workdir=tmp_path / "pool", workers=2, progress=False)
    done = []
    on_cluster = sample_jacobians(config, workdir=tmp_path / "cluster", executor=executor,
                                  progress=False, on_chunk=done.append)
    assert sorted(done) == [0, 1, 2, 3]
    np.testing.assert_array_equal(on_cluster, pool)
    # Interrupted after three chunks: only the missing one runs again.
    (tmp_path / "cluster" / "chunk_00002.npz").unlink()
    done.clear()
    resumed = sample_jacobians(config, workdir=tmp_path / "cluster", executor=executor,
                               progress=False, on_chunk=done.append)
    assert done == [2]
    np.testing.assert_array_equal(resumed, pool)


class _NoSubmit:
    """An executor that must not be used (every grasp is cached)."""

    def submit(self, *args, **kwargs):
        raise AssertionError("a cached grasp was measured again")


def test_contact_simulation_grasps_on_the_cluster_equal_the_process_pool_and_resume(
        tmp_path, executor):
    grasps = random_grasps(2, seed=1000)
    config = DynamicSamplerConfig(settle_time=0.1, exploration_settle_time=0.2)  # quick
    pool = measure_grasps(grasps, config=config, workers=2, progress=False)
    on_cluster = measure_grasps(grasps, config=config, executor=executor, progress=False,
                                cache_dir=tmp_path / "partial")
    for ours, theirs in zip(on_cluster, pool):
        assert ours.grasp == theirs.grasp
        np.testing.assert_array_equal(ours.jacobian, theirs.jacobian)
        np.testing.assert_array_equal(ours.pom_pose, theirs.pom_pose)
        assert (ours.closed, ours.held) == (theirs.closed, theirs.held)
    assert sorted(p.name for p in (tmp_path / "partial").iterdir()) == [
        "grasp_000000.npz", "grasp_000001.npz"]
    resumed = measure_grasps(grasps, config=config, executor=_NoSubmit(), progress=False,
                             cache_dir=tmp_path / "partial")
    for ours, theirs in zip(resumed, pool):
        np.testing.assert_array_equal(ours.jacobian, theirs.jacobian)
    # A cached grasp measured with other settings is measured again.
    with pytest.raises(AssertionError, match="measured again"):
        measure_grasps(grasps, config=DynamicSamplerConfig(settle_time=0.15,
                                                           exploration_settle_time=0.2),
                       executor=_NoSubmit(), progress=False, cache_dir=tmp_path / "partial")


def _without_timings(record: dict) -> str:
    """The record but for its wall-clock times and folder, as JSON (NaN equals NaN there)."""
    return json.dumps({key: value for key, value in record.items()
                       if key not in ("wall_seconds", "realtime_rate", "run_dir")},
                      sort_keys=True, default=repr)


def test_a_writing_sweep_on_the_cluster_equals_the_process_pool(tmp_path, executor):
    options = dict(objects="yellow_cylinder", paths="letter_I", seeds=2,
                   scenario_text=SHORT_RUN, progress=False, figures=False)
    pool = run_writing(out=tmp_path / "pool", workers=2, **options)
    # The cluster's runs also write their Meshcat replays (which change nothing).
    on_cluster = run_writing(out=tmp_path / "cluster", executor=executor, replay_html=True,
                             **options)
    assert [r["seed"] for r in on_cluster.records] == [0, 1]
    assert all(r["error"] is None for r in on_cluster.records)
    assert all(r["control_steps"] > 0 for r in on_cluster.records)  # it wrote some of the I
    assert ([_without_timings(r) for r in on_cluster.records]
            == [_without_timings(r) for r in pool.records])
    for ours, theirs in zip(on_cluster.runs, pool.runs):
        np.testing.assert_array_equal(ours["step_errors_mm"], theirs["step_errors_mm"])
        np.testing.assert_array_equal(ours["estimate"], theirs["estimate"])
    # Each run's folder came back from its worker and is where the record says.
    for record in on_cluster.records:
        assert record["run_dir"].startswith(str(tmp_path / "cluster" / "runs"))
        summary = json.loads((tmp_path / "cluster" / "runs" / record["run_dir"].rsplit(
            "/", 1)[-1] / "summary.json").read_text())
        assert summary["iterations"] == record["iterations"]
        assert (tmp_path / "cluster" / "runs" / record["run_dir"].rsplit("/", 1)[-1]
                / "replay.html").stat().st_size > 1e6
    assert not (tmp_path / "cluster" / ".resume").exists()
    assert not any((tmp_path / "pool" / "runs").rglob("replay.html"))


def _fails_on_two(value: int) -> int:
    if value == 2:
        raise ValueError("two is not allowed")
    return value * 10


def _tenfold(value: int) -> int:
    return value * 10


def test_a_failing_job_is_retried_then_reported_with_its_chunk(executor):
    with pytest.raises(cluster.ChunkFailed,
                       match=r"tests job 1 \(2\) failed on 3 tries: ValueError: two is not"):
        common.run_jobs(_fails_on_two, [1, 2, 3], executor=executor, progress=False,
                        description="tests")


class _Counting:
    """Counts the jobs submitted to an executor."""

    def __init__(self, executor):
        self.executor = executor
        self.submitted = 0

    def submit(self, *args, **kwargs):
        self.submitted += 1
        return self.executor.submit(*args, **kwargs)


def test_jobs_resume_from_the_kept_results(tmp_path, executor):
    resume = tmp_path / "resume"
    assert common.run_jobs(_tenfold, [1, 2, 3], executor=executor, progress=False,
                           resume_dir=resume) == [10, 20, 30]
    kept = sorted(resume.iterdir())
    assert len(kept) == 3
    assert common.run_jobs(_tenfold, [1, 2, 3], executor=_NoSubmit(), progress=False,
                           resume_dir=resume) == [10, 20, 30]
    kept[1].unlink()  # interrupted before job 1 finished
    counting = _Counting(executor)
    assert common.run_jobs(_tenfold, [1, 2, 3], executor=counting, progress=False,
                           resume_dir=resume) == [10, 20, 30]
    assert counting.submitted == 1
    # Other jobs (or another function) do not take the kept results.
    assert common.run_jobs(_tenfold, [4, 2, 3], executor=counting, progress=False,
                           resume_dir=resume) == [40, 20, 30]
    assert counting.submitted == 2


def _dies_the_first_time(marker: str) -> str:
    """Kills its worker process the first time it runs, returns the second time."""
    import os
    import pathlib

    path = pathlib.Path(marker)
    if not path.exists():
        path.write_text("died once")
        os._exit(1)
    return path.read_text()


def test_a_job_whose_worker_dies_runs_again_on_another(tmp_path, executor):
    # Last in this file: the LocalCluster loses a worker (its nanny starts another).
    marker = str(tmp_path / "marker")
    assert common.run_jobs(_dies_the_first_time, [marker], executor=executor,
                           progress=False) == ["died once"]
