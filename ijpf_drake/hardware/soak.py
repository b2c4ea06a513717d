"""The hardware Diagram against a faulty emulated bus, for a while (``ijpf hardware soak``).

Usage (from the repository root, like ``ijpf run``)::

    ijpf hardware soak --seconds 30 --seed 1                 # a table on stdout
    ijpf hardware soak --seconds 600 --seed 1 --json         # one JSON object
    ijpf hardware soak --seconds 60 --seed 2 --protocol 1    # MX-28 motors, protocol 1.0

It makes its own replayed camera frames (an AprilTag, id 0, 16 mm, held
still 9 cm in front of the packaged C920 calibration; :func:`MakeReplayMedia`),
then runs ``diagrams/hardware.yaml`` again and again, each time against a
fresh :class:`~ijpf_drake.hardware.emulator.DynamixelEmulator` with seeded
random faults, through :func:`ijpf_drake.run.run` (what ``ijpf run`` does),
until ``--seconds`` of wall-clock time have passed (the last run may end up to
4 s later). Each run lasts 4-10 s (the Diagram runs in real time; a fault
ends it sooner) and is one of these episodes, taken in a seeded random order
that visits every kind before repeating one:

- ``noise``: only the background faults every run has: status packets
  corrupted with probability 1/30-1/120 and up to two bursts of 1-3
  timeouts (recovered by the retries, unless they meet);
- ``burst``: a burst of 5-11 timeouts (more than the retries, even when it
  starts on a sync write, which nobody answers): the run stops with a fault;
- ``burst_into_shutdown``: a burst of 12-20 timeouts, which the shutdown's
  torque-off has to retry through;
- ``hardware_error``: a hardware error bit on a random motor at a random time;
- ``disconnect``: the bus goes silent at a random packet (``drop_after``),
  so the torque cannot be switched off: the run must say so;
- ``outside_range``: a finger starts 0.05-0.3 rad outside its range: the
  start is refused, or, every other time at random, ``move_into_range``
  moves it in;
- ``sigterm``: the soak sends itself SIGTERM during the run (no timeout
  bursts in this one, so that the signal ends it);
- ``done``: a scenario that finishes (a baseline estimator that hands over at
  once and a path 10 um across), so the run ends done.

After each run it checks the emulator's truth against the run's files. The
result (printed as a table, or with ``--json`` as one JSON object, and
always written to ``OUT/soak.json``): ``seconds`` (wall clock), ``runs``,
``episodes`` (how many of each), ``exit_codes`` (how many of each),
``goals_written`` and ``goals_outside_limits`` (from the emulator's goal
records), ``torque_on_at_exit`` (the ids left with torque on after a run
whose bus still answered: must be empty), ``torque_on_after_disconnect``
(the same after a ``disconnect``, where it cannot be helped),
``torque_reports_match`` (every run's ``summary.json`` named exactly the
motors the emulator had on), ``faults_injected`` (the emulators' counts,
:data:`~ijpf_drake.hardware.emulator.FAULT_KINDS_INJECTED`) and
``faults_counted`` (the runs' ``bus_faults``,
:data:`~ijpf_drake.hardware.dynamixel_bus.FAULT_KINDS`), ``summary_written``
(every run wrote ``summary.json`` with a ``fault`` key) and ``log_written``
(every run that started wrote ``log.npz``), and ``ok``: all of these hold.
The exit status is 0 when ``ok``, else 1. Each run's files are under
``OUT/run_NNN`` (with the emulator's ``goals.csv``); the log messages go to
``OUT/soak.log``.

The injected and counted numbers differ for known reasons: a lost sync write
is answered by nobody, so no driver can count it (``lost_broadcast``); the
packets ignored after a ``disconnect`` reach the driver as timeouts; a
status packet corrupted behind a failed one of the same sync read is
discarded unread; a hardware error is counted once per status packet that
carries its bits; and the host's own scheduling can make a slow reply a
timeout. The torque-off window is ``max(2 s, 1 s + 25 SDK timeouts)`` at the
soak's latency timer (2 s at the default 16 ms), so a 20-timeout burst fits.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np

from ijpf_drake.core.records import dumps_strict

EPISODES = (
    "noise",
    "burst",
    "burst_into_shutdown",
    "hardware_error",
    "disconnect",
    "outside_range",
    "sigterm",
    "done",
)

TAG_ID = 0
TAG_SIZE_M = 0.016
TAG_POSITION_M = (0.004, -0.002, 0.09)
_MODEL = {2: "XM430-W350", 1: "MX-28"}
_RUN_SECONDS = (4.0, 10.0)
_FPS = 30.0


def SyntheticTagFrame(*, camera_matrix, width: int = 640, height: int = 480) -> np.ndarray:
    """An RGB frame of tag36h11 id :data:`TAG_ID` (:data:`TAG_SIZE_M`), facing the camera."""
    import cv2

    cells, pixels = 8, 20  # the black square: 8 cells (6 data + border); 2 white cells around
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    tag = cv2.aruco.generateImageMarker(dictionary, TAG_ID, cells * pixels)
    side = (cells + 4) * pixels
    canvas = np.full((side, side), 255, np.uint8)
    canvas[2 * pixels : 2 * pixels + cells * pixels, 2 * pixels : 2 * pixels + cells * pixels] = tag
    edge = TAG_SIZE_M * side / (cells * pixels)  # of the canvas, m
    x, y, z = TAG_POSITION_M
    k = np.asarray(camera_matrix, dtype=float)
    corners = [
        (k[0, 0] * (x + dx * edge / 2) / z + k[0, 2], k[1, 1] * (y + dy * edge / 2) / z + k[1, 2])
        for dx, dy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
    ]
    source = np.float32([[0, 0], [side, 0], [side, side], [0, side]])
    homography = cv2.getPerspectiveTransform(source, np.float32(corners))
    gray = cv2.warpPerspective(canvas, homography, (width, height), borderValue=128)
    return np.dstack([gray] * 3)


def MakeReplayMedia(folder: Path, *, seconds: float) -> tuple[Path, Path]:
    """A lossless video of ``seconds`` of :func:`SyntheticTagFrame` and its calibration."""
    from ijpf_drake.hardware.camera import (
        DEFAULT_CALIBRATION_FILE,
        CameraCalibration,
        LoadCameraCalibration,
        SaveCameraCalibration,
        WriteVideoFile,
    )

    folder.mkdir(parents=True, exist_ok=True)
    matrix = LoadCameraCalibration(DEFAULT_CALIBRATION_FILE).intrinsic_matrix()
    calibration = folder / "camera.yaml"
    SaveCameraCalibration(
        CameraCalibration.FromIntrinsics(
            width=640,
            height=480,
            matrix=matrix,
            distortion=np.zeros(5),
            camera_name="soak_tag",
        ),
        calibration,
    )
    frame = SyntheticTagFrame(camera_matrix=matrix)
    video = folder / "frames.mkv"
    WriteVideoFile((frame for _ in range(math.ceil(seconds * _FPS))), video, fps=_FPS)
    return video, calibration


@dataclasses.dataclass
class _Episode:
    kind: str
    seconds: float
    schedule: object  # FaultSchedule
    start_ticks: list[int]
    move_into_range: bool = False
    signal_at: float | None = None


def _PacketsPerSecond(protocol: int, motors: int, update_rate_hz: float) -> float:
    # Protocol 2.0: a sync write and a sync read per update; 1.0: a read per motor.
    return update_rate_hz * (2 if protocol == 2 else 1 + motors)


def _MakeEpisode(kind, rng, *, seconds, protocol, config, model) -> _Episode:
    from ijpf_drake.hardware import dynamixel_protocol as dxl
    from ijpf_drake.hardware.emulator import FaultSchedule, HardwareErrorBits

    ids = list(config.ids)
    start_packets = 50  # pings, configuration, range check, hold, torque on, first reads
    rate = _PacketsPerSecond(protocol, len(ids), config.update_rate_hz)

    def PacketAt(low_s: float) -> int:
        return int(start_packets + rate * rng.uniform(low_s, max(low_s, seconds - 0.5)))

    schedule = FaultSchedule(
        corrupt_every=int(rng.integers(30, 121)), seed=int(rng.integers(2**31))
    )
    bursts = int(rng.integers(0, 3))
    for _ in range(0 if kind == "sigterm" else bursts):  # a signal episode ends by its signal
        schedule.timeout_bursts.append((PacketAt(0.5), int(rng.integers(1, 4))))
    # Angles: each finger inside its range, near an end one time in three.
    angles = [config.abduction_angle]
    for low, high in zip(config.finger_goal_min, config.finger_goal_max):
        near = rng.random() < 1.0 / 3.0
        end = low if rng.random() < 0.5 else high
        angle = end + (1 if end == low else -1) * rng.uniform(0.0, 0.03)
        angles.append(float(angle if near else rng.uniform(low + 0.1, high - 0.1)))
    episode = _Episode(kind, seconds, schedule, [])
    if kind == "burst":
        schedule.timeout_bursts.append((PacketAt(1.0), int(rng.integers(5, 12))))
    elif kind == "burst_into_shutdown":
        schedule.timeout_bursts.append((PacketAt(1.0), int(rng.integers(12, 21))))
    elif kind == "hardware_error":
        bit = int(rng.choice(HardwareErrorBits(protocol)))
        schedule.hardware_errors.append(
            (int(rng.choice(ids)), bit, float(rng.uniform(1.0, max(1.0, seconds - 0.5))))
        )
    elif kind == "disconnect":
        schedule.drop_after = PacketAt(1.0)
    elif kind == "outside_range":
        finger = int(rng.integers(0, 3))
        low, high = config.finger_goal_min[finger], config.finger_goal_max[finger]
        past = rng.uniform(0.05, 0.3)
        angles[1 + finger] = float(low - past if rng.random() < 0.5 else high + past)
        episode.move_into_range = bool(rng.random() < 0.5)
    elif kind == "sigterm":
        episode.signal_at = float(rng.uniform(1.0, max(1.0, seconds - 0.5)))
    episode.start_ticks = [
        int(dxl.RadiansToTicks(angle, model=model, direction=direction, offset=offset))
        for angle, direction, offset in zip(angles, config.directions, config.offsets)
    ]
    return episode


def _ScenarioText(episode: _Episode, *, port, protocol, latency_ms, window_s, video, calibration):
    def Text(value) -> str:
        return json.dumps(str(value))  # a JSON string is a YAML string

    text = (
        f"{{station: !HardwareStation {{dynamixel: {{port: {Text(port)}, protocol: {protocol}, "
        f"motor_model: {_MODEL[protocol]}, latency_timer_ms: {latency_ms}, "
        f"shutdown_timeout_s: {window_s}, "
        f"move_into_range: {'true' if episode.move_into_range else 'false'}}}, "
        f"camera: {{source: {Text(video)}, calibration_file: {Text(calibration)}, "
        f"undistort: false}}}}, "
        f"pom: !CameraPom {{tag_id: {TAG_ID}, tag_size: {TAG_SIZE_M}}}, "
        f"duration: {episode.seconds:.3f}, filter: {{n_particles: 2000}}"
    )
    if episode.kind == "done":
        text += (
            ", estimator: {name: rls, options: {tolerance: 1.0e+9, patience: 1}}, "
            "path: {size: 1.0e-5}"
        )
    return text + "}"


def _RunEpisode(index, episode, *, protocol, latency_ms, out, media, scenario_file) -> dict:
    from ijpf_drake.hardware.emulator import DynamixelEmulator
    from ijpf_drake.run import exit_code, run
    from ijpf_drake.scenario import LoadScenario

    video, calibration = media
    folder = out / f"run_{index:03d}"
    folder.mkdir(parents=True, exist_ok=True)
    sdk_timeout_s = (2.0 * latency_ms + 2.0) / 1000.0
    window_s = round(max(2.0, 1.0 + 25.0 * sdk_timeout_s), 3)
    emulator = DynamixelEmulator(
        ids=[1, 2, 3, 4],
        model=_MODEL[protocol],
        initial_positions_ticks=episode.start_ticks,
        speed_rad_per_s=6.0,
        faults=episode.schedule,
        record_file=folder / "goals.csv",
    )
    fired = threading.Event()
    timer = None
    with emulator:
        scenario = LoadScenario(
            filename=scenario_file,
            scenario_text=_ScenarioText(
                episode,
                port=emulator.port_name,
                protocol=protocol,
                latency_ms=latency_ms,
                window_s=window_s,
                video=video,
                calibration=calibration,
            ),
        )
        if episode.signal_at is not None:

            def Send():
                fired.set()
                os.kill(os.getpid(), signal.SIGTERM)

            timer = threading.Timer(episode.signal_at, Send)
            timer.start()
        try:
            result = run(scenario=scenario, out_dir=folder, progress=False)
        finally:
            if timer is not None:
                timer.cancel()
                timer.join()  # a signal already sent is delivered before the next run
        truth = sorted(emulator.torque_enabled())
    summary = result.summary
    summary_file = folder / "summary.json"
    summary_written = summary_file.exists() and "fault" in json.loads(summary_file.read_text())
    counted = (summary.get("bus_faults") or {}).get("by_kind") or {}
    return {
        "index": index,
        "kind": episode.kind,
        "exit_code": exit_code(summary),
        "fault": summary.get("fault"),
        "interrupted": summary.get("interrupted"),
        "signal_sent": fired.is_set(),
        "started": bool(summary.get("started")),
        "sim_seconds": float(summary.get("sim_seconds") or 0.0),
        "disconnected": emulator.faults_injected["disconnect"] > 0,
        "torque_on_truth": truth,
        "torque_on_reported": sorted(summary.get("torque_on_at_exit") or []),
        "goals_written": len(emulator.goal_record),
        "goals_outside_limits": len(emulator.goals_outside_limits()),
        "faults_injected": dict(emulator.faults_injected),
        "faults_counted": dict(counted),
        "summary_written": bool(summary_written),
        "log_written": (folder / "log.npz").exists(),
    }


def CheckSoakOptions(*, seconds: float, protocol: int = 2, latency_ms: float = 16.0,
                     scenario_file="diagrams/hardware.yaml") -> None:
    """Raises ValueError (FileNotFoundError for a missing ``scenario_file``) naming the
    first option of :func:`Soak` that it cannot run with."""
    if not seconds > 0:
        raise ValueError(f"seconds {seconds!r} must be positive")
    if protocol not in (1, 2):
        raise ValueError(f"protocol {protocol!r} must be 1 or 2")
    if not latency_ms > 0:
        raise ValueError(f"latency_ms {latency_ms!r} must be positive")
    if not Path(scenario_file).is_file():
        raise FileNotFoundError(f"scenario file {str(scenario_file)!r} does not exist")


def Soak(
    *,
    seconds: float,
    seed: int,
    protocol: int = 2,
    out_dir,
    latency_ms: float = 16.0,
    scenario_file="diagrams/hardware.yaml",
    on_run=None,
) -> dict:
    """Run the soak (module docstring); returns the result object.

    ``on_run(record)`` is called with each run's record (a dict) as it ends.
    """
    from ijpf_drake.hardware.dynamixel_bus import (
        FAULT_KINDS,
        DynamixelConfig,
        ValidateDynamixelConfig,
    )
    from ijpf_drake.hardware.emulator import FAULT_KINDS_INJECTED
    from ijpf_drake.hardware.signals import StopOnSignals

    CheckSoakOptions(seconds=seconds, protocol=protocol, latency_ms=latency_ms,
                     scenario_file=scenario_file)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    config = DynamixelConfig(protocol=protocol, motor_model=_MODEL[protocol])
    model = ValidateDynamixelConfig(config)
    media = MakeReplayMedia(out / "media", seconds=_RUN_SECONDS[1] + 2.0)
    log_handler = logging.FileHandler(out / "soak.log", mode="w")
    log_handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(log_handler)
    started = time.monotonic()
    runs: list[dict] = []
    order: list[str] = []
    stopped_by = None
    try:
        with StopOnSignals() as outer:
            while True:
                remaining = seconds - (time.monotonic() - started)
                if remaining < 2.0 or outer.received:
                    break
                if not order:
                    order = [EPISODES[i] for i in rng.permutation(len(EPISODES))]
                kind = order.pop(0)
                # At least the shortest run, so that every episode has time for its fault.
                length = rng.uniform(*_RUN_SECONDS)
                run_seconds = float(max(_RUN_SECONDS[0], min(remaining, length)))
                episode = _MakeEpisode(
                    kind, rng, seconds=run_seconds, protocol=protocol, config=config, model=model
                )
                record = _RunEpisode(
                    len(runs),
                    episode,
                    protocol=protocol,
                    latency_ms=latency_ms,
                    out=out,
                    media=media,
                    scenario_file=scenario_file,
                )
                runs.append(record)
                if on_run is not None:
                    on_run(record)
                if record["interrupted"] and not record["signal_sent"]:
                    stopped_by = record["interrupted"]  # a person's Ctrl-C: stop the soak
                    break
                # A SIGTERM sent after its run ended lands on the outer handler.
                if record["signal_sent"] and not record["interrupted"] and outer.received:
                    outer.received.pop(0)
            if outer.received and stopped_by is None:
                stopped_by = outer.received[0]
    finally:
        root.removeHandler(log_handler)
        log_handler.close()
    return _Result(
        runs,
        seconds=time.monotonic() - started,
        seed=seed,
        protocol=protocol,
        out=out,
        kinds=(FAULT_KINDS_INJECTED, FAULT_KINDS),
        stopped_by=stopped_by,
    )


def _Result(runs, *, seconds, seed, protocol, out, kinds, stopped_by) -> dict:
    injected_kinds, counted_kinds = kinds
    exit_codes: dict[str, int] = {}
    episodes: dict[str, int] = {}
    for record in runs:
        exit_codes[str(record["exit_code"])] = exit_codes.get(str(record["exit_code"]), 0) + 1
        episodes[record["kind"]] = episodes.get(record["kind"], 0) + 1
    connected = [record for record in runs if not record["disconnected"]]
    cut = [record for record in runs if record["disconnected"]]
    result = {
        "seconds": round(seconds, 1),
        "seed": seed,
        "protocol": protocol,
        "runs": len(runs),
        "sim_seconds": round(sum(record["sim_seconds"] for record in runs), 1),
        "episodes": episodes,
        "exit_codes": exit_codes,
        "goals_written": sum(record["goals_written"] for record in runs),
        "goals_outside_limits": sum(record["goals_outside_limits"] for record in runs),
        "torque_on_at_exit": sorted({i for r in connected for i in r["torque_on_truth"]}),
        "torque_on_after_disconnect": sorted({i for r in cut for i in r["torque_on_truth"]}),
        "torque_reports_match": all(
            record["torque_on_truth"] == record["torque_on_reported"] for record in runs
        ),
        "faults_injected": {
            kind: sum(record["faults_injected"].get(kind, 0) for record in runs)
            for kind in injected_kinds
        },
        "faults_counted": {
            kind: sum(record["faults_counted"].get(kind, 0) for record in runs)
            for kind in counted_kinds
        },
        "summary_written": bool(runs) and all(record["summary_written"] for record in runs),
        "log_written": bool(runs)
        and all(record["log_written"] for record in runs if record["started"]),
        "stopped_by": stopped_by,
        "out_dir": str(out),
    }
    result["ok"] = bool(
        runs
        and result["goals_outside_limits"] == 0
        and not result["torque_on_at_exit"]
        and result["torque_reports_match"]
        and result["summary_written"]
        and result["log_written"]
    )
    (out / "soak.json").write_text(dumps_strict({**result, "run_records": runs}, indent=2))
    return result
