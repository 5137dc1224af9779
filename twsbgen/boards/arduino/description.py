"""The arduino family's description: an Arduino Uno or Nano board file (TOML), checked against
the ATmega328P (.chip).

A board file says how the firmware reaches the robot: the MCU (16 MHz; Timer1 in CTC mode makes
the control period), the MPU-6050 on the TWI (A4 SDA, A5 SCL: fixed on the chip) with its
address, ranges, mounting point and axes, the estimator, the quadrature encoders (A and B pins
per wheel, each on INT0/INT1 or a pin-change interrupt), the motors (an L298N: IN1, IN2 and EN
as the PWM; or a TB6612FNG: IN1, IN2, PWM and one STBY for both), the supply and the
command-to-duty map, the UART telemetry (D0/D1, the USB serial), the safety layer's times and
the trajectory. Every key has a default (examples/board_arduino_uno.toml spells them out);
``[mcu] family`` names the board the file is for. A problem is a SpecError naming file and key
(the CLI prints it as one line and exits 2); docs/board.md documents every key.

The stm32f4 family's loader has chip-neutral pieces (the axis check, the number checks), but
its module imports the STM32F407's tables (boards/stm32f4/chip.py) to read them, so this loader
has its own: nothing here names an STM32 fact.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from ...errors import SpecError
from ...spec import number, read_toml
from ..files import flag, imu_axes, merged, non_negative, one_of, positive, sign, whole
from ..parts import ACCEL_RANGES_G, AXES, GYRO_RANGES_DPS, Mpu6050, QuadratureEncoder
from . import chip

__all__ = ["FAMILIES", "Description", "Imu", "Encoder", "Motor", "load", "default",
           "check_against"]

FAMILIES = ("arduino-uno", "arduino-nano")
BRIDGES = ("l298n", "tb6612fng")
ESTIMATORS = ("observer", "complementary", "kalman")
COMMANDS = ("voltage", "torque")
PULLS = ("up", "none")                    # the AVR's port pins have a pull-up only
START_ON = ("command", "time")


@dataclass(frozen=True)
class Imu(Mpu6050):
    """MPU-6050 on the TWI (SDA A4, SCL A5): address, ranges, mounting point (m, body frame:
    forward, left, up from the middle of the wheel axle), which signed IMU axis points forward,
    left and up, and the SCL frequency (Hz)."""
    address: int
    accel_range_g: int
    gyro_range_dps: int
    position: tuple
    forward: str
    left: str
    up: str
    i2c_hz: int
    sda: str = chip.TWI_SDA
    scl: str = chip.TWI_SCL


@dataclass(frozen=True)
class Encoder(QuadratureEncoder):
    """A quadrature encoder on pins ``a`` and ``b`` (each on INT0/INT1 or its pin-change
    interrupt, both edges: x4), counts per motor revolution before quadrature, gear ratio
    (motor turns per wheel turn), sign (+1: counts up forward), pull ("up" or "none")."""
    a: str
    b: str
    counts_per_rev: int
    gear_ratio: float
    sign: int
    pull: str = "up"


@dataclass(frozen=True)
class Motor:
    """One motor's bridge inputs: IN1, IN2 (direction) and the PWM pin (the L298N's EN, the
    TB6612FNG's PWMA/PWMB), on a Timer2 output; sign +1: IN1 high drives it forward."""
    in1: str
    in2: str
    pwm: str
    sign: int


@dataclass(frozen=True)
class Clock:
    """The ATmega328P's clock (Hz): the crystal, no prescaler."""
    sysclk_hz: int


@dataclass(frozen=True)
class Description:
    """A validated Arduino Uno/Nano board file (see the module docstring); SI units.
    ``family``: the registered family that renders it (arduino-uno or arduino-nano)."""
    path: str
    digest: str
    name: str
    family: str
    control_period: float | None
    max_overruns: int
    imu: Imu
    estimator: str
    crossover_hz: float
    wheel_rate_cutoff_hz: float
    kalman: dict
    fall_limit: float | None
    safety: dict        # tilt_hold, rearm_band, rearm_hold, arm_band, arm_hold (s, rad),
                        # watchdog (s or None), imu_max_missed
    encoders: dict
    bridge: str
    stby: str | None
    pwm_hz: float
    supply_voltage: float
    command: str | None
    torque_model: dict
    motors: dict
    baud: int
    telemetry_every: int
    drive: bool = True         # the UART's drive commands V and W (docs/board.md, "Driving it")
    trajectory: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)
    start_on: str = "command"
    warnings: tuple = ()
    deadband: float = 0.0            # V, SIL's and PIL's motor model (twsbgen.sil.MotorModel)
    supply_resistance: float = 0.0   # ohm, likewise

    # twsb_board.c's Timer1 compare interrupt is ISR_NOBLOCK: a compare during a late step
    # nests and counts the overrun in that step (sil.FirmwareReference mirrors it)
    overrun_nests = True
    # the ATmega328P has no FMA unit: twsb_madd is the rounded product, then the sum
    # (templates/c/fmaf.c.j2); sil.FirmwareReference's references compute the same
    split_madd = True

    @property
    def clock(self):
        """The CPU clock, as the stm32f4 description names it (sysclk_hz): what PIL's cycle
        budget per period and its report count against."""
        return Clock(chip.F_CPU_HZ)

    def period(self, controller) -> float:
        """The control period (s): the board's, which must equal the controller's."""
        return controller.period if self.control_period is None else self.control_period


DEFAULTS = {
    "name": "uno",
    "mcu": {"family": "arduino-uno", "clock_hz": chip.F_CPU_HZ},
    "control": {"timer": "Timer1", "max_overruns": 0, "tilt_hold": 0.05, "rearm_band": 0.1,
                "rearm_hold": 1.0, "arm_band": 0.1, "arm_hold": 0.5},
    "calibration": {"time": 0.5, "timeout": 10.0, "gyro_motion": 0.05, "accel_motion": 1.0},
    "imu": {"sda": chip.TWI_SDA, "scl": chip.TWI_SCL, "address": 0x68, "accel_range_g": 4,
            "gyro_range_dps": 500, "position": [0.0, 0.0, 0.1], "forward": "+x", "left": "+y",
            "up": "+z", "i2c_hz": 400_000, "max_missed": 1},
    "estimator": {"kind": "observer", "crossover_hz": 0.5, "wheel_rate_cutoff_hz": 50.0,
                  "q_angle": 0.001, "q_bias": 0.003, "r_angle": 0.03},
    "encoders": {
        "left": {"a": "D2", "b": "D4", "counts_per_rev": 11, "gear_ratio": 30.0, "sign": 1,
                 "pull": "up"},
        "right": {"a": "A0", "b": "A1", "counts_per_rev": 11, "gear_ratio": 30.0, "sign": -1,
                  "pull": "up"},
    },
    "motors": {
        "bridge": "l298n", "pwm_hz": 31_372.5, "supply_voltage": 12.0,
        "torque_constant": 0.35, "back_emf_constant": 0.35, "resistance": 4.0,
        "deadband": 0.0, "supply_resistance": 0.0,
        "left": {"in1": "D7", "in2": "D8", "pwm": "D3", "sign": 1},
        "right": {"in1": "D9", "in2": "D10", "pwm": "D11", "sign": -1},
    },
    "telemetry": {"baud": 115_200, "every": 10, "drive": True},
    "trajectory": {"distance": 0.5, "v_max": 0.5, "a_max": 0.1, "j_max": 0.4, "start": 1.0,
                   "start_on": "command"},
}
SECTIONS = {k: set(v) for k, v in DEFAULTS.items() if isinstance(v, dict)}
SECTIONS["control"] |= {"period", "fall_limit", "watchdog"}
SECTIONS["motors"] |= {"command", "stby"}
SIDES = ("left", "right")


def pin(value, family, path, key):
    """An Arduino pin name of ``family``'s board with a digital port; one line otherwise."""
    board = "Nano" if family == "arduino-nano" else "Uno"
    known = "D0-D13, A0-A7" if board == "Nano" else "D0-D13, A0-A5"
    if not isinstance(value, str) or (value not in chip.PINS and value not in chip.NANO_ONLY):
        raise SpecError(path, key, f"{value!r} is not an Arduino {board} pin ({known})")
    if value in chip.NANO_ONLY:
        if board == "Uno":
            raise SpecError(path, key, f"{value} is not an Arduino Uno pin ({known}; A6 and A7 "
                            "are the Nano's, analog-only)")
        raise SpecError(path, key, f"{value} is analog-only (ADC{value[1]}: no port, no "
                        "interrupt): it can be neither driven nor read as a digital pin")
    return value


def pwm_pin(value, family, path, key):
    pin(value, family, path, key)
    if value not in chip.PWM_OUTPUTS:
        raise SpecError(path, key, f"{value} has no timer output for PWM (the ATmega328P's: "
                        f"{', '.join(chip.PWM_OUTPUTS)}; for the motors D3 and D11)")
    timer, unit = chip.PWM_OUTPUTS[value]
    if timer in chip.REFUSED_PWM:
        raise SpecError(path, key, f"{value} is OC{timer}{unit}, but {chip.REFUSED_PWM[timer]}")
    return value


def _fixed(value, want, role, path, key):
    if value != want:
        raise SpecError(path, key, f"{value!r}: the ATmega328P's {role} is fixed on {want}")
    return value


def _control_period(value, path, key):
    period = positive(value, path, key)
    if chip.timer1_ctc(period) is None:
        raise SpecError(path, key, f"{period} s is not a period Timer1 makes exactly at "
                        f"{chip.F_CPU_HZ} Hz in CTC mode (a whole number of cycles that a "
                        "prescaler 1, 8, 64, 256 or 1024 divides into at most 65536 counts: "
                        "up to 4.19 s)")
    return period


def _description_from(data, path, digest, family) -> Description:
    # The family first: another family's file would fail on its first foreign key, less clearly.
    mcu = data.get("mcu")
    given = mcu.get("family", family) if isinstance(mcu, dict) else family
    readable = (family,) if family == "arduino-uno" else FAMILIES  # a Uno file runs on a Nano
    if given not in readable:
        raise SpecError(path, "mcu.family", f"{given!r}: a board file for another family; the "
                        f"{family} loader reads only {' and '.join(readable)} files (choose the "
                        "--board that matches the file)")
    d = merged(data, path, DEFAULTS, SECTIONS)
    name = d["name"]
    if not isinstance(name, str) or not re.match(r"[A-Za-z][A-Za-z0-9_-]{0,63}\Z", name):
        raise SpecError(path, "name", f"{name!r} is not a name (letters, digits, _ and -)")
    mcu, control, imu, est, mot, tel = (d[k] for k in ("mcu", "control", "imu", "estimator",
                                                        "motors", "telemetry"))
    if whole(mcu["clock_hz"], path, "mcu.clock_hz", 1) != chip.F_CPU_HZ:
        raise SpecError(path, "mcu.clock_hz", f"{mcu['clock_hz']} Hz: the Uno and the Nano run "
                        f"at {chip.F_CPU_HZ} Hz (their crystal), the only clock this family knows")
    one_of(control["timer"], ("Timer1",), path, "control.timer")
    period = None
    if "period" in control:
        period = _control_period(control["period"], path, "control.period")
    fall = positive(control["fall_limit"], path, "control.fall_limit") \
        if "fall_limit" in control else None
    overruns = whole(control["max_overruns"], path, "control.max_overruns", 0, 1000)
    safety = {k: positive(control[k], path, f"control.{k}")
              for k in ("tilt_hold", "rearm_band", "rearm_hold", "arm_band", "arm_hold")}
    for k in ("rearm_band", "arm_band"):
        if safety[k] >= 0.5:
            raise SpecError(path, f"control.{k}", f"{safety[k]} rad is not upright (below 0.5 rad)")
    safety["watchdog"] = None
    if "watchdog" in control:
        wd = positive(control["watchdog"], path, "control.watchdog")
        ms = {round(v / 1000, 3): k for k, v in chip.WDT_TIMEOUTS_MS.items()}
        if round(wd, 3) not in ms:
            raise SpecError(path, "control.watchdog", f"{wd} s is not a timeout of the AVR "
                            "watchdog (s: " + ", ".join(f"{v / 1000:g}" for v in
                                                         chip.WDT_TIMEOUTS_MS.values()) + ")")
        safety["watchdog"] = wd
    safety["imu_max_missed"] = whole(imu["max_missed"], path, "imu.max_missed", 0, 100)
    cal = d["calibration"]
    calibration = {k: positive(cal[k], path, f"calibration.{k}")
                   for k in ("time", "timeout", "gyro_motion", "accel_motion")}
    if calibration["timeout"] <= calibration["time"]:
        raise SpecError(path, "calibration.timeout", f"{calibration['timeout']} s leaves no time "
                        f"to average calibration.time = {calibration['time']} s: it must be longer")

    _fixed(imu["sda"], chip.TWI_SDA, "TWI SDA (PC4)", path, "imu.sda")
    _fixed(imu["scl"], chip.TWI_SCL, "TWI SCL (PC5)", path, "imu.scl")
    address = whole(imu["address"], path, "imu.address", 0x68, 0x69)
    position = imu["position"]
    if not isinstance(position, list) or len(position) != 3:
        raise SpecError(path, "imu.position", "expected [forward, left, up] in m")
    position = tuple(number(v, path, "imu.position") for v in position)
    i2c_hz = whole(imu["i2c_hz"], path, "imu.i2c_hz", 10_000, 400_000)
    if chip.twi_bit_rate(i2c_hz) is None:
        raise SpecError(path, "imu.i2c_hz", f"{i2c_hz} Hz is not F_CPU / (16 + 2 TWBR) for a "
                        "whole TWBR in 10..255 (400000 and 100000 are)")
    axes = imu_axes(imu, path, AXES)
    imu_spec = Imu(address,
                   one_of(imu["accel_range_g"], ACCEL_RANGES_G, path, "imu.accel_range_g"),
                   one_of(imu["gyro_range_dps"], GYRO_RANGES_DPS, path, "imu.gyro_range_dps"),
                   position, axes["forward"], axes["left"], axes["up"], i2c_hz)

    kind = one_of(est["kind"], ESTIMATORS, path, "estimator.kind")
    kalman = {k: positive(est[k], path, f"estimator.{k}") for k in ("q_angle", "q_bias", "r_angle")}

    encoders = {}
    for side in SIDES:
        e, key = d["encoders"][side], f"encoders.{side}"
        ab = []
        for ch in ("a", "b"):
            p = pin(e[ch], family, path, f"{key}.{ch}")
            if p not in chip.INT_PINS and chip.PINS[p].pcint is None:
                raise SpecError(path, f"{key}.{ch}", f"{p} has neither INT0/INT1 nor a "
                                "pin-change interrupt")
            ab.append(p)
        encoders[side] = Encoder(*ab, whole(e["counts_per_rev"], path, f"{key}.counts_per_rev", 1),
                                 positive(e["gear_ratio"], path, f"{key}.gear_ratio"),
                                 sign(e["sign"], path, f"{key}.sign"),
                                 one_of(e["pull"], PULLS, path, f"{key}.pull"))

    bridge = one_of(mot["bridge"], BRIDGES, path, "motors.bridge")
    pwm_hz = positive(mot["pwm_hz"], path, "motors.pwm_hz")
    if chip.timer2_pwm(pwm_hz) is None:
        raise SpecError(path, "motors.pwm_hz", f"{pwm_hz:g} Hz is not a Timer2 PWM frequency at "
                        f"{chip.F_CPU_HZ} Hz within 0.5 % (Hz: " + ", ".join(
                            f"{f:g}" for f in sorted(chip.TIMER2_PWM)) + ")")
    stby = None
    if bridge == "tb6612fng":
        if "stby" not in mot:
            raise SpecError(path, "motors.stby", "a TB6612FNG needs its STBY pin (high: the "
                            "bridge on; low: both outputs off)")
        stby = pin(mot["stby"], family, path, "motors.stby")
    elif "stby" in mot:
        raise SpecError(path, "motors.stby", "an L298N has no STBY pin (it is the TB6612FNG's)")
    motors = {}
    for side in SIDES:
        m, key = mot[side], f"motors.{side}"
        motors[side] = Motor(pin(m["in1"], family, path, f"{key}.in1"),
                             pin(m["in2"], family, path, f"{key}.in2"),
                             pwm_pin(m["pwm"], family, path, f"{key}.pwm"),
                             sign(m["sign"], path, f"{key}.sign"))
    command = one_of(mot["command"], COMMANDS, path, "motors.command") \
        if "command" in mot else None
    torque_model = {k: positive(mot[k], path, f"motors.{k}")
                    for k in ("torque_constant", "back_emf_constant", "resistance")}

    baud = whole(tel["baud"], path, "telemetry.baud", 1200, 1_000_000)
    _, _, err = chip.uart_divisor(baud)
    if abs(err) > 0.025:
        raise SpecError(path, "telemetry.baud", f"{baud} baud is {100 * err:+.1f} % off at "
                        f"{chip.F_CPU_HZ} Hz (UBRR0 rounds it; beyond 2.5 % a receiver "
                        "misreads bytes): choose 9600, 19200, 38400, 57600, 115200, 250000, ...")
    board = Description(
        path=str(path), digest=digest, name=name, family=family, control_period=period,
        max_overruns=overruns, imu=imu_spec, estimator=kind,
        crossover_hz=positive(est["crossover_hz"], path, "estimator.crossover_hz"),
        wheel_rate_cutoff_hz=positive(est["wheel_rate_cutoff_hz"], path,
                                       "estimator.wheel_rate_cutoff_hz"),
        kalman=kalman, fall_limit=fall, safety=safety, encoders=encoders, bridge=bridge,
        stby=stby, pwm_hz=pwm_hz,
        supply_voltage=positive(mot["supply_voltage"], path, "motors.supply_voltage"),
        command=command, torque_model=torque_model, motors=motors, baud=baud,
        telemetry_every=whole(tel["every"], path, "telemetry.every", 1, 100_000),
        drive=flag(tel["drive"], path, "telemetry.drive"),
        trajectory={k: number(v, path, f"trajectory.{k}") for k, v in d["trajectory"].items()
                    if k != "start_on"},
        calibration=calibration,
        start_on=one_of(d["trajectory"]["start_on"], START_ON, path, "trajectory.start_on"),
        deadband=non_negative(mot["deadband"], path, "motors.deadband"),
        supply_resistance=non_negative(mot["supply_resistance"], path, "motors.supply_resistance"))
    for k in ("v_max", "a_max", "j_max"):
        if board.trajectory[k] <= 0:
            raise SpecError(path, f"trajectory.{k}", "must be positive")
    _check_pins(board, path)
    if chip.LED_PIN in {p for _, p in pin_roles(board)}:
        from dataclasses import replace
        role = next(r for r, p in pin_roles(board) if p == chip.LED_PIN)
        board = replace(board, warnings=(
            f"{path}: {chip.LED_PIN} ({role}) drives the board's 'L' LED and its resistor: fine "
            "for a bridge input, but an encoder's open-collector output may not reach a valid "
            "high through it",))
    return board


def pin_roles(board):
    """(key, pin) of every pin the board uses, the fixed TWI and UART pins included."""
    yield "imu.sda", board.imu.sda
    yield "imu.scl", board.imu.scl
    yield "telemetry (RXD)", chip.UART_RX
    yield "telemetry (TXD)", chip.UART_TX
    for side, e in board.encoders.items():
        yield f"encoders.{side}.a", e.a
        yield f"encoders.{side}.b", e.b
    for side, m in board.motors.items():
        yield f"motors.{side}.in1", m.in1
        yield f"motors.{side}.in2", m.in2
        yield f"motors.{side}.pwm", m.pwm
    if board.stby is not None:
        yield "motors.stby", board.stby


def _check_pins(board, path):
    seen = {}
    for role, p in pin_roles(board):
        if p in seen:
            raise SpecError(path, role, f"pin {p} is already used by {seen[p]}")
        seen[p] = role


def load(path, family="arduino-uno") -> Description:
    """Read and validate the board file ``path`` for ``family``; SpecError (file: key: problem)."""
    data, digest = read_toml(path)
    return _description_from(data, path, digest, family)


def default(family="arduino-uno") -> Description:
    """The defaults: an Uno robot with an L298N (the same as examples/board_arduino_uno.toml)."""
    import hashlib
    return _description_from({}, "(default board)", hashlib.sha256(b"").hexdigest(), family)


def check_against(board: Description, controller, spec):
    """Cross-checks with the controller and robot: the same control period, one Timer1 makes,
    a watchdog that spans it, a command kind that matches the robot's input unit. Returns the
    command kind ("voltage" or "torque")."""
    if board.control_period is not None and abs(board.control_period - controller.period) > 1e-12:
        raise SpecError(board.path, "control.period", f"{board.control_period} s differs from "
                        f"the controller's period {controller.period} s ({controller.path}); "
                        "the gains were designed for that one")
    if chip.timer1_ctc(controller.period) is None:
        raise SpecError(board.path, "control.timer", f"the control period {controller.period} s "
                        f"({controller.path}) is not one Timer1 makes exactly at {chip.F_CPU_HZ} Hz")
    if board.calibration["time"] < 10 * controller.period:
        raise SpecError(board.path, "calibration.time", f"{board.calibration['time']} s is fewer "
                        f"than 10 periods of {controller.period} s: too few samples to average")
    # The watchdog's 128 kHz oscillator drifts with supply and temperature: the timeout is
    # taken as 20 % shorter than its nominal, which must still span 2 periods.
    watchdog = board.safety["watchdog"]
    if watchdog is not None and 0.8 * watchdog < 2 * controller.period:
        raise SpecError(board.path, "control.watchdog", f"{watchdog} s is too short for the "
                        f"{controller.period} s period: with the watchdog oscillator fast by "
                        "20 % it must still span 2 periods")
    unit = (spec.inputs[0].unit or "").replace(" ", "").replace("*", "")
    robot_kind = "voltage" if unit == "V" else "torque"
    if board.command is not None and board.command != robot_kind:
        raise SpecError(board.path, "motors.command", f"{board.command} does not match the "
                        f"robot's input unit '{spec.inputs[0].unit}' ({spec.path})")
    return board.command or robot_kind
