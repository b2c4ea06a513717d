"""The torch backend's own tests: its step against a plain NumPy update, its inverse CDF,
its kernel root, its fusion and fallback, and how the scenario and the bench reach it.

The filter's shared tests (tests/core/test_particle_filter.py) run on it too. Everything
here runs on the device ``device="auto"`` picks: a CUDA device where PyTorch sees one
(``scripts/gpu_check.sh``), else the CPU. Without PyTorch the module is skipped.
The tests marked slow compile the step (``torch.compile``; on CUDA also a CUDA graph).
"""

from __future__ import annotations

import copy
import math
import warnings

import numpy as np
import pytest

torch = pytest.importorskip(
    "torch", reason="PyTorch is not installed (pip install -e '.[gpu]'): the torch backend "
                    "is not tested")

from ijpf_drake.core import _torch_backend, resampling  # noqa: E402
from ijpf_drake.core.filters import make_filter  # noqa: E402
from ijpf_drake.core.particle_filter import InverseJacobianParticleFilter  # noqa: E402
from ijpf_drake.core.synthetic import make_move_sequence, make_problem  # noqa: E402
from ijpf_drake.scenario import ApplyScenarioOverrides, Scenario, filter_options  # noqa: E402

CUDA = torch.cuda.is_available()


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """PyTorch on the CPU with one thread (the suite runs a worker per core)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture()
def eager(monkeypatch):
    monkeypatch.setenv(_torch_backend.COMPILE_VARIABLE, "0")


@pytest.fixture()
def fresh_fusion(monkeypatch):
    """A process in which no compiled step has failed yet (restored afterwards)."""
    monkeypatch.setattr(_torch_backend, "_FUSION_FAILED", {})


def _problem(task_space="position", seed=0):
    return make_problem(task_space=task_space, rng=np.random.default_rng([31, seed]))


def _filter(problem, **options):
    arguments = {"n_particles": 2000, "rng": np.random.default_rng(5), **options}
    return InverseJacobianParticleFilter(problem.prior, backend="torch", **arguments)


# ------------------------------------------------- the step against plain NumPy


def _reference_step(pf, cloud, u, chi, uniforms, normals):
    """The update written out in NumPy from the filter's public options and the same draws."""
    n, m, d = cloud.shape
    sigma = pf.sigma
    errors = u - cloud @ chi  # (N, m)
    if pf.chi_noise.any():
        factors = 1.0 + (cloud**2) @ (pf.chi_noise / sigma) ** 2
        terms = -errors**2 / (2 * sigma**2) / factors - 0.5 * np.log(factors)
    else:
        terms = -errors**2 / (2 * sigma**2)
    if pf.weighting == "per_motor":
        log_weights = terms.T
    elif pf.likelihood == "gaussian":
        log_weights = terms.sum(axis=1)[None]
    else:
        log_weights = (-np.linalg.norm(errors, axis=1) / (2 * sigma**2))[None]
    weights = np.stack([resampling.normalise_log_weights(row)[0] for row in log_weights])
    # The roughened jitter shrinks towards the mean with bandwidth h; the others
    # jitter by the whole weighted spread and do not shrink.
    h, shrink = (0.3, math.sqrt(1 - 0.3**2)) if pf.jitter == "roughened" else (1.0, 1.0)
    floor = 1e-3 * pf.prior.std
    points = (np.arange(n) + uniforms) / n
    ancestors = [resampling.inverse_cdf(np.broadcast_to(points[k], (n,)), weights[k])
                 for k in range(weights.shape[0])]
    if pf.weighting == "per_motor":
        mean = np.einsum("kn,nka->ka", weights, cloud)
        centred = cloud - mean
        cov = np.einsum("kn,nka,nkb->kab", weights, centred, centred)
        std = np.sqrt(np.einsum("kaa->ka", cov))
        kernel = h**2 * cov
        if pf.jitter != "paper":
            kernel = kernel + np.stack([np.diag(f**2) for f in floor])
        root = np.linalg.cholesky(kernel)
        moved = np.empty_like(cloud)
        for k in range(m):
            moved[:, k] = (shrink * cloud[ancestors[k], k] + (1 - shrink) * mean[k]
                           + normals[:, k] @ root[k].T)
        ess = min(1 / (w @ w) for w in weights)
        first = np.einsum("kn,nk->k", weights, errors)
        second = np.einsum("kn,nk->k", weights, errors**2)
        mean_error = math.sqrt(second.sum())
        prediction_std = math.sqrt(np.clip(second - first**2, 0, None).sum())
    else:
        w = weights[0]
        mean = np.einsum("n,nka->ka", w, cloud)
        std = np.sqrt(np.einsum("n,nka->ka", w, (cloud - mean) ** 2))
        cov = np.zeros((m, d, d))
        scale = std if pf.jitter == "paper" else np.maximum(h * std, floor)
        moved = shrink * cloud[ancestors[0]] + (1 - shrink) * mean + scale * normals
        ess = 1 / (w @ w)
        mean_error = w @ np.linalg.norm(errors, axis=1)
        spread = errors - w @ errors
        prediction_std = math.sqrt(w @ (spread**2).sum(axis=1))
    stats = np.concatenate([[ess, mean_error, prediction_std], mean.ravel(), std.ravel(),
                            cov.ravel()])
    return moved, stats


STEP_CASES = [
    ("position", "per_motor", "roughened", "gaussian", 0.0, "stratified"),
    ("pose", "per_motor", "floor", "gaussian", 1.0, "stratified"),
    ("position", "per_motor", "paper", "gaussian", 0.0, "systematic"),
    ("pose", "joint", "roughened", "gaussian", 1.0, "systematic"),
    ("position", "joint", "floor", "paper_norm", 0.0, "stratified"),
    ("pose", "joint", "paper", "gaussian", 0.0, "stratified"),
]


@pytest.mark.parametrize(("task_space", "weighting", "jitter", "likelihood", "noise",
                          "scheme"), STEP_CASES)
def test_the_step_is_the_plain_update_with_the_same_draws(task_space, weighting, jitter,
                                                          likelihood, noise, scheme):
    problem = _problem(task_space)
    m, d = problem.prior.shape
    rng = np.random.default_rng(8)
    # With noise = 1 the propagated POM noise adds about 40 % to a particle's variance.
    chi_noise = noise * 0.2 / np.abs(problem.prior.mean).mean()
    pf = _filter(problem, n_particles=1200, dtype=np.float64, sigma=0.3, weighting=weighting,
                 jitter=jitter, likelihood=likelihood, chi_noise=chi_noise, resampling=scheme)
    cloud = problem.prior.mean * (1 + 0.1 * rng.normal(size=(1200, m, d)))
    chi = rng.normal(size=d) / np.abs(problem.prior.mean).mean()
    u = problem.prior.mean @ chi + 0.1 * rng.normal(size=m)
    rows = m if weighting == "per_motor" else 1
    uniforms = rng.random((rows, 1200 if scheme == "stratified" else 1))
    normals = rng.normal(size=(1200, m, d))
    state = pf._cloud
    as_tensor = state._float64
    moved, stats = _torch_backend.step(as_tensor(cloud), as_tensor(np.concatenate([u, chi])),
                                       as_tensor(uniforms), as_tensor(normals),
                                       *state._constants, **state._flags)
    expected_moved, expected_stats = _reference_step(pf, cloud, u, chi, uniforms, normals)
    assert expected_stats[0] > 20  # not a collapsed cloud: the moments mean something
    np.testing.assert_allclose(stats.cpu().numpy(), expected_stats, rtol=1e-9, atol=1e-12)
    # atol: the kernel root of K + 1e-12 max(diag K) I (module docstring) on entries of order 1.
    np.testing.assert_allclose(moved.cpu().numpy(), expected_moved, rtol=1e-9, atol=1e-10)


def _weight_patterns(n, rng):
    sparse = np.where(rng.random(n) < 0.1, rng.random(n), 0.0)
    dominant = np.full(n, 1e-12)
    dominant[rng.integers(n)] = 1.0
    ends_empty = rng.random(n)
    ends_empty[:600] = 0.0
    ends_empty[-400:] = 0.0
    single = np.zeros(n)
    single[-1] = 1.0
    return np.stack([np.ones(n), sparse, dominant, np.exp(-30.0 * rng.random(n) ** 2),
                     ends_empty, single])


@pytest.mark.parametrize("scheme", ["stratified", "systematic"])
def test_the_ancestors_are_the_inverse_cdf_of_every_weight_pattern(scheme):
    # Flat, sparse, on one particle, over 13 decades, zero at both ends, only
    # the last: the same ancestors as resampling.inverse_cdf of the same points,
    # and never a particle of zero weight.
    rng = np.random.default_rng(11)
    n = 1300
    weights = _weight_patterns(n, rng)
    device = _torch_backend.resolve_device("auto")
    for _ in range(20):
        uniforms = rng.random((weights.shape[0], n if scheme == "stratified" else 1))
        ancestors = _torch_backend.ancestors_by_inverse_cdf(
            torch.as_tensor(weights, device=device), torch.as_tensor(uniforms, device=device))
        ancestors = ancestors.cpu().numpy()
        for k, row in enumerate(weights):
            points = np.broadcast_to((np.arange(n) + uniforms[k]) / n, (n,))
            np.testing.assert_array_equal(ancestors[k], resampling.inverse_cdf(points, row),
                                          err_msg=f"weight pattern {k}")
            assert np.all(row[ancestors[k]] > 0.0)


def test_the_written_out_cholesky_is_numpys_and_survives_a_collapsed_row():
    rng = np.random.default_rng(12)
    m, d = 3, 6
    a = rng.normal(size=(m, d, d))
    kernel = a @ a.transpose(0, 2, 1) + 1e-3 * np.eye(d)
    root = _torch_backend.cholesky_rows(torch.as_tensor(kernel)).numpy()
    np.testing.assert_allclose(root, np.linalg.cholesky(kernel), rtol=1e-9, atol=1e-9)
    # A row collapsed onto a line (rank one, no floor) and a row that is all zero.
    singular = kernel.copy()
    singular[1] = np.outer(a[1, 0], a[1, 0])
    singular[2] = 0.0
    floor = torch.zeros((m, d, d), dtype=torch.float64)
    for fused in (True, False):
        repaired = _torch_backend._kernel_root(torch.as_tensor(singular), 1.0, floor,
                                               fused=fused).numpy()
        assert np.isfinite(repaired).all()
        np.testing.assert_allclose(repaired[0], root[0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(repaired[1] @ repaired[1].T, singular[1], rtol=0,
                                   atol=1e-9 * np.abs(singular[1]).max())
        np.testing.assert_array_equal(repaired[2], 0.0)


# ------------------------------------------------------------ device, seeding


def test_auto_is_cuda_where_pytorch_sees_it_else_the_cpu():
    pf = _filter(_problem())
    assert pf.device == ("cuda:0" if CUDA else "cpu")
    assert pf.particles.shape == (2000, 3, 3) and pf.particles.dtype == np.float32
    assert _filter(_problem(), device="cpu").device == "cpu"


@pytest.mark.skipif(CUDA, reason="this machine has a CUDA device")
def test_cuda_without_a_gpu_is_refused():
    with pytest.raises(ValueError, match="device='cuda' but PyTorch .* sees no CUDA device"):
        _filter(_problem(), device="cuda")


def test_a_bad_compile_setting_is_refused(monkeypatch):
    monkeypatch.setenv(_torch_backend.COMPILE_VARIABLE, "sometimes")
    with pytest.raises(ValueError, match="IJPF_TORCH_COMPILE must be 'auto', '1' or '0', "
                                         "got 'sometimes'"):
        _filter(_problem())


def test_the_seed_fixes_the_run_and_a_deep_copy_goes_on_alone(eager):
    problem = _problem("pose")
    u, chi = make_move_sequence(problem, 6, np.random.default_rng(3))
    pf = _filter(problem)
    for k in range(3):
        pf.update(u[k], chi[k])
    twin = copy.deepcopy(pf)
    for k in range(3, 6):
        pf.update(u[k], chi[k])
        twin.update(u[k], chi[k])
    np.testing.assert_array_equal(pf.particles, twin.particles)
    np.testing.assert_array_equal(pf.estimate(), twin.estimate())
    assert pf._cloud._cloud.data_ptr() != twin._cloud._cloud.data_ptr()
    again = _filter(problem)
    for k in range(6):
        again.update(u[k], chi[k])
    np.testing.assert_array_equal(pf.estimate(), again.estimate())


# ------------------------------------------------------------ fusion, fallback


def test_a_step_that_cannot_compile_runs_eagerly_with_the_same_draws(monkeypatch,
                                                                     fresh_fusion):
    # No compiler (or no Triton, or a graph that cannot be captured): one
    # warning, then the eager step with the draws the failed call was given.
    problem = _problem()
    u, chi = make_move_sequence(problem, 4, np.random.default_rng(4))
    monkeypatch.setenv(_torch_backend.COMPILE_VARIABLE, "0")
    reference = _filter(problem)
    for k in range(4):
        reference.update(u[k], chi[k])

    def broken(*arguments, **flags):
        raise RuntimeError("InductorError: no working C++ compiler found")

    monkeypatch.setenv(_torch_backend.COMPILE_VARIABLE, "1")
    monkeypatch.setattr(_torch_backend, "_compiled_step", lambda: broken)
    pf = _filter(problem)
    assert pf._cloud.fused
    with pytest.warns(RuntimeWarning, match="could not compile or capture its step .* "
                                            "no working C\\+\\+ compiler found"):
        pf.update(u[0], chi[0])
    assert not pf._cloud.fused
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for k in range(1, 4):
            pf.update(u[k], chi[k])
    np.testing.assert_array_equal(pf.estimate(), reference.estimate())
    np.testing.assert_array_equal(pf.particles, reference.particles)


@pytest.mark.slow
@pytest.mark.parametrize(("weighting", "jitter", "chi_noise", "task_space"), [
    ("per_motor", "roughened", 0.0, "pose"),
    ("joint", "roughened", 0.0, "position"),
    ("joint", "paper", 1e-5, "position"),
])
def test_the_fused_step_is_the_eager_step(monkeypatch, fresh_fusion, weighting, jitter,
                                          chi_noise, task_space):
    # Compiled (torch.compile; on CUDA also captured as a CUDA graph) against
    # eager with the same draws: the same updates up to rounding.
    problem = _problem(task_space, seed=2)
    u, chi = make_move_sequence(problem, 8, np.random.default_rng(6))
    runs = {}
    for setting in ("0", "1"):
        monkeypatch.setenv(_torch_backend.COMPILE_VARIABLE, setting)
        pf = _filter(problem, n_particles=3000, dtype=np.float64, weighting=weighting,
                     jitter=jitter, chi_noise=chi_noise)
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            records = [pf.update(u[k], chi[k]) for k in range(8)]
        assert pf._cloud.fused == (setting == "1")
        if setting == "1" and CUDA:
            assert pf._cloud._graph is not None
        runs[setting] = pf, records
    (eager_filter, eager_records), (fused_filter, fused_records) = runs["0"], runs["1"]
    for a, b in zip(eager_records, fused_records):
        assert b.effective_sample_size == pytest.approx(a.effective_sample_size, rel=1e-9)
        assert b.spread == pytest.approx(a.spread, rel=1e-9)
    np.testing.assert_allclose(fused_filter.estimate(), eager_filter.estimate(), rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(fused_filter.particles, eager_filter.particles, rtol=1e-9,
                               atol=1e-9)


# ----------------------------------------------------- the scenario, the bench


def test_the_scenario_selects_the_torch_backend_and_its_device():
    scenario = ApplyScenarioOverrides(Scenario(), "{filter: {backend: torch, device: cpu}}")
    options = filter_options(scenario.filter)
    assert options["backend"] == "torch" and options["device"] == "cpu"
    variant = options.pop("variant")
    pf = make_filter(variant, _problem().prior, rng=np.random.default_rng(0),
                     **dict(options, n_particles=100))
    assert pf.backend == "torch" and pf.device == "cpu" and pf.weighting == "joint"
    tempered = ApplyScenarioOverrides(Scenario(), "{filter: {variant: tempered, device: cpu}}")
    with pytest.raises(ValueError, match=r"\['device'\] do not apply to filter.variant "
                                         r"'tempered'"):
        filter_options(tempered.filter)
    bad = ApplyScenarioOverrides(Scenario(), "{filter: {backend: torch, device: tpu}}")
    options = filter_options(bad.filter)
    variant = options.pop("variant")
    with pytest.raises(ValueError, match="unknown device 'tpu'"):
        make_filter(variant, _problem().prior, rng=np.random.default_rng(0), **options)
