"""Smoke tests of ``ijpf bench filter`` (tiny runs; timings are never asserted)."""

from __future__ import annotations

import importlib.util
import json
import math
import re

import numba
import pytest

from ijpf_drake import cli
from ijpf_drake.core import _torch_backend
from tests.experiments.command_input import Refuses

REQUIRED_KEYS = {
    "particles", "dims", "dtype", "backend", "device", "threads", "iterations", "repeats",
    "hz_median", "hz_min", "hz_max", "hz_iqr", "reference_iterations",
    "reference_hz_median", "reference_hz_min", "reference_hz_max", "speedup",
}


def _run(capsys, argv):
    assert cli.main(["bench", "filter", *argv]) == 0
    return capsys.readouterr().out


def test_tiny_json_run_has_sane_records(capsys, tmp_path):
    page = tmp_path / "bench_filter.md"
    out = _run(capsys, ["--particles", "1000", "--dims", "3", "--iterations", "50",
                        "--repeats", "2", "--reference_iterations", "20", "--json",
                        "--report", str(page)])
    records = json.loads(out, parse_constant=lambda c: pytest.fail(f"not strict: {c}"))
    text = page.read_text()
    assert text.startswith("# Particle-filter iterations per second\n")
    assert "| hand parameters | sha256 `" in text
    assert re.search(r"\| 1000 \| 3 \| classic \| numba \|", text), text
    assert isinstance(records, list) and len(records) == 1
    record = records[0]
    assert REQUIRED_KEYS <= record.keys()
    assert record["particles"] == 1000 and record["dims"] == 3
    assert record["dtype"] == "float32" and record["backend"] == "numba"
    assert record["variant"] == "classic"
    assert record["iterations"] == 50 and record["reference_iterations"] == 20
    for key in ("hz_median", "hz_min", "hz_max", "reference_hz_median", "speedup"):
        assert math.isfinite(record[key]) and record[key] > 0, key
    assert record["hz_min"] <= record["hz_median"] <= record["hz_max"]
    assert record["hz_iqr"] >= 0 and record["threads"] >= 1


def test_table_float64_and_one_thread(capsys):
    threads = numba.get_num_threads()
    try:
        out = _run(capsys, ["--particles", "600", "--dims", "6", "--iterations", "10",
                            "--repeats", "1", "--reference_iterations", "5", "--dtype",
                            "float64", "--threads", "1", "--no_progress"])
    finally:
        numba.set_num_threads(threads)
    assert "dtype=float64, 1 threads" in out and "speed-up" in out
    assert re.search(r"600\s+6 \|\s+10 .*\|\s+5 ", out), out


def test_study_runs_and_reports_every_variant(capsys, tmp_path):
    page = tmp_path / "study.md"
    out = _run(capsys, ["--study", "--study_seeds", "1", "--study_particles", "300",
                        "--study_updates", "3", "--json", "--no_progress", "--report", str(page)])
    # Strict JSON: the exact posterior's converged fraction (none) is null, not NaN.
    records = json.loads(out, parse_constant=lambda c: pytest.fail(f"not strict: {c}"))
    assert {r["converged_fraction"] for r in records if r["weighting"] == "exact"} == {None}
    assert "| pose | exact | - | gaussian | 4 |" in page.read_text()
    variants = {(r["task_space"], r["weighting"], r["jitter"], r["likelihood"])
                for r in records}
    # Per task space: 3 per-motor (Gaussian) + 6 joint variants + the exact posterior.
    assert len(variants) == len(records) == 2 * (3 + 3 * 2 + 1)
    assert ("pose", "exact", "-", "gaussian") in variants
    for r in records:
        assert 0.0 <= r["failure_rate"] <= r["above_10_percent"] <= 1.0 and r["runs"] == 4


def test_weighting_option_reaches_the_filter_and_the_record(capsys):
    out = _run(capsys, ["--particles", "600", "--dims", "3", "--iterations", "5",
                        "--repeats", "1", "--reference_iterations", "3", "--weighting",
                        "joint", "--json", "--no_progress"])
    assert json.loads(out)[0]["weighting"] == "joint"
    out = _run(capsys, ["--particles", "600", "--dims", "3", "--iterations", "5",
                        "--repeats", "1", "--reference_iterations", "3", "--no_progress"])
    assert "weighting='per_motor'" in out


def test_the_tempered_variant_runs_on_both_task_spaces(capsys):
    out = _run(capsys, ["--particles", "600", "--dims", "3", "6", "--iterations", "5",
                        "--repeats", "1", "--reference_iterations", "3", "--variant",
                        "tempered", "--json", "--no_progress"])
    records = json.loads(out)
    assert [(r["variant"], r["dims"]) for r in records] == [("tempered", 3), ("tempered", 6)]
    assert all(r["hz_median"] > 0 for r in records)


def test_bad_options_are_refused():
    Refuses(["bench", "filter", "--iterations", "0", "--no_progress"],
            "iterations must be >= 1, got 0")
    Refuses(["bench", "filter", "--threads", "0", "--no_progress"], "threads must be from 1 to")


@pytest.mark.skipif(importlib.util.find_spec("torch") is None,
                    reason="PyTorch is not installed (pip install -e '.[gpu]')")
def test_the_torch_backend_runs_on_its_device(capsys):
    import torch

    threads = torch.get_num_threads()
    try:
        out = _run(capsys, ["--backend", "torch", "--particles", "700", "--dims", "6",
                            "--iterations", "5", "--repeats", "1", "--reference_iterations",
                            "3", "--threads", "1", "--json", "--no_progress"])
    finally:
        torch.set_num_threads(threads)
    record = json.loads(out)[0]
    assert record["backend"] == "torch" and record["particles"] == 700
    if torch.cuda.is_available():
        assert record["device"].startswith("cuda:0 (") and record["threads"] is None
    else:
        assert record["device"] == "cpu" and record["threads"] == 1
    assert math.isfinite(record["hz_median"]) and record["hz_median"] > 0
    out = _run(capsys, ["--backend", "torch", "--device", "cpu", "--particles", "600",
                        "--dims", "3", "--iterations", "3", "--repeats", "1",
                        "--reference_iterations", "2", "--no_progress"])
    assert "backend='torch'" in out and "threads)" in out


def test_the_torch_backend_without_torch_is_one_line(monkeypatch):
    monkeypatch.setattr(_torch_backend, "torch", None)
    assert Refuses(["bench", "filter", "--backend", "torch", "--no_progress"], "PyTorch") == (
        "backend='torch' needs PyTorch, which is not installed: "
        "pip install -e '.[gpu]' (or pip install torch)")
    Refuses(["bench", "filter", "--device", "cuda", "--no_progress"],
            "device cuda needs backend torch")
