"""The ``ijpf`` command's conventions: one-line errors and exit 2 for bad input,
faults not disguised as bad input, exit codes in the help, strict JSON."""

from __future__ import annotations

import json

import pytest

import ijpf_drake.run
from ijpf_drake import cli
from tests.command_line import BadInput

SIMULATION = "diagrams/simulation.yaml"
SCENARIO = "write_I_cylinder_truth"


@pytest.fixture
def no_run(monkeypatch):
    """``ijpf_drake.run.run`` that fails the test: bad input must stop before it."""
    def run(**kwargs):
        raise AssertionError("the run started")

    monkeypatch.setattr(ijpf_drake.run, "run", run)


def test_an_unknown_scenario_is_one_line_naming_the_known_ones(capsys, no_run):
    BadInput(capsys, ["run", SIMULATION, "--scenario", "nope"],
             r"^ijpf: error: scenario 'nope' is not in 'diagrams/simulation.yaml'; it holds "
             r"\['write_I_cylinder_truth', ")


def test_drake_s_scenario_flags_and_the_positional_shorthand_agree(capsys, no_run, tmp_path):
    BadInput(capsys, ["run", "--scenario_file", SIMULATION, "--scenario_name", "nope"],
             "scenario 'nope' is not in")
    BadInput(capsys, ["run", SIMULATION, "--scenario_file", "diagrams/hardware.yaml"],
             "two scenario files")
    BadInput(capsys, ["run", "--scenario_name", SCENARIO], "needs a --scenario_file")
    BadInput(capsys, ["run", "diagrams/missing.yaml"], "'diagrams/missing.yaml' does not exist")
    broken = tmp_path / "broken.yaml"
    broken.write_text("a: [1, 2\nb: 3\n")
    BadInput(capsys, ["run", str(broken)], r"is not valid YAML: .*line 1, column 4")


def test_an_unknown_glyph_is_found_before_anything_is_simulated(capsys, no_run):
    BadInput(capsys, ["run", SIMULATION, "--scenario_text", "{path: {name: 'text:A#'}}"],
             r"no glyph for '#' in 'A#'")
    BadInput(capsys, ["run", SIMULATION, "--scenario_text", "{filter: {particles: 3}}"],
             r"do not match the schema: .*particles")


def test_hyphenated_flags_are_gone_and_argparse_errors_are_one_line(capsys):
    for argv in (["run", SIMULATION, "--no-replay"], ["run", SIMULATION, "--no-progress"],
                 ["diagram", SIMULATION, "--max-depth", "2"],
                 ["sim", "grasp", "--no-pad_stiction"], ["prior", "sample", "--task-space", "pose"],
                 ["hardware", "check", "--port", "x", "--latency-ms", "1"]):
        BadInput(capsys, argv, "unrecognized arguments: --")
    BadInput(capsys, ["hardware", "check"], "the following arguments are required: --port")
    BadInput(capsys, ["no", "such"], "unknown command 'no such'")


def test_debug_adds_the_traceback_to_bad_input(capsys, monkeypatch, no_run):
    assert cli.main(["--debug", "run", SIMULATION, "--scenario", "nope"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.splitlines()[-1].startswith("ijpf: error: scenario 'nope'")
    monkeypatch.setenv("IJPF_DEBUG", "1")
    assert cli.main(["run", SIMULATION, "--scenario", "nope"]) == 2
    assert "Traceback" in capsys.readouterr().err


def test_an_error_inside_the_run_is_a_fault_not_bad_input(capsys, monkeypatch):
    def run(**kwargs):
        raise ValueError("a bug deep inside the simulation")

    monkeypatch.setattr(ijpf_drake.run, "run", run)
    assert cli.main(["run", SIMULATION, "--no_progress", "--no_replay"]) == 3
    err = capsys.readouterr().err
    assert "Traceback" in err
    assert err.splitlines()[-1] == "ijpf: fault: ValueError: a bug deep inside the simulation"


def test_the_help_lists_the_commands_and_the_exit_codes(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "sim grasp" in out and "hardware soak" in out
    for code, meaning in cli.EXIT_CODES.items():
        assert f"  {code}  {meaning}" in out
    assert (cli.EXIT_DONE, cli.EXIT_NOT_COMPLETE, cli.EXIT_BAD_INPUT, cli.EXIT_FAULT) == (0, 1, 2, 3)
    assert all(f"- {code} " in cli.__doc__ for code in cli.EXIT_CODES)


def test_a_run_that_does_not_converge_writes_strict_json(tmp_path, capsys):
    def strict(path):
        with open(path) as file:
            return json.load(file, parse_constant=lambda constant: 1 / 0)

    # Half a second after the grasp: identification has not finished, nothing is controlled.
    status = cli.main(["run", SIMULATION, "--scenario_name", SCENARIO, "--scenario_text",
                       "{duration: 0.5}", "--out", str(tmp_path), "--no_progress",
                       "--no_replay"])
    assert status == cli.EXIT_NOT_COMPLETE
    summary = strict(tmp_path / "summary.json")
    assert not summary["converged"] and summary["waypoints_reached"] == 0
    assert summary["stop_reason"] == "identifying_at_duration"
    assert summary["waypoint_error_mm_mean"] is None and summary["waypoint_error_mm_std"] is None
    assert summary["step_error_mm_mean"] == [None, None, None]
    strict(tmp_path / "estimate.json")
    headline = json.loads(capsys.readouterr().out, parse_constant=lambda constant: 1 / 0)
    assert headline["converged"] is False and headline["waypoint_error_mm_mean"] is None
