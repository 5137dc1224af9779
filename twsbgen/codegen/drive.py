"""The firmware's drive commands (docs/board.md, "Driving it"): the limits of the forward-speed
and turn-rate commands a board takes over its UART, from the board file's move and the robot.

"V <m/s>" sets a forward speed, ramped at the move's a_max and clamped to its v_max; "W <rad/s>"
a turn rate (positive turns left, counter-clockwise seen from above), whose wheel speeds
(rate x track / 2) are held to the same v_max and a_max. A target not refreshed for
DRIVE_TIMEOUT falls back to 0 (a dropped radio link stops the robot). A robot without a
differential mode, or without roles.track_width, takes no turn command (its limit is 0).
"""

from __future__ import annotations

import math

from .printers import c_float_literal

__all__ = ["DRIVE_TIMEOUT", "drive_limits", "drive_context"]

DRIVE_TIMEOUT = 1.0     # s without a new V or W line before the targets fall back to 0
# A board file's telemetry.drive = false leaves the commands out (TWSB_DRIVE 0: about 2 KB of an
# ATmega328P's flash); V and W lines are then dropped as any other unknown line.


def drive_limits(spec, trajectory: dict, period: float) -> dict:
    """The drive's limits in SI: speed_max (m/s), speed_step (m/s a period), turn_rate_max
    (rad/s, 0 without a turn), turn_step (rad/s a period), delta_step (rad of the differential
    wheel mode (phi_right - phi_left)/2 per rad/s of turn rate and period: track / (2 R) x
    period), timeout (periods); ``trajectory``: the board description's move (v_max, a_max)."""
    v, a = trajectory["v_max"], trajectory["a_max"]
    track = spec.track_width if spec.structure.has_differential else None
    turn = track is not None
    return {"speed_max": v, "speed_step": a * period,
            "turn_rate_max": 2 * v / track if turn else 0.0,
            "turn_step": 2 * a / track * period if turn else 0.0,
            "delta_step": track / (2 * spec.wheel_radius) * period if turn else 0.0,
            "timeout": max(1, math.ceil(DRIVE_TIMEOUT / period - 1e-9)), "track": track}


def drive_context(spec, trajectory: dict, period: float, enabled: bool = True) -> dict:
    """:func:`drive_limits` as the C literals twsb_safety.h prints (the timeout in periods);
    enabled: the board file's telemetry.drive."""
    limits = drive_limits(spec, trajectory, period)
    out = {k: c_float_literal(limits[k]) for k in ("speed_max", "speed_step", "turn_rate_max",
                                                   "turn_step", "delta_step")}
    out.update(timeout=limits["timeout"], timeout_s=DRIVE_TIMEOUT, rate_hz=c_float_literal(1 / period),
               track=limits["track"], turn=int(limits["track"] is not None), enabled=int(enabled))
    return out
