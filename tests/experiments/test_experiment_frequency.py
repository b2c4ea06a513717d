"""Table III protocol on a reduced budget, and its PyTorch rows."""

import json
import math

import numpy as np
import pytest

from ijpf_drake.experiments import run_frequency


def test_reduced_frequency_writes_sane_results(tmp_path):
    results = run_frequency(particles=500, iterations=40, repeats=2,
                            implementations="numba,numpy,torch-cuda", out=tmp_path,
                            progress=False)
    records = json.loads((tmp_path / "summary.json").read_text())
    assert [r["implementation"] for r in records] == ["numba", "numpy", "torch-cuda"]
    for record in records[:2]:
        assert record["available"]
        assert len(record["hz"]) == 2
        assert all(math.isfinite(hz) and hz > 0 for hz in record["hz"])
        assert record["hz_mean"] == pytest.approx(np.mean(record["hz"]))
    gpu = records[2]
    if not gpu["available"]:  # the table says so instead of a number
        assert gpu["reason"].startswith("no GPU") and gpu["reason"] in results.tables
    assert "74.92 ± 2.76" in results.tables and "932.64 ± 8.43" in results.tables
    for name in ("tables.md", "timings.csv", "figures/frequency.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_frequency_rejects_bad_options():
    with pytest.raises(ValueError, match="quantum"):
        run_frequency(implementations="quantum", out=None, progress=False)
    with pytest.raises(ValueError, match="repeats"):
        run_frequency(repeats=0, out=None, progress=False)


def test_the_torch_rows_time_the_core_filters_torch_backend(tmp_path):
    # The torch filter is the core filter's backend (its own tests are in
    # tests/core); here the Table III rows run it, on the CPU and, where PyTorch
    # sees a GPU, on CUDA.
    torch = pytest.importorskip(
        "torch", reason="PyTorch is not installed (pip install -e '.[gpu]')")
    results = run_frequency(particles=400, iterations=20, repeats=2,
                            implementations="torch-cpu,torch-cuda", out=tmp_path,
                            progress=False, figures=False)
    cpu, gpu = results.records
    assert cpu["available"] and cpu["threads"] == torch.get_num_threads()
    assert all(math.isfinite(hz) and hz > 0 for hz in cpu["hz"])
    assert gpu["available"] == torch.cuda.is_available()
    if gpu["available"]:
        assert len(gpu["hz"]) == 2 and gpu["device"] == torch.cuda.get_device_name(0)
    else:
        assert gpu["reason"] == f"no GPU: PyTorch {torch.__version__} sees no CUDA device"


def test_the_command_writes_its_page_with_the_figure(tmp_path, capsys):
    from ijpf_drake.cli import main

    page = tmp_path / "results" / "frequency.md"
    assert main(["experiment", "frequency", "--particles", "300", "--iterations", "10",
                 "--repeats", "1", "--implementations", "numpy", "--out", str(tmp_path / "out"),
                 "--no_progress", "--report", str(page)]) == 0
    text = page.read_text()
    assert text.startswith("# Table III: particle-filter frequency\n")
    assert "| hand parameters | sha256 `" in text and "74.92 ± 2.76" in text
    assert "(figures/frequency/frequency.png)" in text
    assert (page.parent / "figures" / "frequency" / "frequency.png").stat().st_size > 0
    [record] = json.loads((tmp_path / "out" / "summary.json").read_text(),
                          parse_constant=lambda c: pytest.fail(f"not strict: {c}"))
    assert record["implementation"] == "numpy" and record["seed"] == 0
    assert "figures in" in capsys.readouterr().err
    assert main(["experiment", "frequency", "--particles", "300", "--iterations", "10",
                 "--repeats", "1", "--implementations", "numpy", "--out", str(tmp_path / "bare"),
                 "--no_progress", "--no_figures"]) == 0
    assert "figures" not in capsys.readouterr().err
    assert not (tmp_path / "bare" / "figures").exists()
