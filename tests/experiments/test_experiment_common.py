"""Pairs, seeds, scenario layering and table helpers of the experiments (no simulation)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ijpf_drake.core.records import dumps_strict
from ijpf_drake.experiments import common


def test_default_pairs_are_the_papers_eight():
    pairs = common.resolve_pairs()
    assert pairs == [(p.object_name, p.path_name) for p in common.PAPER_PAIRS]
    assert ("yellow_cylinder", "letter_I") in pairs and ("yellow_pear", "star") in pairs
    assert len(pairs) == 8


@pytest.mark.parametrize("objects, paths, cross, expected", [
    (None, "letter_C", False, [("blue_oval", "letter_C")]),
    (None, "square", False, [("yellow_cylinder", "square")]),
    ("blue_prism", None, False, [("blue_prism", "heart_small"), ("blue_prism", "heart_big")]),
    ("white_cuboid,blue_oval", "letter_I,square", False,
     [("white_cuboid", "letter_I"), ("blue_oval", "square")]),
    ("white_cuboid", "letter_I,text:ICRA", False,
     [("white_cuboid", "letter_I"), ("white_cuboid", "text:ICRA")]),
    (["white_cuboid", "blue_oval"], ["letter_I", "square"], True,
     [("white_cuboid", "letter_I"), ("white_cuboid", "square"), ("blue_oval", "letter_I"),
      ("blue_oval", "square")]),
])
def test_resolve_pairs(objects, paths, cross, expected):
    assert common.resolve_pairs(objects, paths, cross=cross) == expected


@pytest.mark.parametrize("objects, paths, message", [
    ("teapot", "letter_I", "teapot"),
    ("white_cuboid", "spiral", "spiral"),
    ("white_cuboid,blue_oval,brush", "letter_I,square", "differ in length"),
])
def test_resolve_pairs_rejects_bad_names(objects, paths, message):
    with pytest.raises(ValueError, match=message):
        common.resolve_pairs(objects, paths)


@pytest.mark.parametrize("objects, paths, message", [
    (None, "letter_I,square,letter_I", "paths: 'letter_I' is named twice"),
    ("blue_oval,blue_oval", None, "objects: 'blue_oval' is named twice"),
    ("blue_oval", "letter_I,letter_I", "paths: 'letter_I' is named twice"),
    ("blue_oval,white_cuboid,blue_oval", "letter_I", "objects: 'blue_oval' is named twice"),
    ("blue_oval,blue_oval", "letter_I,letter_I", "pair object 'blue_oval' with path 'letter_I'"),
])
def test_a_name_or_pair_named_twice_is_refused(objects, paths, message):
    with pytest.raises(ValueError, match=message):
        common.resolve_pairs(objects, paths)
    with pytest.raises(ValueError, match="named twice"):
        common.resolve_pairs(objects or "blue_oval", paths or "letter_I,letter_I", cross=True)


def test_paired_lists_may_share_a_name_with_different_partners():
    # The residuals' default: two objects write letter_I.
    assert common.resolve_pairs("yellow_cylinder,green_cube", "letter_I,letter_I") == [
        ("yellow_cylinder", "letter_I"), ("green_cube", "letter_I")]


def test_resolve_seeds():
    assert common.resolve_seeds(3) == [0, 1, 2]
    assert common.resolve_seeds([4, 7]) == [4, 7]
    for bad in (0, -1, [], [-2], True, [1.5]):
        with pytest.raises(ValueError):
            common.resolve_seeds(bad)
    with pytest.raises(ValueError, match=r"seeds \[4\] are named twice"):
        common.resolve_seeds([4, 7, 4])


def test_seeds_option_takes_a_count_or_a_list():
    from ijpf_drake.commands._experiment_options import parse_seeds

    assert parse_seeds("3") == 3 and common.resolve_seeds(parse_seeds("3")) == [0, 1, 2]
    assert parse_seeds("1,4,7") == [1, 4, 7]
    assert parse_seeds("4,") == [4] and common.resolve_seeds(parse_seeds("4,")) == [4]
    for bad in ("", ",", "three", "1,x"):
        with pytest.raises(ValueError, match="--seeds must be a count"):
            parse_seeds(bad)


def test_json_is_strict():
    import json

    import numpy as np

    text = dumps_strict({"nan": float("nan"), "inf": np.float32("inf"),
                              "array": np.array([1.0, np.nan]), "path": Path("a/b"),
                              "tuple": (np.int64(2), True)})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(c)) == {
        "nan": None, "inf": None, "array": [1.0, None], "path": "a/b", "tuple": [2, True]}
    with pytest.raises(TypeError, match="not JSON serializable"):
        dumps_strict({"set": {1}})


def test_build_scenario_layers_seed_object_path_then_overrides():
    scenario = common.build_scenario(object_name="blue_prism", path_name="heart_small", seed=5)
    # The paper's heart_small scenario supplies the spacing; the seed is ours.
    assert scenario.random_seed == 5
    assert scenario.station.object_name == "blue_prism"
    assert scenario.path.name == "heart_small" and scenario.path.spacing == 0.001
    scenario = common.build_scenario(
        object_name="white_cuboid", path_name="text:ICRA", seed=1,
        overrides={"estimator": {"name": "rls"}},
        scenario_text="{filter: {n_particles: 123}, estimator: {name: kalman}}")
    assert scenario.path.name == "text:ICRA"
    assert scenario.filter.n_particles == 123
    assert scenario.estimator.name == "kalman"  # the user's text comes last
    with pytest.raises(ValueError, match="schema"):
        common.build_scenario(object_name="white_cuboid", path_name="letter_I", seed=0,
                              scenario_text="{filter: {particles: 3}}")


def test_table_helpers():
    assert common.format_pm(0.4531, 0.2419) == "0.453 ± 0.242"
    assert common.format_pm(float("nan"), 0.1) == "n/a"
    table = common.markdown_table(["a", "b"], [[1, 2], [3, 4]])
    assert table.splitlines() == ["| a | b |", "| --- | --- |", "| 1 | 2 |", "| 3 | 4 |"]
    assert common.mean_std_or_nan([1.0, 3.0, None, float("nan")]) == (2.0, 1.0)
    assert common.run_name("white_cuboid", "text:ICRA", 2, "rls") == \
        "white_cuboid__text_ICRA__s2__rls"


def test_run_jobs_keeps_order_and_checks_workers():
    assert common.run_jobs(abs, [-3, 2, -1], workers=1, progress=False) == [3, 2, 1]
    with pytest.raises(ValueError, match="workers"):
        common.run_jobs(abs, [1], workers=0, progress=False)


_KILLED_RUN = '''
import os, sys, time
from pathlib import Path
from ijpf_drake.experiments import common

def job(index):
    Path(sys.argv[1], f"{index}.pid").write_text(str(os.getpid()))
    time.sleep(120)
    return index

if __name__ == "__main__":
    common.run_jobs(job, [0, 1], workers=2, progress=False)
'''


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped by its new parent) counts as gone.
    status = Path(f"/proc/{pid}/stat")
    return not (status.exists() and status.read_text().split(") ")[-1].startswith("Z"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal is Linux's")
def test_killed_run_takes_its_workers_with_it(tmp_path):
    script = tmp_path / "killed_run.py"
    script.write_text(_KILLED_RUN)
    parent = subprocess.Popen([sys.executable, str(script), str(tmp_path)])
    try:
        deadline = time.monotonic() + 60.0
        while len(list(tmp_path.glob("*.pid"))) < 2:
            assert time.monotonic() < deadline, "the workers did not start"
            assert parent.poll() is None, "the run exited early"
            time.sleep(0.1)
        workers = [int(path.read_text()) for path in tmp_path.glob("*.pid")]
        assert all(_alive(pid) for pid in workers)
        parent.send_signal(signal.SIGTERM)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 30.0
        while any(_alive(pid) for pid in workers):
            assert time.monotonic() < deadline, f"workers {workers} outlived their parent"
            time.sleep(0.1)
    finally:
        if parent.poll() is None:
            parent.kill()


@pytest.mark.parametrize("argv, module", [
    (["experiment", "writing", "--objects", "yellow_cylinder", "--paths", "letter_I",
      "--seeds", "1", "--no_progress"], "writing"),
    (["experiment", "convergence", "--objects", "yellow_cylinder", "--paths", "letter_I",
      "--seeds", "1", "--no_progress"], "convergence"),
    (["experiment", "residuals", "--objects", "yellow_cylinder", "--paths", "letter_I",
      "--seeds", "1", "--no_progress"], "residuals"),
])
def test_an_error_after_the_checks_is_a_fault_not_bad_input(argv, module, tmp_path,
                                                            monkeypatch, capsys):
    # The checks pass; the first simulation then fails with a ValueError, which must end
    # as a fault of the run (exit 3), not as 'ijpf: error:' bad input (exit 2).
    from ijpf_drake.cli import main

    def fail(*args, **kwargs):
        raise ValueError("a crash inside the runs")

    monkeypatch.setattr(common, "run_jobs", fail)
    assert main(argv + ["--out", str(tmp_path / module)]) == 3
    assert "ijpf: error:" not in capsys.readouterr().err
    # and bad input before any run is still exit 2
    assert main(argv[:2] + ["--objects", "no_such_object", "--paths", "letter_I",
                            "--no_progress"]) == 2
