"""The arduino family's template context: register values, pins, estimator, trajectory, safety.

From a validated :class:`~.description.Description`, the robot and the controller this computes
everything templates/board/arduino/ prints: Timer1's CTC settings for the period, Timer2's PWM
mode and its compare outputs, the port bits of every pin (DDRx, PORTx), the encoders'
interrupts (INT0/INT1 or the pin-change groups), TWBR, UBRR0, the watchdog's prescaler, the
command-to-duty map. The estimator program, the jerk-limited reference and the MPU-6050 bus's
time limits are built by the stm32f4 family's context functions, which read only chip-neutral
fields of a description (the estimator's kind and filters, the encoders' resolution, the IMU's
position, the trajectory, the SCL frequency); the templates that print them are listed by path,
not copied. So is the portable part of the safety layer (the IMU checks, the fall checks, the
start sequence, the ARM/GO commands): twsb_safety.c includes the stm32f4 family's
twsb_safety_logic.c.j2, which holds no register and no template variable.
"""

from __future__ import annotations

import math

from ...codegen.printers import c_float_literal
from ...errors import TwsbError
from . import chip
from ..parts import imu_context
from .description import Description, check_against

__all__ = ["firmware_context", "watchdog_choice"]


def watchdog_choice(board: Description, period: float):
    """(WDP3:0, timeout in ms) of the AVR watchdog: the board's control.watchdog, else the
    shortest timeout of at least 50 ms and 5 periods."""
    if board.safety["watchdog"] is not None:
        want = round(board.safety["watchdog"] * 1000)
        return next((k, v) for k, v in chip.WDT_TIMEOUTS_MS.items() if v == want)
    floor = max(50.0, 5000.0 * period)
    for k, v in chip.WDT_TIMEOUTS_MS.items():
        if v >= floor - 1e-9:
            return k, v
    raise TwsbError(f"{board.path}: no AVR watchdog timeout spans 5 periods of {period} s "
                    "(8 s at most): set control.watchdog")


def _pin(name, **extra):
    p = chip.PINS[name]
    return {"name": name, "port": p.port, "bit": p.bit, "pcint": p.pcint, **extra}


def _encoders(board):
    """Each encoder's pins and their interrupt: INT0/INT1 (any edge, EICRA ISCn0) for D2/D3,
    else the pin-change group of the pin's port (PCICR bit, PCMSKn bit)."""
    out, groups, ints = [], {}, {}
    for index, side in enumerate(("left", "right")):
        e = board.encoders[side]
        pins = []
        for ch in ("a", "b"):
            p = _pin(getattr(e, ch), pull=int(e.pull == "up"))
            if p["name"] in chip.INT_PINS:
                p["int"] = chip.INT_PINS[p["name"]]
                ints.setdefault(p["int"], []).append(index)
            else:
                p["int"] = None
                group = chip.PCINT_GROUPS[p["port"]]
                p["group"] = group
                groups.setdefault(group, {"group": group, "port": p["port"], "mask": 0,
                                          "encoders": [], "names": []})
                groups[group]["mask"] |= 1 << p["bit"]
                groups[group]["names"].append(p["name"])
                if index not in groups[group]["encoders"]:
                    groups[group]["encoders"].append(index)
            pins.append(p)
        out.append({"side": side, "index": index, "a": pins[0], "b": pins[1], "sign": e.sign,
                    "rad_per_count": c_float_literal(e.rad_per_count * e.sign),
                    "counts_per_rev": e.counts_per_rev, "gear_ratio": e.gear_ratio})
    return out, [groups[g] for g in sorted(groups)], \
        [{"int": i, "encoders": v} for i, v in sorted(ints.items())]


def _ports(board):
    """{port: {"ddr": bits driven, "pull": bits pulled up}}: the bridge pins outputs (low at
    reset), the encoder pins inputs with the pull-up if asked; the TWI's pins are the TWI's."""
    ports = {port: {"ddr": 0, "pull": 0, "names": []} for port in "BCD"}
    for m in board.motors.values():
        for name in (m.in1, m.in2, m.pwm):
            p = chip.PINS[name]
            ports[p.port]["ddr"] |= 1 << p.bit
            ports[p.port]["names"].append(name)
    if board.stby is not None:
        p = chip.PINS[board.stby]
        ports[p.port]["ddr"] |= 1 << p.bit
        ports[p.port]["names"].append(board.stby)
    for e in board.encoders.values():
        for name in (e.a, e.b):
            p = chip.PINS[name]
            if e.pull == "up":
                ports[p.port]["pull"] |= 1 << p.bit
    return [{"port": k, "ddr": f"0x{v['ddr']:02X}u", "pull": f"0x{v['pull']:02X}u",
             "ddr_mask": v["ddr"], "names": v["names"]} for k, v in ports.items()]


def _safety(board: Description, period: float) -> dict:
    from ..stm32f4.context import start_sequence
    s, imu = board.safety, board.imu
    whole = lambda seconds: max(1, math.ceil(seconds / period - 1e-9))  # noqa: E731
    wdp, wd_ms = watchdog_choice(board, period)
    return {"imu_max_missed": s["imu_max_missed"],
            "tilt_hold": s["tilt_hold"], "tilt_hold_periods": whole(s["tilt_hold"]),
            "rearm_band": c_float_literal(s["rearm_band"]), "rearm_hold": s["rearm_hold"],
            "rearm_hold_periods": whole(s["rearm_hold"]),
            "accel_saturated": c_float_literal(32766.5 * imu.accel_lsb),
            "gyro_saturated": c_float_literal(32766.5 * imu.gyro_lsb),
            "watchdog_ms": wd_ms, "wdp": wdp,
            **start_sequence(board, period)}


def firmware_context(board: Description, spec, controller) -> dict:
    """Every variable of templates/board/arduino/ for ``board`` with ``controller`` on ``spec``."""
    from ..stm32f4.context import estimator_context, i2c_timing, trajectory_context
    command = check_against(board, controller, spec)
    period = controller.period
    prescaler, cs1, ocr1a = chip.timer1_ctc(period)
    mode, pwm_prescaler, cs2, pwm_made = chip.timer2_pwm(board.pwm_hz)
    ubrr, u2x, baud_error = chip.uart_divisor(board.baud)
    motors = []
    for index, side in enumerate(("left", "right")):
        m = board.motors[side]
        unit = chip.PWM_OUTPUTS[m.pwm][1]
        motors.append({"side": side, "index": index, "sign": m.sign, "unit": unit,
                       "ocr": f"OCR2{unit}", "com1": f"COM2{unit}1",
                       "in1": _pin(m.in1), "in2": _pin(m.in2), "pwm": _pin(m.pwm)})
    encoders, pcint_groups, int_lines = _encoders(board)
    imu = board.imu
    tm = board.torque_model
    fall = board.fall_limit if board.fall_limit is not None else controller.fall_limit
    return {
        "board": board, "board_name": board.name, "family": board.family,
        "mcu": chip.MCU, "f_cpu_hz": chip.F_CPU_HZ,
        "flash_bytes": chip.FLASH_BYTES, "sram_bytes": chip.SRAM_BYTES,
        "bootloader_bytes": chip.BOOTLOADER_BYTES[board.family],
        "fqbn": chip.FQBN[board.family],
        "control_period_s": c_float_literal(period),
        "timer1_prescaler": prescaler, "timer1_cs": cs1, "timer1_ocr1a": ocr1a,
        "max_overruns": board.max_overruns, "fall_limit": c_float_literal(fall),
        "ports": _ports(board),
        **imu_context(imu), "twbr": chip.twi_bit_rate(imu.i2c_hz), "i2c": i2c_timing(board, period),
        "sda": _pin(imu.sda), "scl": _pin(imu.scl),
        "encoders": encoders, "pcint_groups": pcint_groups, "int_lines": int_lines,
        "motors": motors, "bridge": board.bridge,
        "stby": _pin(board.stby) if board.stby else None,
        "pwm_mode": mode, "pwm_prescaler": pwm_prescaler, "pwm_cs": cs2,
        "pwm_hz": f"{pwm_made:.6g}",
        "supply_voltage": c_float_literal(board.supply_voltage), "command": command,
        "torque_constant": c_float_literal(tm["torque_constant"]),
        "back_emf_constant": c_float_literal(tm["back_emf_constant"]),
        "resistance": c_float_literal(tm["resistance"]),
        "baud": board.baud, "ubrr": ubrr, "u2x": u2x,
        "baud_error": f"{100 * baud_error:+.2f}",
        "telemetry_every": board.telemetry_every,
        "estimator": estimator_context(board, period, spec),
        "safety": _safety(board, period),
        "trajectory": trajectory_context(board),
    }
