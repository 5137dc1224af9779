"""The stm32f4 board layer's template context: register values, pin set-up, estimator, trajectory.

From a validated :class:`~.description.Description`, the robot and the controller this computes
everything templates/board/stm32f4/ prints: the clock tree's register values (RCC_PLLCFGR,
RCC_CFGR, FLASH_ACR; RM0090 sec. 6.3, 3.9), the peripheral clock enables, the GPIO alternate
functions of every pin, the encoder, PWM, I2C and USART settings, the command-to-duty map, the
estimator program (twsbgen.estimator) printed as C and as its Python reference, and the
jerk-limited reference (twsbgen.trajectory) as a table of segment knots with the segment
polynomial printed by the same float32 printer. Register addresses and bit positions are those
of RM0090 (.chip); the generated twsb_stm32f4.h defines them, so a user's CMSIS headers can
replace it.
"""

from __future__ import annotations

import math

from ... import estimator as est
from ...codegen import fastatan2
from ...codegen.printers import Float32CPrinter, c_float_literal, drop_unread, python_float_literal
from ...trajectory import jerk_limited_knots, segment_polynomials
from .chip import ALTERNATE, APB1, APB2, BREAK_IRQ, HSI_HZ, I2C_IRQ, IRQ, PPRE, PULLS, TIMERS
from ..parts import imu_context
from .description import Description, check_against, i2c_read_us

__all__ = ["firmware_context", "estimator_context", "trajectory_context", "safety_context",
           "start_sequence", "watchdog_timeout", "i2c_timing"]


def _hex(value):
    return f"0x{value:08X}u"


def _pin(name):
    return {"name": name, "port": name[1], "port_index": ord(name[1]) - ord("A"),
            "pin": int(name[2:])}


def _clock_registers(clock):
    pllcfgr = (clock.pllm | (clock.plln << 6) | (((clock.pllp // 2) - 1) << 16) | (1 << 22)
               | (clock.pllq << 24))
    cfgr = (PPRE[clock.apb1_div] << 10) | (PPRE[clock.apb2_div] << 13)   # HPRE = /1
    acr = clock.flash_wait_states | (1 << 8) | (1 << 9) | (1 << 10)      # PRFTEN ICEN DCEN
    return {"pllcfgr": _hex(pllcfgr), "cfgr_prescalers": _hex(cfgr), "flash_acr": _hex(acr),
            "flash_latency": clock.flash_wait_states}


def _pins(board):
    """[pin] for every pin the board uses, in a fixed order: mode (1 output, 2 alternate
    function), af, open_drain, pull (GPIOx_PUPDR's 2-bit code, chip.PULLS): the I2C pins
    open-drain with the pull-up (the bus needs one; external resistors add to it), the encoder
    pins as the board file says (encoders.*.pull), the rest none."""
    rows = []
    imu = board.imu
    rows.append((imu.scl, "af", ALTERNATE[f"{imu.i2c}_SCL"][imu.scl], True, "up"))
    rows.append((imu.sda, "af", ALTERNATE[f"{imu.i2c}_SDA"][imu.sda], True, "up"))
    for side in ("left", "right"):
        e = board.encoders[side]
        rows.append((e.a, "af", ALTERNATE[f"{e.timer}_CH1"][e.a], False, e.pull))
        rows.append((e.b, "af", ALTERNATE[f"{e.timer}_CH2"][e.b], False, e.pull))
    for side in ("left", "right"):
        m = board.motors[side]
        rows.append((m.pwm, "af", ALTERNATE[f"{board.pwm_timer}_CH{m.channel}"][m.pwm], False,
                     "none"))
        rows += [(p, "out", 0, False, "none") for p in m.direction]
    rows.append((board.uart_tx, "af", ALTERNATE[f"{board.uart}_TX"][board.uart_tx], False, "none"))
    rows.append((board.uart_rx, "af", ALTERNATE[f"{board.uart}_RX"][board.uart_rx], False, "none"))
    if board.break_input is not None:     # pulled to its inactive level: unwired, it never breaks
        rows.append((board.break_input, "af",
                     ALTERNATE[f"{board.pwm_timer}_BKIN"][board.break_input], False,
                     "up" if board.break_active == "low" else "down"))
    out = []
    for name, mode, af, od, pull in rows:
        p = _pin(name)
        p.update({"mode": 2 if mode == "af" else 1, "af": af, "open_drain": int(od),
                  "pull": PULLS[pull], "pull_name": f"TWSB_GPIO_PUPDR_{pull.upper()}"})
        out.append(p)
    return out


def _enables(board):
    apb1, apb2 = {"PWR"}, set()
    for periph in [board.control_timer, board.pwm_timer, board.imu.i2c, board.uart,
                   *(e.timer for e in board.encoders.values())]:
        (apb1 if periph in APB1 else apb2).add(periph)
    ports = sorted({p["port_index"] for p in _pins(board)})
    return {"ahb1": _hex(sum(1 << i for i in ports)),
            "apb1": _hex(sum(1 << APB1[p] for p in apb1)),
            "apb2": _hex(sum(1 << APB2[p] for p in apb2)),
            "apb1_names": " ".join(sorted(apb1)), "apb2_names": " ".join(sorted(apb2)) or "none",
            "ahb1_names": " ".join(f"GPIO{chr(65 + i)}" for i in ports)}


def _estimator_rows(program, printer_class, names_fmt):
    names = {s: names_fmt["sensor"].format(s.name) for s in program.sensors}
    names.update({s: names_fmt["state"].format(s.name) for s in program.state})
    names.update({s: names_fmt["param"].format(s.name) for s, _ in program.parameters})
    for a in program.start + program.step:
        names.setdefault(a.symbol, a.name)
    printer = printer_class(names)

    def lines(assignments, keep):
        # one function's locals (Float32CPrinter.define), less those only a fusion read
        printer.begin_function()
        rows = []
        for a in assignments:
            rows.append({"target": a.name, "code": printer.expression(a.expr)})
            printer.define(a.symbol, a.expr)
        return drop_unread(rows, {names[s] for s in keep if s in names})

    def writes(updates):
        return [{"target": names[s], "code": printer.expression(v)} for s, v in updates]
    start_reads = [v for _, v in program.start_updates]
    step_reads = [v for _, v in program.updates] + list(program.outputs.values())
    return {"start": lines(program.start, start_reads), "step": lines(program.step, step_reads),
            "start_updates": writes(program.start_updates), "updates": writes(program.updates),
            "outputs": [{"name": k, "code": printer.expression(v)}
                        for k, v in program.outputs.items()],
            "libm": sorted(printer.functions_used)}


def estimator_context(board: Description, period: float, spec=None) -> dict:
    """The estimator's rows; the observer (kind "observer") is designed here from the robot
    (``spec``: its linearisation at the trim) and the board's IMU position and encoders."""
    design, kind = None, board.estimator
    if kind == "observer":
        from ...model import derive
        step = min(e.rad_per_count for e in board.encoders.values())
        # designed at the robot's trim (upright, or leaning: model.Trim)
        design = est.observer_design(derive(spec), period, board.imu.position, step)
    program = est.estimator_program(kind, period, board.crossover_hz,
                                    board.wheel_rate_cutoff_hz, board.kalman, observer=design)
    c = _estimator_rows(program, est.EstimatorCPrinter,
                        {"sensor": "s->{}", "state": "e->{}", "param": "p->{}"})
    py = _estimator_rows(program, est.EstimatorPythonPrinter,
                         {"sensor": 's["{}"]', "state": 'e["{}"]', "param": 'p["{}"]'})
    params = [{"name": s.name, "c": c_float_literal(v), "py": python_float_literal(v)}
              for s, v in program.parameters]
    return {"kind": program.kind, "c": c, "py": py, "params": params,
            "state": [s.name for s in program.state], "sensors": list(est.SENSORS),
            "outputs": list(est.OUTPUTS), "atan2_bound": fastatan2.BOUND_TEXT}


def trajectory_context(board: Description) -> dict:
    t = board.trajectory
    knots = jerk_limited_knots(t["distance"], t["v_max"], t["a_max"], t["j_max"], t["start"])
    segment = segment_polynomials()
    # The segment's symbols s, p0, v0, a0, j are the fields of one knot of the table.
    fields = {"s": "s", "p0": "k->p0", "v0": "k->v0", "a0": "k->a0", "j": "k->jerk"}
    names = {x: fields[x.name] for e in segment.values() for x in e.free_symbols}
    printer = Float32CPrinter(names)
    return {"knots": [{k: c_float_literal(v) for k, v in zip(("t0", "p0", "v0", "a0", "jerk"), row)}
                      for row in knots],
            "end": c_float_literal(t["distance"]),
            "code": {k: printer.expression(e) for k, e in segment.items()},
            **{k: t[k] for k in t}}


I2C_TRIES = 3   # attempts per transfer: a glitch is retried, a dead bus is not retried for long


def i2c_timing(board: Description, period: float) -> dict:
    """The MPU-6050 bus's time limits, us (twsb_board.h): a byte is 9 clocks; a wait for one
    event gives up after 4 bytes' time (clock stretching included), at least 100 us; the 14-byte
    read (START, address, register, repeated START, address, 14 data, STOP: 17 bytes and the
    conditions) is counted as 20 bytes; a read's deadline in the control step, over its retries,
    is the smaller of TRIES reads and three quarters of the control period (the rest is the
    step's computing, about 1 % of a 1 ms period), but never less than one read; at
    init every try may also wait out a busy bus and clear it (nine clocks and a START and STOP,
    10 us each: 120 us)."""
    byte_us = 9e6 / board.imu.i2c_hz
    read_us = i2c_read_us(board.imu.i2c_hz)
    wait_us = max(100, math.ceil(4 * byte_us))
    return {"wait_us": wait_us, "read_us": read_us,
            "deadline_us": max(read_us, min(I2C_TRIES * read_us, round(period * 1e6) * 3 // 4)),
            "init_deadline_us": I2C_TRIES * (read_us + wait_us + 120), "tries": I2C_TRIES}


def watchdog_timeout(board: Description, period: float) -> float:
    """s: the board's control.watchdog, else 50 ms or 5 periods, whichever is longer."""
    return board.safety["watchdog"] or max(0.05, 5 * period)


def safety_context(board: Description, period: float) -> dict:
    """twsb_safety.h's constants: the hold times in whole periods, the saturation ends of the
    IMU's int16 (half an LSB inside), the IWDG reload (1 ms a count at LSI / 32)."""
    s, imu = board.safety, board.imu
    return {"imu_max_missed": s["imu_max_missed"],
            "tilt_hold": s["tilt_hold"], "tilt_hold_periods": max(1, math.ceil(s["tilt_hold"] / period - 1e-9)),
            "rearm_band": c_float_literal(s["rearm_band"]), "rearm_hold": s["rearm_hold"],
            "rearm_hold_periods": max(1, math.ceil(s["rearm_hold"] / period - 1e-9)),
            "accel_saturated": c_float_literal(32766.5 * imu.accel_lsb),
            "gyro_saturated": c_float_literal(32766.5 * imu.gyro_lsb),
            "watchdog_ms": max(2, round(watchdog_timeout(board, period) * 1000)),
            **start_sequence(board, period)}


def start_sequence(board: Description, period: float) -> dict:
    """The start sequence's constants (twsb_safety.h): the calibration window and its timeout,
    the arming hold, in whole periods; the motion bounds and the arming band; the move's start."""
    c, s = board.calibration, board.safety
    whole = lambda seconds: max(1, math.ceil(seconds / period - 1e-9))  # noqa: E731
    return {"cal_time": c["time"], "cal_samples": whole(c["time"]),
            "cal_timeout": c["timeout"], "cal_timeout_periods": whole(c["timeout"]),
            "cal_gyro_motion": c_float_literal(c["gyro_motion"]),
            "cal_accel_motion": c_float_literal(c["accel_motion"]),
            "arm_band": c_float_literal(s["arm_band"]), "arm_hold": s["arm_hold"],
            "arm_hold_periods": whole(s["arm_hold"]),
            "start_on_command": int(board.start_on == "command")}


def firmware_context(board: Description, spec, controller) -> dict:
    """Every variable of templates/board/stm32f4/ for ``board`` with ``controller`` on ``spec``."""
    command = check_against(board, controller, spec)
    clock = board.clock
    period = controller.period
    ctrl_clock = clock.timer_clock_hz(board.control_timer)
    pwm_clock = clock.timer_clock_hz(board.pwm_timer)
    motors = []
    for side in ("left", "right"):
        m = board.motors[side]
        motors.append({"side": side, "channel": m.channel, "sign": m.sign,
                       "pwm": _pin(m.pwm), "direction": [_pin(p) for p in m.direction]})
    encoders = []
    for side in ("left", "right"):
        e = board.encoders[side]
        encoders.append({"side": side, "timer": e.timer, "sign": e.sign,
                         "rad_per_count": c_float_literal(e.rad_per_count * e.sign),
                         "counts_per_rev": e.counts_per_rev, "gear_ratio": e.gear_ratio})
    ccmr, ccer = [0, 0], 0
    for m in board.motors.values():
        ccmr[(m.channel - 1) // 2] |= 0x68 << (8 * ((m.channel - 1) % 2))   # OCxM = PWM 1, OCxPE
        ccer |= 1 << (4 * (m.channel - 1))
    imu = board.imu
    tm = board.torque_model
    fall = board.fall_limit if board.fall_limit is not None else controller.fall_limit
    i2c_ccr = (max(4, clock.pclk1_hz // (2 * imu.i2c_hz)) if imu.i2c_hz <= 100_000
               else max(1, math.ceil(clock.pclk1_hz / (3 * imu.i2c_hz))))
    trise = (clock.pclk1_hz // 1_000_000 + 1 if imu.i2c_hz <= 100_000
             else clock.pclk1_hz * 300 // 1_000_000_000 + 1)
    return {
        "board": board, "board_name": board.name, "clock": clock, **_clock_registers(clock),
        "hsi_hz": HSI_HZ, "control_period_us": controller.period_us,
        "control_period_s": c_float_literal(period),
        "control_timer": board.control_timer, "control_irq": IRQ[board.control_timer],
        "control_timer_bits": TIMERS[board.control_timer][1],
        "control_timer_apb": TIMERS[board.control_timer][0],
        "control_timer_clock_hz": ctrl_clock,
        "max_overruns": board.max_overruns, "fall_limit": c_float_literal(fall),
        "enables": _enables(board), "pins": _pins(board),
        **imu_context(imu), "i2c_freq_mhz": clock.pclk1_hz // 1_000_000, "i2c_ccr": i2c_ccr, "i2c_trise": trise,
        "i2c_fast": int(imu.i2c_hz > 100_000), "i2c": i2c_timing(board, period),
        "imu_read": board.imu_read(period), "i2c_irq": I2C_IRQ[imu.i2c],
        "i2c_scl": _pin(imu.scl), "i2c_sda": _pin(imu.sda),
        "encoders": encoders, "motors": motors, "pwm_timer": board.pwm_timer,
        "pwm_advanced": int(board.pwm_timer in ("TIM1", "TIM8")),
        "pwm_break": None if board.break_input is None else {
            "pin": board.break_input, "active_high": int(board.break_active == "high"),
            "handler": BREAK_IRQ[board.pwm_timer][0], "irq": BREAK_IRQ[board.pwm_timer][1]},
        "pwm_timer_apb": TIMERS[board.pwm_timer][0],
        "pwm_hz": board.pwm_hz, "pwm_clock_hz": pwm_clock,
        "pwm_arr": pwm_clock // board.pwm_hz - 1, "pwm_ccmr1": f"0x{ccmr[0]:04X}u",
        "pwm_ccmr2": f"0x{ccmr[1]:04X}u", "pwm_ccer": f"0x{ccer:04X}u", "h_bridge": board.h_bridge,
        "supply_voltage": c_float_literal(board.supply_voltage), "command": command,
        "torque_constant": c_float_literal(tm["torque_constant"]),
        "back_emf_constant": c_float_literal(tm["back_emf_constant"]),
        "resistance": c_float_literal(tm["resistance"]),
        "uart": board.uart, "uart_apb": "APB2" if board.uart == "USART1" else "APB1",
        "uart_clock_hz": clock.pclk2_hz if board.uart == "USART1" else clock.pclk1_hz,
        "baud": board.baud, "telemetry_every": board.telemetry_every,
        "estimator": estimator_context(board, period, spec),
        "safety": safety_context(board, period),
        "trajectory": trajectory_context(board),
    }

