"""The 30 s fault soak: the hardware Diagram against an emulated bus with seeded faults of
every kind (``ijpf hardware soak``; the 10-minute soak is the same command, run by hand)."""

import json

from ijpf_drake import cli


def test_a_30_s_soak_keeps_every_goal_within_the_limits_and_every_torque_off(tmp_path, capsys):
    status = cli.main(
        [
            "hardware",
            "soak",
            "--seconds",
            "30",
            "--seed",
            "1",
            "--json",
            "--out",
            str(tmp_path),
            "--latency_ms",
            "50",
        ]
    )
    result = json.loads(capsys.readouterr().out)
    saved = json.loads((tmp_path / "soak.json").read_text())
    records = saved.pop("run_records")  # soak.json: the printed object and each run's record
    assert result == saved and len(records) == result["runs"]
    assert status == 0 and result["ok"]
    # How many 4-10 s runs fit in 30 s of wall time depends on the machine's load
    # (two on a loaded 2-core machine, four to six on an idle one), so the count
    # is not asserted; what every run must do is.
    assert result["runs"] >= 1 and result["goals_written"] > 0
    assert result["goals_outside_limits"] == 0
    assert result["torque_on_at_exit"] == []
    assert result["torque_reports_match"]
    assert result["summary_written"] and result["log_written"]
    # Faults of several kinds were injected, and the driver saw them.
    injected, counted = result["faults_injected"], result["faults_counted"]
    assert injected["checksum"] > 0 and counted["checksum"] > 0
    assert injected["timeout"] > 0 and counted["timeout"] > 0
    assert counted["retry"] > 0
    assert len(result["episodes"]) == result["runs"]  # each episode kind once, in seed order
    # Every run of a fault episode ended with the fault code.
    for record in records:
        if record["kind"] in ("burst", "burst_into_shutdown", "hardware_error", "disconnect"):
            assert record["exit_code"] == 3, record
        if record["kind"] == "sigterm":
            assert record["interrupted"] == "SIGTERM" and record["exit_code"] == 1
