"""The grasp-change scenarios of ``diagrams/simulation.yaml`` (one seed each, the letter I;
the study is 3 seeds, README's results): the grasp changes after the fourth waypoint of the
letter I, the controller notices and re-identifies, and the letter is finished. That the
run fails without the re-identification is tested where it is fast, on the linear hand
(``tests/systems/test_controller_reidentify.py``): on the simulated hand the refinement
during control absorbs these changes, and the study's runs complete without it too."""

import csv
import json

import numpy as np
import pytest

from ijpf_drake.run import run
from ijpf_drake.scenario import LoadScenario

SIMULATION = "diagrams/simulation.yaml"

#: The control steps after the push within which the controller must re-identify.
NOTICE_STEPS = 10


# The push slides the object in the grasp: at the next control step its move is left out
# by the innovation gate and the controller re-identifies (on this seed 0.22 s after the
# push). The thumb's weaker spring moves the held POM by about 1 mm over half a second
# while control goes on; on this seed the next step is left out (0.25 s after). The study
# of 3 seeds each (README's results): all complete, with re-identification and without.
@pytest.mark.parametrize("name, kind, noticed", [("grasp_change_push", "Push", True),
                                                 ("grasp_change_tendon", "SpringChange", True)])
def test_a_grasp_change_mid_path_is_re_identified_and_the_path_finished(name, kind, noticed,
                                                                         tmp_path):
    scenario = LoadScenario(filename=SIMULATION, scenario_name=name)
    summary = run(scenario=scenario, out_dir=tmp_path, progress=False, replay=False).summary
    (fired,) = summary["disturbances"]
    assert fired["kind"] == kind and fired["waypoints_reached"] == 4
    events = summary["re_identification_events"]
    assert len(events) == summary["re_identifications"]
    if noticed:
        window = NOTICE_STEPS * scenario.controller.period
        assert any(fired["time"] <= event["time"] <= fired["time"] + window for event in events)
    assert all(event["moves"] == scenario.controller.reidentify.moves for event in events)
    assert summary["completed"] and summary["stop_reason"] is None
    assert json.loads((tmp_path / "summary.json").read_text())["re_identifications"] == (
        summary["re_identifications"])
    with open(tmp_path / "steps.csv") as file:
        rows = list(csv.DictReader(file))
    explore = [row for row in rows if row["kind"] == "explore"]
    assert len(explore) == scenario.controller.reidentify.moves * len(events)
    assert summary["control_steps"] == len(rows) - len(explore)
    estimates = np.load(tmp_path / "log.npz")["control_inverse_jacobian"]
    assert estimates.shape == (len(rows), 3, 3) and np.all(np.isfinite(estimates))
