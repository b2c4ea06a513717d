"""Results pages (ijpf_drake.experiments.report): conditions, figures, determinism."""

import dataclasses
import json
import re
import subprocess

import pytest

from ijpf_drake.experiments import report

CONDITIONS = ["command", "commit", "date", "CPU", "OS", "Python", "Drake", "hand parameters"]


def _png(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"\x89PNG\r\n\x1a\n not really an image")
    return path


def test_conditions_name_the_command_commit_machine_and_hand():
    rows = dict(report.conditions("ijpf experiment writing --seeds 1"))
    assert list(rows) == CONDITIONS
    assert rows["command"] == "`ijpf experiment writing --seeds 1`"
    assert re.fullmatch(r"[0-9a-f]{7,}( \(uncommitted changes\))?|unknown \(not a git checkout\)",
                        rows["commit"]), rows["commit"]
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", rows["date"])
    assert "logical cores" in rows["CPU"]
    assert re.search(r"sha256 `[0-9a-f]{12}`", rows["hand parameters"])


def test_the_hand_hash_is_stable_and_follows_the_parameters(monkeypatch):
    from ijpf_drake.sim import model_o_parameters

    first = report.hand_parameters_hash()
    assert re.fullmatch(r"[0-9a-f]{12}", first) and report.hand_parameters_hash() == first
    stiffer = dataclasses.replace(model_o_parameters.MODEL_O, lateral_stiffness=11.0)
    monkeypatch.setattr(model_o_parameters, "MODEL_O", stiffer)
    assert report.hand_parameters_hash() != first


def test_a_page_is_its_inputs_and_nothing_else():
    rows = [("command", "`ijpf bench prior`"), ("date", "2026-01-01 00:00 UTC")]
    page = report.format_page(title="Throughput", rows=rows, body="| a |\n| --- |\n| 1 |",
                              figures=[("figures/x/one.png", "One figure.")])
    assert page == report.format_page(title="Throughput", rows=rows,
                                      body="| a |\n| --- |\n| 1 |",
                                      figures=[("figures/x/one.png", "One figure.")])
    assert page.startswith("# Throughput\n")
    assert "| command | `ijpf bench prior` |" in page and "| 1 |" in page
    assert "![One figure.](figures/x/one.png)\n\nOne figure.\n" in page
    for bad in ({"title": "two\nlines"}, {"figures": [("a.png", "")]},
                {"rows": [("date", "")]}):
        arguments = dict(title="T", rows=rows, body="", figures=()) | bad
        with pytest.raises(ValueError, match="one non-empty line"):
            report.format_page(**arguments)


def test_write_page_copies_the_figures_beside_it_and_differs_only_in_date_and_commit(tmp_path):
    figure = _png(tmp_path / "out" / "figures" / "writing.png")
    page = tmp_path / "docs" / "results" / "writing.md"
    arguments = dict(title="Writing", command="ijpf experiment writing", body="| t |\n| --- |",
                     figures=[(figure, "Every pair.")])
    report.write_page(page, **arguments)
    first = page.read_text()
    copy = page.parent / "figures" / "writing" / "writing.png"
    assert copy.read_bytes() == figure.read_bytes()
    assert "![Every pair.](figures/writing/writing.png)" in first
    assert (page.parent / "figures/writing/writing.png").is_file()  # the link resolves
    report.write_page(page, **arguments)
    second = page.read_text()

    def stable(text):
        return [line for line in text.splitlines()
                if not line.startswith(("| date |", "| commit |"))]

    assert stable(first) == stable(second)
    with pytest.raises(FileNotFoundError, match="missing.png"):
        report.write_page(page, **(arguments | {"figures": [(tmp_path / "missing.png", "x")]}))


def test_the_commit_is_marked_when_the_checkout_has_uncommitted_changes(tmp_path, monkeypatch,
                                                                       tmp_path_factory):
    def git(*arguments):
        subprocess.run(["git", "-C", str(tmp_path), "-c", "user.email=t@example.com",
                        "-c", "user.name=t", *arguments], check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "page.md").write_text("old\n")
    git("add", "code.py", "results/page.md")
    git("commit", "-q", "-m", "first")
    monkeypatch.setattr(report, "_REPOSITORY", tmp_path)
    clean = report.git_commit()
    assert re.fullmatch(r"[0-9a-f]{7,}", clean)
    (tmp_path / "results" / "page.md").write_text("refreshed\n")
    assert report.git_commit(ignore=[tmp_path / "results"]) == clean
    assert report.git_commit() == clean + " (uncommitted changes)"
    (tmp_path / "code.py").write_text("x = 2\n")
    assert report.git_commit(ignore=[tmp_path / "results"]) == clean + " (uncommitted changes)"
    monkeypatch.setattr(report, "_REPOSITORY", tmp_path_factory.mktemp("not_a_checkout"))
    assert report.git_commit() == "unknown (not a git checkout)"


def test_bench_prior_writes_its_page(tmp_path, capsys):
    from ijpf_drake.cli import main

    page = tmp_path / "bench_prior.md"
    assert main(["bench", "prior", "--samples", "200", "--workers", "1", "--json",
                 "--report", str(page)]) == 0
    record = json.loads(capsys.readouterr().out,
                        parse_constant=lambda c: pytest.fail(f"not strict: {c}"))
    assert record["samples"] == 200
    text = page.read_text()
    assert text.startswith("# Prior-sampling throughput\n") and "| samples | 200 |" in text
    assert "| hand parameters | sha256 `" in text
