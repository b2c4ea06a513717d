"""The Meshcat replay of a run: ``ijpf run`` writes it, it needs no server nor
network, a real headless browser draws the hand from it, and recording it
does not change the run.

The browser test needs Chromium (Debian: ``apt-get install chromium``, which
.ci/run does; or set ``IJPF_CHROMIUM`` to a Chromium or Chrome binary) and is
skipped, saying so, where there is none.
"""

import base64
import json
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from ijpf_drake.cli import main
from ijpf_drake.core.records import dumps_strict
from ijpf_drake.replay import GOAL_PATH, HAND_PATH, POM_MARKER_PATH, POM_TRAIL_PATH
from ijpf_drake.run import run
from ijpf_drake.scenario import LoadScenario

SIMULATION = "diagrams/simulation.yaml"
SCENARIO = "write_I_cylinder_truth"
# A run that grasps, identifies and takes its first control steps.
# The classic filter on the paper's walk of moves, 10 samples a pose: identified in
# a few simulated seconds (the default tempered filter's 30-sample returning moves
# take about 15).
SHORT_RUN = ("{duration: 5.5, filter: {variant: classic}, "
             "exploration: {pattern: walk, average_samples: 10}}")


@pytest.fixture(scope="module")
def replay_run(tmp_path_factory):
    """``ijpf run`` of a short main job: its folder and summary."""
    out = tmp_path_factory.mktemp("replay_run")
    main(["run", SIMULATION, "--scenario", SCENARIO, "--scenario_text", SHORT_RUN,
          "--out", str(out), "--no_progress"])  # not complete in 5.5 s: exit status 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] and summary["control_steps"] > 0
    return out, summary


def _commands(html: str) -> list[dict]:
    """The Meshcat commands a static page replays (msgpack in base64 data URLs)."""
    import msgpack

    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([^"]+)"\)', html)
    return [msgpack.unpackb(base64.b64decode(blob), raw=False, strict_map_key=False)
            for blob in blobs]


def test_ijpf_run_writes_a_self_contained_replay(replay_run):
    out, summary = replay_run
    html = (out / "replay.html").read_text()
    # Nothing is loaded from elsewhere: no script or style file, no remote URL.
    assert not re.search(r"<script[^>]+src=", html)
    assert not re.search(r"<link[^>]+href=", html)
    assert "MeshCat.Viewer" in html
    commands = _commands(html)
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    assert any(p.startswith(f"{HAND_PATH}/model_o/palm/") for p in objects)
    assert any(p.startswith(f"{HAND_PATH}/{summary['scenario_object']}/") for p in objects)
    assert {f"{GOAL_PATH}/line", POM_TRAIL_PATH, POM_MARKER_PATH} <= objects
    # The goal's waypoints, one marker each.
    assert sum(p.startswith(f"{GOAL_PATH}/waypoint_") for p in objects) == summary[
        "waypoints_total"]
    (animation,) = [c for c in commands if c["type"] == "set_animation"]
    tracks = {clip["path"]: clip for clip in animation["animations"]}
    object_track = next(clip for path, clip in tracks.items()
                        if path.startswith(f"{HAND_PATH}/{summary['scenario_object']}"))
    # One frame per 1/32 s of the simulated run (the first at the grasp).
    (position,) = [t for t in object_track["clip"]["tracks"] if t["name"] == ".position"]
    frames = len(position["keys"])
    assert abs(frames - 32 * summary["sim_seconds"]) <= 3
    assert POM_MARKER_PATH in tracks


def test_the_replay_does_not_change_the_run(replay_run, tmp_path):
    _, with_replay = replay_run
    scenario = LoadScenario(filename=SIMULATION, scenario_name=SCENARIO,
                            scenario_text=SHORT_RUN)
    without = run(scenario=scenario, out_dir=tmp_path, progress=False).summary
    assert not (tmp_path / "replay.html").exists()  # the Python API's default: no replay
    timings = ("wall_seconds", "realtime_rate")
    assert (json.dumps({k: v for k, v in with_replay.items() if k not in timings},
                       sort_keys=True)
            == json.dumps({k: v for k, v in json.loads(dumps_strict(without)).items()
                           if k not in timings}, sort_keys=True))


def _chromium() -> str | None:
    for name in (os.environ.get("IJPF_CHROMIUM"), "chromium", "chromium-browser",
                 "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _screenshot(browser: str, page, png, profile) -> np.ndarray:
    """A headless Chromium's picture of ``page`` (800 x 600, software WebGL, no network)."""
    import matplotlib.image

    subprocess.run(
        [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--host-resolver-rules=MAP * ~NOTFOUND", f"--user-data-dir={profile}",
         "--window-size=800,600", "--hide-scrollbars", "--virtual-time-budget=8000",
         f"--screenshot={png}", page.as_uri()],
        check=True, capture_output=True, timeout=180)
    # The top rows hold Meshcat's black "Open Controls" bar, not the scene.
    return matplotlib.image.imread(png)[24:, :, :3]


@pytest.mark.skipif(_chromium() is None, reason="no Chromium to open the replay in "
                    "(apt-get install chromium, or set IJPF_CHROMIUM): browser test skipped")
def test_a_headless_browser_draws_the_hand_from_the_replay(replay_run, tmp_path):
    out, _ = replay_run
    browser = _chromium()
    html = (out / "replay.html").read_text()
    # The same page with the hand and the object hidden after every command.
    hide = ("viewer.handle_command(" + json.dumps(
        {"type": "set_property", "path": HAND_PATH, "property": "visible", "value": False})
        + ")")
    call = "viewer.handle_command_bytearray(new Uint8Array(buffer))"
    assert html.count(call) > 10
    hidden_page = tmp_path / "hidden.html"
    hidden_page.write_text(html.replace(call, f"({call}, {hide})"))
    blank_page = tmp_path / "blank.html"
    blank_page.write_text("<!DOCTYPE html><html><body></body></html>")
    shots = {name: _screenshot(browser, page, tmp_path / f"{name}.png", tmp_path / "profile")
             for name, page in (("replay", out / "replay.html"), ("hidden", hidden_page),
                                ("blank", blank_page))}
    luminance = {name: shot.mean(axis=2) for name, shot in shots.items()}
    # A blank page is one colour; the replay's canvas is a scene of many.
    assert luminance["blank"].std() < 0.01
    assert luminance["replay"].std() > 0.1
    colours = np.unique((shots["replay"] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 500
    # The hand: its dark palm and fingers cover a good part of the picture,
    # and hiding the hand and the object changes that part and leaves none.
    dark = {name: float((lum < 0.3).mean()) for name, lum in luminance.items()}
    assert dark["replay"] > 0.05, dark
    assert dark["hidden"] < 0.005, dark
    changed = float((np.abs(shots["replay"] - shots["hidden"]).max(axis=2) > 0.15).mean())
    assert changed > 0.2, changed
