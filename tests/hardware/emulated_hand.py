"""An emulated Model O bus for the hardware tests (used by conftest.py and the tests)."""

import math

from ijpf_drake.hardware import dynamixel_protocol as dxl
from ijpf_drake.hardware.dynamixel import DynamixelConfig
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


def MakeEmulatorAndConfig(**config_fields):
    config = DynamixelConfig(latency_timer_ms=LATENCY_MS, **config_fields)
    emulator = DynamixelEmulator(
        ids=config.ids,
        model=config.motor_model,
        initial_positions_ticks=StartTicks(config),
        speed_rad_per_s=8.0,
    )
    config.port = emulator.port_name
    return emulator, config
