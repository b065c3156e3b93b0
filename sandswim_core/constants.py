"""Physics and hardware constants: the one place they are defined.

Units are SI unless the name says otherwise (``_us`` microseconds, ``_deg`` degrees).
"""
from __future__ import annotations

import math

#: Servo frame period (s): hobby servos expect one pulse every 20 ms.
FRAME_PERIOD_S = 0.020
FRAME_PERIOD_NS = 20_000_000
#: Standard gravity (m/s^2).
GRAVITY = 9.81


def speed_from_datasheet(seconds_per_60deg: float) -> float:
    """No-load angular speed (rad/s) from a datasheet figure 'seconds per 60 degrees'."""
    return (math.pi / 3.0) / seconds_per_60deg


#: Hitec HSR-5980SG datasheet (REFERENCE.md): supply voltage (V) -> (s/60deg, stall torque N m).
#: The 6.0 V row is unconfirmed; both are no-load speeds (slower under load).
HSR_5980SG = {
    7.4: {"seconds_per_60deg": 0.14, "stall_torque": 2.94},
    6.0: {"seconds_per_60deg": 0.17, "stall_torque": 2.35},
}
SERVO_MODELS = {"HSR-5980SG": HSR_5980SG}


def servo_max_speed(model: str, supply_voltage: float) -> float:
    """Datasheet no-load speed (rad/s) of ``model`` at ``supply_voltage`` (V).

    Linear interpolation between the listed voltages, clamped to the table's ends.
    """
    table = SERVO_MODELS[model]
    volts = sorted(table)
    speeds = [speed_from_datasheet(table[v]["seconds_per_60deg"]) for v in volts]
    if supply_voltage <= volts[0]:
        return speeds[0]
    if supply_voltage >= volts[-1]:
        return speeds[-1]
    for (v0, s0), (v1, s1) in zip(zip(volts, speeds), zip(volts[1:], speeds[1:])):
        if v0 <= supply_voltage <= v1:
            return s0 + (s1 - s0) * (supply_voltage - v0) / (v1 - v0)
    raise AssertionError("unreachable")


#: CD4017 decade counter: outputs Q0..Q9, Q0 is the idle output, so at most 9 servo channels.
CD4017_MAX_CHANNELS = 9

#: The lab's container (CONTRACT §2): x along the long side, y across, metres.
CONTAINER_LENGTH_M = 1.10
CONTAINER_WIDTH_M = 0.36
