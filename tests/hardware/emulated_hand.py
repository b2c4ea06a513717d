"""An emulated Model O bus for the hardware tests (used by conftest.py and the tests)."""

import math

from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.dynamixel_bus import DynamixelConfig
from ijpf_drake.hardware.emulator import DynamixelEmulator

# Generous: the SDK's status timeout is 2 * latency + 2 ms, and the machine is shared.
LATENCY_MS = 100.0
START_ANGLES = [math.radians(45.0), 0.5, 0.6, 0.7]  # [abduction, right, left, thumb]


def StartTicks(config: DynamixelConfig, angles=START_ANGLES) -> list[int]:
    model = dxl.GetMotorModel(config.motor_model)
    return [
        dxl.RadiansToTicks(angle, model=model, direction=direction, offset=offset)
        for angle, direction, offset in zip(angles, config.directions, config.offsets)
    ]


def EmulatorFor(config: DynamixelConfig, angles=START_ANGLES, faults=None) -> DynamixelEmulator:
    """An emulated bus for ``config`` (its motors at ``angles``, ``faults`` injected);
    ``config.port`` becomes the emulator's port."""
    emulator = DynamixelEmulator(
        ids=config.ids,
        model=config.motor_model,
        initial_positions_ticks=StartTicks(config, angles),
        speed_rad_per_s=8.0,
        faults=faults,
    )
    config.port = emulator.port_name
    return emulator


def MakeEmulatorAndConfig(angles=START_ANGLES, faults=None, **config_fields):
    config = DynamixelConfig(latency_timer_ms=LATENCY_MS, **config_fields)
    return EmulatorFor(config, angles, faults), config


def HardwareScenario(config: DynamixelConfig, media, *, duration=1.0, extra: str = ""):
    """``diagrams/hardware.yaml`` on the emulated bus of ``config`` with the soak's replay
    media (video, calibration), run as fast as it goes, with ``extra`` YAML merged in."""
    from ijpf_drake.hardware.soak import TAG_ID, TAG_SIZE_M
    from ijpf_drake.scenario import LoadScenario

    video, calibration = media
    text = (
        f"{{station: !HardwareStation {{dynamixel: {{port: {config.port}, protocol: {config.protocol}, "
        f"motor_model: {config.motor_model}, latency_timer_ms: {config.latency_timer_ms}, "
        f"shutdown_timeout_s: {config.shutdown_timeout_s}}}, "
        f"camera: {{source: {video}, calibration_file: {calibration}, undistort: false}}}}, "
        f"pom: !CameraPom {{tag_id: {TAG_ID}, tag_size: {TAG_SIZE_M}}}, duration: {duration}, "
        f"filter: {{n_particles: 500}}, simulator_config: {{target_realtime_rate: 0.0}}"
        f"{', ' + extra if extra else ''}}}"
    )
    return LoadScenario(filename="diagrams/hardware.yaml", scenario_text=text)


# A scenario that is done within a few seconds on a still tag: a baseline estimator
# that hands over after one update and a path 10 um across (every waypoint reached).
# The replayed tag does not follow the motors, so the exploratory moves are the
# paper's 0.02 rad: at the default 0.06 the moves the estimate predicts are far
# beyond the still tag's noise, and the shared test's predictive check never passes.
DONE_EXTRA = (
    "estimator: {name: rls, options: {tolerance: 1.0e+9, patience: 1}}, path: {size: 1.0e-5}, "
    "exploration: {amplitude: 0.02}"
)
