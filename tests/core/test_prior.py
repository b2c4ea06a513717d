"""Tests of ijpf_drake.core.prior: validation, sampling statistics, save/load."""

import dataclasses
import json

import numpy as np
import pytest

from ijpf_drake.core.prior import FORMAT_VERSION, InverseJacobianPrior, PriorMetadata


def make_metadata(task_space="position", **changes):
    fields = dict(
        hand="yale_model_o",
        task_space=task_space,
        units="rad/m",
        n_samples=500_000,
        perturbation_rad=0.00025,
        method="ijpf prior sample --samples 500000",
        extra={"seed": 7, "objects": ["cuboid", "pear"]},
    )
    fields.update(changes)
    return PriorMetadata(**fields)


def make_prior(task_space="position", seed=0):
    rng = np.random.default_rng(seed)
    d = 3 if task_space == "position" else 6
    mean = rng.normal(scale=30.0, size=(3, d))
    std = rng.uniform(1.0, 10.0, size=(3, d))
    return InverseJacobianPrior(mean=mean, std=std, metadata=make_metadata(task_space))


def write_npz(path, **arrays):
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)


def good_arrays(prior):
    return dict(
        mean=prior.mean,
        std=prior.std,
        metadata=np.array(prior.metadata.to_json()),
        format_version=np.array(FORMAT_VERSION),
    )


def test_properties_and_read_only_arrays():
    prior = make_prior("pose")
    assert prior.shape == (3, 6)
    assert (prior.n_motors, prior.n_task, prior.task_space) == (3, 6, "pose")
    assert prior.mean.dtype == np.float64 and prior.std.dtype == np.float64
    with pytest.raises(ValueError):
        prior.mean[0, 0] = 1.0
    with pytest.raises(ValueError):
        prior.std[0, 0] = 1.0
    assert "pose" in repr(prior)


def test_constructor_copies_input():
    mean = np.ones((3, 3))
    prior = InverseJacobianPrior(mean=mean, std=np.ones((3, 3)), metadata=make_metadata())
    mean[0, 0] = 5.0
    assert prior.mean[0, 0] == 1.0


@pytest.mark.parametrize(
    ("mean", "std", "task_space", "message"),
    [
        (np.ones((3, 3)), np.ones((3, 6)), "position", "same"),
        (np.ones(3), np.ones(3), "position", "2-D"),
        (np.ones((3, 3)), np.ones((3, 3)), "pose", "needs 6 columns"),
        (np.ones((3, 6)), np.ones((3, 6)), "position", "needs 3 columns"),
        (np.full((3, 3), np.nan), np.ones((3, 3)), "position", "mean has non-finite"),
        (np.ones((3, 3)), np.full((3, 3), np.inf), "position", "std has non-finite"),
        (np.ones((3, 3)), np.zeros((3, 3)), "position", r"std must be > 0.*std\[0, 0\] = 0.0"),
        (np.ones((3, 3)), -np.ones((3, 3)), "position", "std must be > 0"),
    ],
)
def test_constructor_rejects(mean, std, task_space, message):
    with pytest.raises(ValueError, match=message):
        InverseJacobianPrior(mean=mean, std=std, metadata=make_metadata(task_space))


def test_constructor_requires_metadata_and_keywords():
    with pytest.raises(ValueError, match="PriorMetadata"):
        InverseJacobianPrior(mean=np.ones((3, 3)), std=np.ones((3, 3)), metadata={})
    with pytest.raises(TypeError):
        InverseJacobianPrior(np.ones((3, 3)), np.ones((3, 3)), make_metadata())


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"task_space": "orientation"}, "unknown task space"),
        ({"hand": 3}, "hand must be a str"),
        ({"n_samples": -1}, "n_samples"),
        ({"n_samples": 2.5}, "n_samples"),
        ({"perturbation_rad": float("nan")}, "perturbation_rad"),
        ({"perturbation_rad": -1e-4}, "perturbation_rad"),
        ({"extra": {"bad": object()}}, "JSON-serialisable"),
        ({"extra": {"bad": float("inf")}}, "JSON-serialisable"),
        ({"extra": [1, 2]}, "must be a dict"),
    ],
)
def test_metadata_rejects(changes, message):
    with pytest.raises(ValueError, match=message):
        make_metadata(**changes)


def test_metadata_extra_is_copied_and_json_round_trips():
    extra = {"seed": 7}
    metadata = make_metadata(extra=extra)
    extra["seed"] = 8
    assert metadata.extra == {"seed": 7}
    assert PriorMetadata.from_json(metadata.to_json()) == metadata
    with pytest.raises(ValueError, match="missing fields"):
        PriorMetadata.from_json(json.dumps({"hand": "x"}))
    with pytest.raises(ValueError, match="not valid JSON"):
        PriorMetadata.from_json("{")


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_sample_statistics(dtype):
    prior = make_prior("pose", seed=1)
    n = 20_000
    draws = prior.sample(n, np.random.default_rng(2), dtype=dtype)
    assert draws.shape == (n, 3, 6) and draws.dtype == dtype
    # Mean within 4 standard errors, std within 4 of its standard error.
    standard_error = prior.std / np.sqrt(n)
    assert np.all(np.abs(draws.mean(axis=0) - prior.mean) < 4 * standard_error)
    std_error = prior.std / np.sqrt(2 * (n - 1))
    assert np.all(np.abs(draws.std(axis=0, ddof=1) - prior.std) < 4 * std_error)
    # Entries are independent: the sample correlation of two entries is small.
    flat = draws.reshape(n, -1).astype(np.float64)
    correlation = np.corrcoef(flat, rowvar=False)
    off_diagonal = correlation[~np.eye(18, dtype=bool)]
    assert np.abs(off_diagonal).max() < 4.5 / np.sqrt(n)


def test_sample_is_seeded():
    prior = make_prior()
    first = prior.sample(5, np.random.default_rng(3))
    second = prior.sample(5, np.random.default_rng(3))
    np.testing.assert_array_equal(first, second)
    assert not np.array_equal(first, prior.sample(5, np.random.default_rng(4)))


@pytest.mark.parametrize(
    ("n", "rng", "dtype", "message"),
    [
        (0, np.random.default_rng(0), np.float64, "n must be an integer >= 1"),
        (2.0, np.random.default_rng(0), np.float64, "n must be an integer >= 1"),
        (True, np.random.default_rng(0), np.float64, "n must be an integer >= 1"),
        (3, np.random.RandomState(0), np.float64, "numpy.random.Generator"),
        (3, 0, np.float64, "numpy.random.Generator"),
        (3, np.random.default_rng(0), np.int32, "float64 or float32"),
    ],
)
def test_sample_rejects(n, rng, dtype, message):
    with pytest.raises(ValueError, match=message):
        make_prior().sample(n, rng, dtype=dtype)


def test_from_samples():
    rng = np.random.default_rng(5)
    samples = rng.normal(loc=2.0, scale=3.0, size=(50, 3, 6))
    prior = InverseJacobianPrior.from_samples(samples, metadata=make_metadata("pose"))
    np.testing.assert_allclose(prior.mean, samples.mean(axis=0))
    np.testing.assert_allclose(prior.std, samples.std(axis=0, ddof=1))
    assert prior.metadata.n_samples == 50
    assert prior.metadata.hand == "yale_model_o"


def test_from_samples_robust_ignores_heavy_tails():
    rng = np.random.default_rng(6)
    samples = rng.normal(loc=2.0, scale=3.0, size=(20_000, 3, 3))
    # One sample in a hundred is a pseudo-inverse of a nearly singular Jacobian.
    outliers = rng.random(samples.shape[0]) < 0.01
    samples[outliers] *= 1e6
    robust = InverseJacobianPrior.from_samples(samples, metadata=make_metadata("position"),
                                               statistic="robust")
    np.testing.assert_allclose(robust.mean, 2.0, atol=0.15)
    np.testing.assert_allclose(robust.std, 3.0, rtol=0.06)
    assert robust.metadata.extra["statistic"] == "robust"
    moments = InverseJacobianPrior.from_samples(samples, metadata=make_metadata("position"))
    assert np.all(moments.std > 1e4)
    assert moments.metadata.extra["statistic"] == "moments"
    central = InverseJacobianPrior.from_samples(samples, metadata=make_metadata("position"),
                                                statistic="central90")
    np.testing.assert_allclose(central.mean, robust.mean)
    np.testing.assert_allclose(central.std, 3.0, rtol=0.06)
    with pytest.raises(ValueError, match=r"unknown statistic 'mode'.*'moments', 'robust'"):
        InverseJacobianPrior.from_samples(samples, metadata=make_metadata("position"),
                                          statistic="mode")


def test_central90_keeps_a_minority_group_inside_the_spread():
    rng = np.random.default_rng(7)
    samples = rng.normal(loc=0.0, scale=1.0, size=(8_000, 3, 3))
    # One object in eight has one entry far from the others'.
    samples[:1_000, 2, 0] += 20.0
    metadata = make_metadata("position")
    robust = InverseJacobianPrior.from_samples(samples, metadata=metadata, statistic="robust")
    central = InverseJacobianPrior.from_samples(samples, metadata=metadata, statistic="central90")
    assert abs(20.0 - robust.mean[2, 0]) > 5 * robust.std[2, 0]
    assert abs(20.0 - central.mean[2, 0]) < 3.5 * central.std[2, 0]
    np.testing.assert_allclose(central.std[0], 1.0, rtol=0.1)


@pytest.mark.parametrize(
    ("samples", "message"),
    [
        (np.ones((3, 3)), r"shape \(n, n_motors, n_task\)"),
        (np.ones((1, 3, 3)), "at least 2"),
        (np.full((4, 3, 3), np.nan), "non-finite"),
        (np.ones((4, 3, 3)), "std must be > 0"),
        (np.random.default_rng(0).normal(size=(4, 3, 6)), "needs 3 columns"),
    ],
)
def test_from_samples_rejects(samples, message):
    with pytest.raises(ValueError, match=message):
        InverseJacobianPrior.from_samples(samples, metadata=make_metadata("position"))


def test_check_shape():
    prior = make_prior("pose")
    prior.check_shape(n_motors=3, n_task=6)
    message = r"prior has shape \(3, 6\) \(task space 'pose'\) but the hand needs \(3, 3\)"
    with pytest.raises(ValueError, match=message):
        prior.check_shape(n_motors=3, n_task=3)
    with pytest.raises(ValueError, match=r"needs \(4, 6\)"):
        prior.check_shape(n_motors=4, n_task=6)


def test_with_std_scaled():
    prior = make_prior()
    wider = prior.with_std_scaled(2.0).with_std_scaled(1.5)
    np.testing.assert_allclose(wider.std, prior.std * 3.0)
    np.testing.assert_array_equal(wider.mean, prior.mean)
    assert wider.metadata.extra["std_scale"] == 3.0
    assert "std_scale" not in prior.metadata.extra
    for bad in (0.0, -1.0, float("nan"), float("inf"), "2"):
        with pytest.raises(ValueError, match="factor must be a finite number > 0"):
            prior.with_std_scaled(bad)


@pytest.mark.parametrize("task_space", ["position", "pose"])
def test_save_load_round_trip(tmp_path, task_space):
    prior = make_prior(task_space, seed=3)
    path = tmp_path / "prior.npz"
    prior.save(path)
    loaded = InverseJacobianPrior.load(path)
    np.testing.assert_array_equal(loaded.mean, prior.mean)
    np.testing.assert_array_equal(loaded.std, prior.std)
    assert loaded.metadata == prior.metadata
    assert dataclasses.asdict(loaded.metadata)["extra"] == {
        "seed": 7,
        "objects": ["cuboid", "pear"],
    }
    again = InverseJacobianPrior.load(str(path), n_motors=3, n_task=prior.n_task)
    np.testing.assert_array_equal(again.mean, prior.mean)


def test_save_uses_the_name_as_given(tmp_path):
    path = tmp_path / "prior.data"
    make_prior().save(path)
    assert path.exists() and not (tmp_path / "prior.data.npz").exists()
    InverseJacobianPrior.load(path)


def test_load_missing_file_names_it(tmp_path):
    path = tmp_path / "nowhere.npz"
    with pytest.raises(FileNotFoundError, match="nowhere.npz"):
        InverseJacobianPrior.load(path)


def test_load_wrong_shape_for_hand(tmp_path):
    path = tmp_path / "pose.npz"
    make_prior("pose").save(path)
    with pytest.raises(ValueError, match=r"pose.npz.*shape \(3, 6\).*needs \(3, 3\)"):
        InverseJacobianPrior.load(path, n_motors=3, n_task=3)
    with pytest.raises(ValueError, match=r"needs \(2, 6\)"):
        InverseJacobianPrior.load(path, n_motors=2)


def corrupt(prior, **changes):
    arrays = good_arrays(prior)
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    return arrays


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"mean": None}, r"missing the keys \['mean'\]"),
        (
            {"metadata": None, "format_version": None},
            r"missing the keys \['metadata', 'format_version'\]",
        ),
        ({"format_version": np.array(2)}, "format_version 2"),
        ({"format_version": np.array(1.0)}, "non-integer format_version"),
        ({"mean": np.full((3, 3), np.nan)}, "mean has non-finite"),
        ({"std": np.zeros((3, 3))}, "std must be > 0"),
        ({"std": np.ones((3, 4))}, "same"),
        ({"mean": np.ones((3, 6)), "std": np.ones((3, 6))}, "needs 3 columns"),
        ({"metadata": np.array("{not json")}, "not valid JSON"),
        ({"metadata": np.array(3)}, "metadata must be a JSON string"),
        ({"metadata": np.array(json.dumps({"hand": "x"}))}, "missing fields"),
    ],
)
def test_load_rejects_bad_contents(tmp_path, changes, message):
    path = tmp_path / "bad.npz"
    write_npz(path, **corrupt(make_prior(), **changes))
    with pytest.raises(ValueError, match=message) as error:
        InverseJacobianPrior.load(path)
    assert "bad.npz" in str(error.value)


def test_load_rejects_files_that_are_not_archives(tmp_path):
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(ValueError, match="text.npz.*not a readable .npz archive"):
        InverseJacobianPrior.load(text)
    single = tmp_path / "single.npy"
    np.save(single, np.ones(3))
    with pytest.raises(ValueError, match="single.npy.*single array"):
        InverseJacobianPrior.load(single)
