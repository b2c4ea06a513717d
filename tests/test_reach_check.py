"""The path-against-reach check of ``ijpf run`` and ``ijpf experiment writing``
(ijpf_drake.commands._reach_check) with reach tables written for the test, and the
shipped table against the shipped hand."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

import ijpf_drake.run
from ijpf_drake.cli import main
from ijpf_drake.commands import _reach_check
from ijpf_drake.core import reach as core_reach
from ijpf_drake.experiments import common, writing
from ijpf_drake.experiments import reach as study
from ijpf_drake.scenario import HardwareStation, LoadScenario
from ijpf_drake.sim.objects import OBJECT_NAMES, get_object
from ijpf_drake.sim.scene import HandSimulationConfig
from tests.command_line import BadInput

SIMULATION = "diagrams/simulation.yaml"
SCENARIO = "write_I_cuboid_truth"  # the white cuboid, the 10 mm letter I: y from -5 to +5 mm


def _table(tmp_path: Path, objects=("white_cuboid",), box_max=(4.0, 4.25, 1.0), **keys) -> str:
    records = []
    for name in objects:
        record = {"object": name, "box_min_mm": [-4.0, -8.0, -1.0], "box_max_mm": list(box_max),
                  **study.reach_keys(name, HandSimulationConfig(object_name=name))}
        record.update(keys)
        records.append(record)
    path = tmp_path / "reach.json"
    core_reach.write_table(path, core_reach.merge_records(core_reach.empty_table(), records))
    return str(path)


@pytest.fixture
def runs(monkeypatch):
    """``ijpf_drake.run.run`` that records its calls and returns a finished summary."""
    calls = []

    def run(**kwargs):
        calls.append(kwargs)
        return SimpleNamespace(summary={"completed": True}, out_dir=None)

    monkeypatch.setattr(ijpf_drake.run, "run", run)
    return calls


def _warnings(err: str) -> list[str]:
    return [line for line in err.splitlines() if "warning:" in line]


def test_the_scenarios_station_hashes_as_the_sim_commands_plant(tmp_path):
    # The table is written by ijpf sim reach (HandSimulationConfig from the plant options);
    # the check looks it up with each scenario's SimulationStation: the keys must agree.
    scenario = LoadScenario(filename=SIMULATION, scenario_name=SCENARIO)
    assert (study.station_sha256(scenario.station)
            == study.station_sha256(HandSimulationConfig(object_name="brush")))
    changed = HandSimulationConfig(grasp_tensions=[80.0, 80.0, 150.0])
    assert study.station_sha256(changed) != study.station_sha256(HandSimulationConfig())


def test_a_path_that_leaves_the_box_warns_and_runs(tmp_path, capsys, runs):
    table = _table(tmp_path)
    assert main(["run", SIMULATION, "--scenario", SCENARIO, "--reach_table", table,
                 "--no_progress", "--no_replay", "--out", str(tmp_path / "out")]) == 0
    assert len(runs) == 1
    (line,) = _warnings(capsys.readouterr().err)
    assert line.startswith("ijpf run: warning: path 'letter_I' leaves the reach of "
                           "'white_cuboid' on y by 0.75 mm (path -5.00..+5.00 mm, reach "
                           "-8.00..+4.25 mm")


def test_strict_refuses_that_path_before_the_run(tmp_path, capsys, runs):
    table = _table(tmp_path)
    BadInput(capsys, ["run", SIMULATION, "--scenario", SCENARIO, "--reach_table", table,
                      "--strict"],
             r"^ijpf: error: path 'letter_I' leaves the reach of 'white_cuboid' on y by "
             r"0\.75 mm .*\(--strict: ")
    assert runs == []


def test_a_path_inside_its_box_runs_without_a_line(tmp_path, capsys, runs):
    table = _table(tmp_path, box_max=(4.0, 6.0, 1.0))
    assert main(["run", SIMULATION, "--scenario", SCENARIO, "--reach_table", table, "--strict",
                 "--no_progress", "--no_replay", "--out", str(tmp_path / "out")]) == 0
    assert len(runs) == 1 and _warnings(capsys.readouterr().err) == []


def test_the_shipped_cuboid_s_letter_i_passes_corners_its_grasp_does_not_reach(capsys, runs,
                                                                               tmp_path):
    # In the box of models/reach.json, but its bottom bar is outside the ray polygon: a
    # warning, and --strict (whose contract is the box) runs it.
    assert main(["run", SIMULATION, "--scenario", SCENARIO, "--strict", "--no_progress",
                 "--no_replay", "--out", str(tmp_path / "out")]) == 0
    (line,) = _warnings(capsys.readouterr().err)
    assert line.startswith("ijpf run: warning: path 'letter_I' lies in the reach box of "
                           "'white_cuboid' but up to ")
    assert "outside its ray polygon in the xy plane" in line and len(runs) == 1


def test_an_unknown_reach_is_said_and_strict_refuses_it(tmp_path, capsys, runs):
    stale = _table(tmp_path, hand_parameters_sha256="000000000000")
    argv = ["run", SIMULATION, "--scenario", SCENARIO, "--reach_table", stale, "--no_progress",
            "--no_replay", "--out", str(tmp_path / "out")]
    assert main(argv) == 0
    (line,) = _warnings(capsys.readouterr().err)
    assert "the reach of 'white_cuboid' is unknown" in line
    assert "measured with hand parameters sha256 000000000000, not this run's" in line
    BadInput(capsys, argv + ["--strict"], r"is unknown .*\(--strict: measure it with ijpf sim "
                                          r"reach --object NAME --write TABLE")
    other = _table(tmp_path, objects=("brush",))
    BadInput(capsys, ["run", SIMULATION, "--scenario", SCENARIO, "--reach_table", other,
                      "--strict"], r"has no record of 'white_cuboid'")
    assert len(runs) == 1


def test_a_missing_or_broken_table_given_is_bad_input(tmp_path, capsys, runs):
    BadInput(capsys, ["run", SIMULATION, "--scenario", SCENARIO, "--reach_table",
                      str(tmp_path / "nope.json")], r"--reach_table '.*nope.json' does not exist")
    broken = tmp_path / "broken.json"
    broken.write_text("[1, 2")
    BadInput(capsys, ["run", SIMULATION, "--scenario", SCENARIO, "--reach_table", str(broken)],
             "is not JSON")
    assert runs == []


def test_a_hardware_scenario_is_not_checked():
    scenario = LoadScenario(filename="diagrams/hardware.yaml")
    assert isinstance(scenario.station, HardwareStation)
    args = SimpleNamespace(strict=True, reach_table="/nonexistent/table.json")
    assert _reach_check.check_scenarios([scenario], args, prog="ijpf run") == []


def test_the_writing_experiment_checks_every_pair_before_it_runs(tmp_path, capsys, monkeypatch):
    calls = []

    def run_writing(**kwargs):
        calls.append(kwargs)
        return SimpleNamespace(tables="", out=tmp_path, records=[], figures=[], body="")

    monkeypatch.setattr(writing, "run_writing", run_writing)
    table = _table(tmp_path, objects=("white_cuboid", "blue_oval"))
    argv = ["experiment", "writing", "--objects", "white_cuboid,blue_oval,yellow_cylinder",
            "--paths", "letter_I", "--seeds", "1", "--reach_table", table, "--no_progress"]
    assert main(argv) == 0
    lines = _warnings(capsys.readouterr().err)
    assert len(lines) == 3 and len(calls) == 1
    assert all(line.startswith("ijpf experiment writing: warning: ") for line in lines)
    assert "'white_cuboid' on y by 0.75 mm" in lines[0]
    assert "'blue_oval' on y by 0.75 mm" in lines[1]
    assert "reach of 'yellow_cylinder' is unknown" in lines[2]
    BadInput(capsys, argv + ["--strict"], "leaves the reach of 'white_cuboid'")
    assert len(calls) == 1


def test_the_shipped_table_has_every_object_on_the_shipped_hand():
    # Fails when the hand, a station default or an object file changes after the table was
    # measured: rerun ijpf sim reach --object all models/examples/*.yaml --write
    # models/reach.json (docs/results/reach.md says how long it takes).
    table = core_reach.load_table(_reach_check.DEFAULT_REACH_TABLE)
    examples = sorted(str(path) for path in Path("models/examples").glob("*.yaml"))
    assert len(examples) == 2
    for name in [*OBJECT_NAMES, *examples]:
        keys = study.reach_keys(name, HandSimulationConfig(object_name=name))
        record, why = core_reach.lookup(table, object_name=get_object(name).name, keys=keys)
        assert record is not None, why
        pairs = [pair.path_name for pair in common.PAPER_PAIRS if pair.object_name == name]
        assert [fit["path"] for fit in record["paper_paths"]] == pairs
        assert record["contains_paper_path"] is (
            None if not pairs else all(fit["inside_box"] for fit in record["paper_paths"]))
        assert [ray["ray"] for ray in record["rays"]] == list(core_reach.ray_directions("xy"))


def test_every_paper_path_lies_inside_its_grasps_measured_reach():
    # The cuboid's 10 mm A is placed 3 mm along -y, the pear's star sized to 7 mm
    # (diagrams/simulation.yaml; the oracle writes both whole): centred at 10 mm they
    # leave the ray polygon.
    table = core_reach.load_table(_reach_check.DEFAULT_REACH_TABLE)
    for pair in common.PAPER_PAIRS:
        scenario = common.build_scenario(object_name=pair.object_name,
                                         path_name=pair.path_name, seed=0)
        for verdict in study.scenario_verdicts(scenario, table):
            assert verdict.status == "inside", verdict.message
    cuboid_a = common.build_scenario(object_name="white_cuboid", path_name="letter_A", seed=0)
    assert cuboid_a.path.size == 0.01
    fit, _ = study.scenario_path_fit(cuboid_a, table)
    assert not fit.changed and fit.clearance_mm >= core_reach.FIT_CLEARANCE_MM
    for name, path in [("white_cuboid", "letter_A"), ("yellow_pear", "star")]:
        centred = common.build_scenario(object_name=name, path_name=path, seed=0,
                                        scenario_text="{path: {size: 0.01, offset: [0, 0, 0]}}")
        assert [verdict.status for verdict in study.scenario_verdicts(centred, table)] in (
            ["corner"], ["outside"])
