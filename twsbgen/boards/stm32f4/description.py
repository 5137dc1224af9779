"""The stm32f4 family's description: a board file (TOML) loaded and checked against the STM32F407.

A board file says how the firmware reaches the robot: the crystal and the SYSCLK to make from it
(the PLL settings, bus dividers and flash wait states are solved by .chip, RM0090 sec. 6.3 and
3.5), the timer whose interrupt runs the control step, the IMU (MPU-6050 on an I2C bus: address,
ranges, mounting point and axis orientation on the body), the quadrature encoders (timers in
encoder mode), the motors (PWM timer, channels, direction pins, H-bridge, supply, the
command-to-duty map) and the UART telemetry. Every key has a default: an STM32F4 Discovery
two-wheeled robot (examples/board_discovery.toml spells them out). ``[mcu] family`` may name the
family a file is for; another family's file (an stm32g4 copy, say) is refused here rather than
read as an F407's. A problem is a SpecError naming file and key; the CLI prints it as one line
and exits 2. docs/board.md documents every key.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from ...errors import SpecError
from ...spec import number, read_toml
from ..files import flag, imu_axes, merged, non_negative, one_of, positive, sign, whole
from ..parts import ACCEL_RANGES_G, AXES, GYRO_RANGES_DPS, Mpu6050, QuadratureEncoder
from .chip import (ALTERNATE, BREAK_IRQ, CONTROL_TIMERS, DISCOVERY_LEDS, ENCODER_TIMERS,
                   I2C_BUSES, PIN, PULLS, PWM_TIMERS, TIMERS, UARTS, Clock, solve_clock)

__all__ = ["FAMILY", "Description", "Imu", "Encoder", "Motor", "load", "default", "check_against",
           "IMU_READS", "i2c_read_us"]

FAMILY = "stm32f4"      # the [mcu] family this loader reads
H_BRIDGES = ("in1_in2", "dir_pwm")
ESTIMATORS = ("observer", "complementary", "kalman")
# How the firmware reads the MPU-6050: "polled" in the control step (the sample is this
# period's, the step waits out the bus), "interrupt" in the background (started at the step's
# start, collected by the next: the step never waits, every sample is a period old), "auto":
# "interrupt" where the polled read would hold the step for more than READ_SHARE of the period.
IMU_READS = ("auto", "polled", "interrupt")
READ_SHARE = 0.1
COMMANDS = ("voltage", "torque")


@dataclass(frozen=True)
class Imu(Mpu6050):
    """MPU-6050 on ``i2c``: ranges, mounting point (m, body frame: forward, left, up from the
    middle of the wheel axle) and which signed IMU axis points forward, left and up."""
    i2c: str
    scl: str
    sda: str
    address: int
    accel_range_g: int
    gyro_range_dps: int
    position: tuple
    forward: str
    left: str
    up: str
    i2c_hz: int
    read: str = "auto"     # IMU_READS: in the control step, or in the background (interrupts)


@dataclass(frozen=True)
class Encoder(QuadratureEncoder):
    """A quadrature encoder on ``timer`` (encoder mode, x4): counts per motor revolution
    before quadrature, gear ratio (motor turns per wheel turn), sign (+1: counts up forward);
    pull: the A and B pins' internal resistor ("up", "down", "none": chip.PULLS)."""
    timer: str
    a: str
    b: str
    counts_per_rev: int
    gear_ratio: float
    sign: int
    pull: str = "up"


@dataclass(frozen=True)
class Motor:
    """One motor: PWM channel of the motors' timer and its pin, direction pins, sign."""
    channel: int
    pwm: str
    direction: tuple
    sign: int


@dataclass(frozen=True)
class Description:
    """A validated stm32f4 board file (see the module docstring); SI units. ``family``: the
    registered family (twsbgen.boards) that renders it."""
    path: str
    digest: str
    name: str
    clock: Clock
    control_timer: str
    control_period: float | None
    max_overruns: int
    imu: Imu
    estimator: str
    crossover_hz: float
    wheel_rate_cutoff_hz: float
    kalman: dict
    fall_limit: float | None
    safety: dict          # tilt_hold, rearm_band, rearm_hold, watchdog (s or rad), imu_max_missed,
                          # arm_band, arm_hold (rad, s)
    encoders: dict
    pwm_timer: str
    pwm_hz: int
    h_bridge: str
    supply_voltage: float
    command: str | None
    torque_model: dict
    motors: dict
    uart: str
    uart_tx: str
    uart_rx: str
    baud: int
    telemetry_every: int
    drive: bool = True         # the UART's drive commands V and W (docs/board.md, "Driving it")
    trajectory: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)   # time, timeout (s), gyro_motion (rad/s),
                                                      # accel_motion (m/s^2)
    start_on: str = "command"   # the move's clock starts on the UART's GO, or "time": when armed
    deadband: float = 0.0            # V, SIL's and PIL's motor model (twsbgen.sil.MotorModel)
    supply_resistance: float = 0.0   # ohm, likewise
    break_input: str | None = None   # the motor timer's BKIN pin: active, the hardware cuts the
    break_active: str = "low"        # outputs (an e-stop, a driver's fault line); its level
    family: str = FAMILY
    warnings: tuple = ()  # one line each: what is legal but likely a mistake (pin_warnings)

    def period(self, controller) -> float:
        """The control period (s): the board's, which must equal the controller's."""
        return controller.period if self.control_period is None else self.control_period

    def imu_read(self, period: float) -> str:
        """"polled" or "interrupt" at the control ``period`` (s): imu.read, with "auto" resolved
        (IMU_READS)."""
        if self.imu.read != "auto":
            return self.imu.read
        return "interrupt" if i2c_read_us(self.imu.i2c_hz) > READ_SHARE * period * 1e6 else "polled"

    def imu_latency(self, period: float) -> int:
        """Periods from a sample's instant to the step that uses it: 1 for the background read
        (the IMU and, so that the estimator sees one instant, the encoders), else 0. SIL and
        PIL hand the firmware each sample that much later (twsbgen.sil)."""
        return int(self.imu_read(period) == "interrupt")


def i2c_read_us(i2c_hz: int) -> int:
    """us the 14-byte MPU-6050 read takes on the bus at ``i2c_hz``: START, address, register,
    repeated START, address, 14 data, STOP (17 bytes and the conditions) counted as 20 bytes
    of 9 clocks."""
    return math.ceil(20 * 9e6 / i2c_hz)


DEFAULTS = {
    "name": "discovery",
    "mcu": {"hse_hz": 8_000_000, "sysclk_hz": 100_000_000},
    "control": {"timer": "TIM5", "max_overruns": 0, "tilt_hold": 0.05, "rearm_band": 0.1,
                "rearm_hold": 1.0, "arm_band": 0.1, "arm_hold": 0.5},
    "calibration": {"time": 0.5, "timeout": 10.0, "gyro_motion": 0.05, "accel_motion": 1.0},
    "imu": {"i2c": "I2C1", "scl": "PB6", "sda": "PB9", "address": 0x68, "accel_range_g": 4,
            "gyro_range_dps": 500, "position": [0.0, 0.0, 0.1], "forward": "+x", "left": "+y",
            "up": "+z", "i2c_hz": 400_000, "max_missed": 1, "read": "auto"},
    "estimator": {"kind": "observer", "crossover_hz": 0.5, "wheel_rate_cutoff_hz": 50.0,
                  "q_angle": 0.001, "q_bias": 0.003, "r_angle": 0.03},
    "encoders": {
        "left": {"timer": "TIM3", "a": "PB4", "b": "PB5", "counts_per_rev": 11,
                 "gear_ratio": 30.0, "sign": 1, "pull": "up"},
        "right": {"timer": "TIM8", "a": "PC6", "b": "PC7", "counts_per_rev": 11,
                  "gear_ratio": 30.0, "sign": -1, "pull": "up"},
    },
    "motors": {
        "timer": "TIM1", "pwm_hz": 20_000, "h_bridge": "in1_in2", "supply_voltage": 12.0,
        "torque_constant": 0.35, "back_emf_constant": 0.35, "resistance": 4.0,
        "deadband": 0.0, "supply_resistance": 0.0,
        "left": {"channel": 1, "pwm": "PE9", "direction": ["PE7", "PE8"], "sign": 1},
        "right": {"channel": 2, "pwm": "PE11", "direction": ["PE10", "PE12"], "sign": -1},
    },
    "telemetry": {"uart": "USART2", "tx": "PA2", "rx": "PA3", "baud": 115_200, "every": 10,
                  "drive": True},
    "trajectory": {"distance": 0.5, "v_max": 0.5, "a_max": 0.1, "j_max": 0.4, "start": 1.0,
                   "start_on": "command"},
}
START_ON = ("command", "time")
SECTIONS = {k: set(v) for k, v in DEFAULTS.items() if isinstance(v, dict)}
SECTIONS["mcu"] |= {"control_period", "family"}
SECTIONS["control"] |= {"period", "fall_limit", "watchdog"}
SECTIONS["motors"] |= {"command", "break_input", "break_active"}
BREAK_LEVELS = ("low", "high")


def _pin(value, path, key):
    if not isinstance(value, str) or not PIN.match(value):
        raise SpecError(path, key, f"{value!r} is not a pin name such as PB6 (PA0..PI15)")
    return value


def _af_pin(value, signal, path, key):
    _pin(value, path, key)
    if value not in ALTERNATE.get(signal, {}):
        choices = ", ".join(ALTERNATE.get(signal, {})) or "none"
        raise SpecError(path, key, f"{value} cannot carry {signal} (pins: {choices})")
    return value


def _description_from(data, path, digest) -> Description:
    # The family first: another family's file would fail on its first foreign key, less clearly.
    mcu = data.get("mcu")
    family = mcu.get("family", FAMILY) if isinstance(mcu, dict) else FAMILY
    if family != FAMILY:
        raise SpecError(path, "mcu.family", f"{family!r}: a board file for another family; the "
                        f"{FAMILY} loader reads only {FAMILY} files (choose the --board that "
                        "matches the file)")
    d = merged(data, path, DEFAULTS, SECTIONS)
    name = d["name"]
    if not isinstance(name, str) or not re.match(r"[A-Za-z][A-Za-z0-9_-]{0,63}\Z", name):
        raise SpecError(path, "name", f"{name!r} is not a name (letters, digits, _ and -)")
    mcu, control, imu, est, mot, tel = (d[k] for k in ("mcu", "control", "imu", "estimator",
                                                        "motors", "telemetry"))
    hse = whole(mcu["hse_hz"], path, "mcu.hse_hz", 1)
    sysclk = whole(mcu["sysclk_hz"], path, "mcu.sysclk_hz", 1)
    clock = solve_clock(hse, sysclk, path)

    timer = one_of(control["timer"], CONTROL_TIMERS, path, "control.timer")
    period = None
    if "period" in control:
        period = positive(control["period"], path, "control.period")
        ticks = clock.timer_clock_hz(timer) * period
        if abs(ticks - round(ticks)) > 1e-6 * ticks:
            raise SpecError(path, "control.period", f"{period} s is not a whole number of "
                            f"{timer} clock cycles at {clock.timer_clock_hz(timer)} Hz")
    fall = None
    if "fall_limit" in control:
        fall = positive(control["fall_limit"], path, "control.fall_limit")
    overruns = whole(control["max_overruns"], path, "control.max_overruns", 0, 1000)
    safety = {k: positive(control[k], path, f"control.{k}")
              for k in ("tilt_hold", "rearm_band", "rearm_hold", "arm_band", "arm_hold")}
    for k in ("rearm_band", "arm_band"):
        if safety[k] >= 0.5:
            raise SpecError(path, f"control.{k}", f"{safety[k]} rad is not upright (below 0.5 rad)")
    cal = d["calibration"]
    calibration = {k: positive(cal[k], path, f"calibration.{k}")
                   for k in ("time", "timeout", "gyro_motion", "accel_motion")}
    if calibration["timeout"] <= calibration["time"]:
        raise SpecError(path, "calibration.timeout", f"{calibration['timeout']} s leaves no time "
                        f"to average calibration.time = {calibration['time']} s: it must be longer")
    # IWDG at LSI / 32: 1 ms a count (nominal 32 kHz), 12-bit reload (RM0090 21.3, table 107)
    safety["watchdog"] = None
    if "watchdog" in control:
        safety["watchdog"] = positive(control["watchdog"], path, "control.watchdog")
        if not 0.002 <= safety["watchdog"] <= 4.0:
            raise SpecError(path, "control.watchdog", f"{safety['watchdog']} s is outside the "
                            "IWDG's 0.002-4 s at LSI / 32")
    safety["imu_max_missed"] = whole(imu["max_missed"], path, "imu.max_missed", 0, 100)

    bus = one_of(imu["i2c"], I2C_BUSES, path, "imu.i2c")
    scl = _af_pin(imu["scl"], f"{bus}_SCL", path, "imu.scl")
    sda = _af_pin(imu["sda"], f"{bus}_SDA", path, "imu.sda")
    address = whole(imu["address"], path, "imu.address", 0x68, 0x69)
    position = imu["position"]
    if not isinstance(position, list) or len(position) != 3:
        raise SpecError(path, "imu.position", "expected [forward, left, up] in m")
    position = tuple(number(v, path, "imu.position") for v in position)
    i2c_hz = whole(imu["i2c_hz"], path, "imu.i2c_hz", 10_000, 400_000)
    if clock.pclk1_hz < (4_000_000 if i2c_hz > 100_000 else 2_000_000):
        raise SpecError(path, "imu.i2c_hz", f"PCLK1 {clock.pclk1_hz} Hz is too slow for "
                        f"{i2c_hz} Hz I2C (RM0090 27.6.2: >= 4 MHz for fast mode)")
    axes = imu_axes(imu, path, AXES)
    imu_spec = Imu(bus, scl, sda, address,
                   one_of(imu["accel_range_g"], ACCEL_RANGES_G, path, "imu.accel_range_g"),
                   one_of(imu["gyro_range_dps"], GYRO_RANGES_DPS, path, "imu.gyro_range_dps"),
                   position, axes["forward"], axes["left"], axes["up"], i2c_hz,
                   one_of(imu["read"], IMU_READS, path, "imu.read"))

    kind = one_of(est["kind"], ESTIMATORS, path, "estimator.kind")
    crossover = positive(est["crossover_hz"], path, "estimator.crossover_hz")
    cutoff = positive(est["wheel_rate_cutoff_hz"], path, "estimator.wheel_rate_cutoff_hz")
    kalman = {k: positive(est[k], path, f"estimator.{k}") for k in ("q_angle", "q_bias", "r_angle")}

    used_timers = {timer: "control.timer"}
    encoders = {}
    for side in ("left", "right"):
        e, key = d["encoders"][side], f"encoders.{side}"
        t = e["timer"]
        if t not in TIMERS:
            raise SpecError(path, f"{key}.timer", f"{t!r} is not an STM32F407 timer")
        if not TIMERS[t][2]:
            raise SpecError(path, f"{key}.timer", f"{t} has no encoder mode (timers with one: "
                            f"{', '.join(ENCODER_TIMERS)})")
        if t in used_timers:
            raise SpecError(path, f"{key}.timer", f"{t} is already used by {used_timers[t]}")
        used_timers[t] = f"{key}.timer"
        encoders[side] = Encoder(t, _af_pin(e["a"], f"{t}_CH1", path, f"{key}.a"),
                                 _af_pin(e["b"], f"{t}_CH2", path, f"{key}.b"),
                                 whole(e["counts_per_rev"], path, f"{key}.counts_per_rev", 1),
                                 positive(e["gear_ratio"], path, f"{key}.gear_ratio"),
                                 sign(e["sign"], path, f"{key}.sign"),
                                 one_of(e["pull"], tuple(PULLS), path, f"{key}.pull"))

    pwm_timer = one_of(mot["timer"], PWM_TIMERS, path, "motors.timer")
    if pwm_timer in used_timers:
        raise SpecError(path, "motors.timer", f"{pwm_timer} is already used by {used_timers[pwm_timer]}")
    pwm_hz = whole(mot["pwm_hz"], path, "motors.pwm_hz", 1000, 100_000)
    tclk = clock.timer_clock_hz(pwm_timer)
    if tclk % pwm_hz or tclk // pwm_hz < 100:
        raise SpecError(path, "motors.pwm_hz", f"{pwm_hz} Hz does not divide the {pwm_timer} "
                        f"clock {tclk} Hz into a whole number of at least 100 steps")
    if tclk // pwm_hz > (1 << TIMERS[pwm_timer][1]):
        raise SpecError(path, "motors.pwm_hz", f"{pwm_hz} Hz is too slow for {pwm_timer}'s counter")
    bridge = one_of(mot["h_bridge"], H_BRIDGES, path, "motors.h_bridge")
    motors, channels = {}, set()
    for side in ("left", "right"):
        m, key = mot[side], f"motors.{side}"
        ch = whole(m["channel"], path, f"{key}.channel", 1, 4)
        if ch in channels:
            raise SpecError(path, f"{key}.channel", f"channel {ch} of {pwm_timer} is used twice")
        channels.add(ch)
        direction = m["direction"]
        want = 2 if bridge == "in1_in2" else 1
        if not isinstance(direction, list) or len(direction) != want:
            raise SpecError(path, f"{key}.direction", f"a {bridge} H-bridge needs {want} "
                            "direction pin(s) per motor")
        motors[side] = Motor(ch, _af_pin(m["pwm"], f"{pwm_timer}_CH{ch}", path, f"{key}.pwm"),
                             tuple(_pin(p, path, f"{key}.direction") for p in direction),
                             sign(m["sign"], path, f"{key}.sign"))
    command = None
    if "command" in mot:
        command = one_of(mot["command"], COMMANDS, path, "motors.command")
    torque_model = {k: positive(mot[k], path, f"motors.{k}")
                    for k in ("torque_constant", "back_emf_constant", "resistance")}
    break_input = None
    if "break_input" in mot:
        if pwm_timer not in BREAK_IRQ:
            raise SpecError(path, "motors.break_input", f"{pwm_timer} has no break input (only "
                            f"the advanced timers {' and '.join(BREAK_IRQ)} have one)")
        break_input = _af_pin(mot["break_input"], f"{pwm_timer}_BKIN", path, "motors.break_input")
    elif "break_active" in mot:
        raise SpecError(path, "motors.break_active", "needs motors.break_input (the pin)")
    break_active = one_of(mot.get("break_active", "low"), BREAK_LEVELS, path,
                          "motors.break_active")

    uart = one_of(tel["uart"], UARTS, path, "telemetry.uart")
    board = Description(
        path=str(path), digest=digest, name=name, clock=clock, control_timer=timer,
        control_period=period, max_overruns=overruns, imu=imu_spec, estimator=kind,
        crossover_hz=crossover, wheel_rate_cutoff_hz=cutoff, kalman=kalman, fall_limit=fall,
        safety=safety,
        encoders=encoders, pwm_timer=pwm_timer, pwm_hz=pwm_hz, h_bridge=bridge,
        supply_voltage=positive(mot["supply_voltage"], path, "motors.supply_voltage"),
        command=command, torque_model=torque_model, motors=motors, uart=uart,
        uart_tx=_af_pin(tel["tx"], f"{uart}_TX", path, "telemetry.tx"),
        uart_rx=_af_pin(tel["rx"], f"{uart}_RX", path, "telemetry.rx"),
        baud=whole(tel["baud"], path, "telemetry.baud", 1200, 2_000_000),
        telemetry_every=whole(tel["every"], path, "telemetry.every", 1, 100_000),
        drive=flag(tel["drive"], path, "telemetry.drive"),
        trajectory={k: number(v, path, f"trajectory.{k}") for k, v in d["trajectory"].items()
                    if k != "start_on"},
        calibration=calibration,
        start_on=one_of(d["trajectory"]["start_on"], START_ON, path, "trajectory.start_on"),
        break_input=break_input, break_active=break_active,
        deadband=non_negative(mot["deadband"], path, "motors.deadband"),
        supply_resistance=non_negative(mot["supply_resistance"], path, "motors.supply_resistance"))
    for k in ("v_max", "a_max", "j_max"):
        if board.trajectory[k] <= 0:
            raise SpecError(path, f"trajectory.{k}", "must be positive")
    _check_pins(board, path)
    warning = pin_warning(board)
    if warning:
        from dataclasses import replace
        board = replace(board, warnings=(warning,))
    return board


def pin_warning(board) -> str | None:
    """One line when chosen pins drive the STM32F4DISCOVERY's user LEDs (PD12-PD15): legal on
    a bare STM32F407 board, but on a Discovery the LED and its resistor load the pin and light
    with the signal (an encoder's open-collector output may then not reach a valid high)."""
    hits = [f"{pin} ({role}, {DISCOVERY_LEDS[pin]})" for role, pin in _pin_roles(board)
            if pin in DISCOVERY_LEDS]
    if not hits:
        return None
    return (f"{board.path}: {', '.join(hits)}: on an STM32F4DISCOVERY these pins drive "
            "the on-board user LEDs (UM1472), which load the signal; fine on another board")


def _check_pins(board, path):
    seen = {}
    for role, pin in _pin_roles(board):
        if pin in seen:
            raise SpecError(path, role, f"pin {pin} is already used by {seen[pin]}")
        seen[pin] = role


def _pin_roles(board):
    yield "imu.scl", board.imu.scl
    yield "imu.sda", board.imu.sda
    for side, e in board.encoders.items():
        yield f"encoders.{side}.a", e.a
        yield f"encoders.{side}.b", e.b
    for side, m in board.motors.items():
        yield f"motors.{side}.pwm", m.pwm
        for p in m.direction:
            yield f"motors.{side}.direction", p
    yield "telemetry.tx", board.uart_tx
    yield "telemetry.rx", board.uart_rx
    if board.break_input is not None:
        yield "motors.break_input", board.break_input


def load(path) -> Description:
    """Read and validate the board file ``path``; SpecError (file: key: problem) on any problem."""
    data, digest = read_toml(path)
    return _description_from(data, path, digest)


def default() -> Description:
    """The defaults: an STM32F4 Discovery robot (the same as examples/board_discovery.toml)."""
    import hashlib
    return _description_from({}, "(default board)", hashlib.sha256(b"").hexdigest())


def check_against(board: Description, controller, spec):
    """Cross-checks with the controller and robot: the same control period, a command kind that
    matches the robot's input unit. Returns the command kind ("voltage" or "torque")."""
    if board.control_period is not None and abs(board.control_period - controller.period) > 1e-12:
        raise SpecError(board.path, "control.period", f"{board.control_period} s differs from "
                        f"the controller's period {controller.period} s ({controller.path}); "
                        "the gains were designed for that one")
    if board.calibration["time"] < 10 * controller.period:
        raise SpecError(board.path, "calibration.time", f"{board.calibration['time']} s is fewer "
                        f"than 10 periods of {controller.period} s: too few samples to average")
    ticks = board.clock.timer_clock_hz(board.control_timer) * controller.period
    if abs(ticks - round(ticks)) > 1e-6 * ticks:
        raise SpecError(board.path, "control.timer", f"the control period {controller.period} s "
                        f"is not a whole number of {board.control_timer} clock cycles")
    watchdog = board.safety["watchdog"]
    if watchdog is not None and watchdog * 32 / 47 < 2 * controller.period:
        raise SpecError(board.path, "control.watchdog", f"{watchdog} s is too short for the "
                        f"{controller.period} s period: with the LSI at its fastest (47 kHz) it "
                        "must still span 2 periods")
    unit = (spec.inputs[0].unit or "").replace(" ", "").replace("*", "")
    robot_kind = "voltage" if unit == "V" else "torque"
    if board.command is not None and board.command != robot_kind:
        raise SpecError(board.path, "motors.command", f"{board.command} does not match the "
                        f"robot's input unit '{spec.inputs[0].unit}' ({spec.path})")
    return board.command or robot_kind
