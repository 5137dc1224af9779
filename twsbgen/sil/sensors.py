"""What the board's drivers read from the plant, for SIL and PIL: the IMU (twsbgen.sil's
ImuModel, from the robot's own kinematics) and the encoders (SensorModel), the faults injected
into them (Fault, parse_fault, FaultySensors), and the firmware's codes the loops read back
(safe bits, start-sequence stages, the PIL peripheral model's events, the sample's fields)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import sympy as sp

from ..errors import TwsbError
# the MPU-6050's noise: the observer (estimator.observer_design) is designed with the same figures
from ..estimator import ACCEL_NOISE, GYRO_NOISE
from ..numeric import BufferedFunction, to_casadi

__all__ = ["ImuModel", "SensorModel", "Fault", "FAULT_KINDS", "parse_fault", "FaultySensors"]

GYRO_BIAS = 0.005                                                         # rad/s, calibrated

SAFE_FALL, SAFE_SENSOR, SAFE_OVERRUN, SAFE_CALIBRATION = 1, 2, 4, 8   # twsb_app.safe (TWSB_SAFE_*)
SAFE_WATCHDOG = 32      # the last reset was the watchdog's (stm32f4's 16 is its break input)
# twsb_safety_t.stage, the start sequence (TWSB_STAGE_*): measuring the gyro bias, waiting to be
# held upright, balancing in place (waiting for GO), moving.
STAGE_CALIBRATING, STAGE_CALIBRATED, STAGE_ARMED, STAGE_MOVING = 0, 1, 2, 3
# Events of the PIL peripheral model on a sample (twsb_io_replay.c): the IMU read NACKs, the bus
# hangs (the driver's bounded wait, then an error), the read stalls 1.5 periods (an overrun), the
# re-arm command arrives on the UART, the command GO does, the sample's "command" line does (a
# drive command, "V 0.2" or "W -0.5").
EVENT_NACK, EVENT_HANG, EVENT_OVERRUN, EVENT_REARM, EVENT_GO, EVENT_COMMAND = 1, 2, 3, 4, 5, 6
SAMPLE = ("accel_forward", "accel_up", "gyro_pitch", "phi_left", "phi_right", "event")
SENSOR_IMU = SAMPLE[:3]


class ImuModel:
    """The IMU's readings from the plant: (x, q'', p) -> [f_forward, f_up, gyro_pitch].

    x = [q, q'] (2n), q'' the accelerations, p the robot's parameters. The body pitches by alpha
    about the wheel axle (alpha > 0 leans forward); its forward axis is (cos alpha, -sin alpha) and
    its up axis (sin alpha, cos alpha) in the world's (forward, up). The IMU at (d_forward, d_up) in
    body axes sits at X = x + d_f cos(alpha) + d_u sin(alpha), Z = R + d_u cos(alpha) - d_f sin(alpha),
    with x = R (phi_left + phi_right) / 2. Its acceleration is the second time derivative by the
    chain rule (J q'' + (dJ/dt) q'), the specific force f = a + (0, g), and the readings are f on
    the body axes and alpha' (the rate about the body's left axis). SI units.
    """

    def __init__(self, model, position):
        spec = model.spec
        if "g" not in spec.symbols or spec.symbols["g"] not in spec.p:
            raise TwsbError(f"{spec.path}: the IMU model needs the gravitational acceleration "
                            "as a parameter named g")
        q, qd = spec.q, spec.qd
        qdd = [sp.Symbol(f"{s.name}_ddot", real=True) for s in q]
        il, ir, ia = spec.slots
        radius = spec.wheel_radius_in(spec.p)
        alpha = q[ia]
        d_forward, _, d_up = (float(v) for v in position)
        x = radius * (q[il] + q[ir]) / 2
        point = [x + d_forward * sp.cos(alpha) + d_up * sp.sin(alpha),
                 radius + d_up * sp.cos(alpha) - d_forward * sp.sin(alpha)]

        def second_derivative(e):
            velocity = sum(sp.diff(e, q[j]) * qd[j] for j in range(len(q)))
            return sum(sp.diff(velocity, q[j]) * qd[j] + sp.diff(velocity, qd[j]) * qdd[j]
                       for j in range(len(q)))
        f_world = [second_derivative(point[0]), second_derivative(point[1]) + spec.symbols["g"]]
        forward = f_world[0] * sp.cos(alpha) - f_world[1] * sp.sin(alpha)
        up = f_world[0] * sp.sin(alpha) + f_world[1] * sp.cos(alpha)
        self.expressions = {"accel_forward": forward, "accel_up": up, "gyro_pitch": qd[ia]}
        n = len(q)
        xs, qdds, ps = ca.SX.sym("x", 2 * n), ca.SX.sym("qdd", n), ca.SX.sym("p", len(spec.p))
        env = {s: xs[i] for i, s in enumerate(q + qd)}
        env.update({s: qdds[i] for i, s in enumerate(qdd)})
        env.update({s: ps[i] for i, s in enumerate(spec.p)})
        out = ca.vertcat(*[to_casadi(e, env) for e in self.expressions.values()])
        self.function = ca.Function("imu", [xs, qdds, ps], [out], ["x", "qdd", "p"], ["imu"])
        self._call = BufferedFunction(self.function)     # called once a period

    def __call__(self, x, qdd, p):
        """[f_forward, f_up, gyro_pitch] (m/s^2, m/s^2, rad/s) for one state."""
        return self._call(x, qdd, p)[0].ravel()


@dataclass
class SensorModel:
    """What the board's drivers read from the plant: the IMU (noise and bias per axis, then the
    MPU-6050's int16 LSB and range) and the encoders (whole counts of the wheel angle relative to
    the body). Noise is drawn from ``seed``, one (accel_forward, accel_up, gyro) triple per
    period, so two runs of the same length see the same noise. Units: m/s^2, rad/s."""
    imu: ImuModel
    board: object                  # a family's description (twsbgen.boards): imu, encoders
    slots: tuple
    accel_noise: float = ACCEL_NOISE
    gyro_noise: float = GYRO_NOISE
    gyro_bias: float = GYRO_BIAS
    accel_bias: tuple = (0.0, 0.0)
    seed: int = 0
    rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self):
        self.rng = np.random.default_rng(self.seed)

    @staticmethod
    def _mpu(value, lsb):
        """The int16 register (the range saturates) scaled back as the driver does, in float."""
        q = value / lsb
        if not math.isfinite(q):
            return float(np.float32(np.clip(q, -32768, 32767)) * np.float32(lsb))
        # Python's round is numpy's (half to even) on one value, at a fraction of its cost; a
        # zero keeps the sign numpy's gives it (np.round(-0.3) is -0.0)
        raw = min(max(round(q), -32768), 32767)
        return float(np.float32(raw if raw else math.copysign(0.0, q)) * np.float32(lsb))

    def sample(self, x, qdd, p):
        """The sensor sample (twsb_sensors_t fields) for state x with accelerations qdd."""
        forward, up, gyro = self.imu(x, qdd, p)
        noise = self.rng.standard_normal(3) * [self.accel_noise, self.accel_noise, self.gyro_noise]
        imu = self.board.imu
        out = {"accel_forward": self._mpu(forward + self.accel_bias[0] + noise[0], imu.accel_lsb),
               "accel_up": self._mpu(up + self.accel_bias[1] + noise[1], imu.accel_lsb),
               "gyro_pitch": self._mpu(gyro + self.gyro_bias + noise[2], imu.gyro_lsb)}
        il, ir, ia = self.slots
        for side, slot in (("left", il), ("right", ir)):
            step = self.board.encoders[side].rad_per_count
            relative = x[slot] - x[ia]          # the motor turns with the body
            counts = math.floor(relative / step)
            out[f"phi_{side}"] = float(np.float32(counts) * np.float32(step))
        return out


FAULT_KINDS = {
    "imu-zero": "the IMU reads 0 on every axis (an asleep or unpowered MPU)",
    "imu-stuck": "the IMU repeats the reading it gave at T",
    "imu-nan": "the IMU reads NaN on every axis",
    "i2c-nack": "every IMU read is NACKed (the driver fails at once)",
    "i2c-hang": "the I2C bus hangs on every read (the driver retries until its deadline, then fails)",
    "gyro-bias": "X rad/s added to the gyro (gyro-bias=X)",
    "accel-bias": "X m/s^2 added to the accelerometer's forward axis (accel-bias=X; 50 mg is 0.49)",
    "encoder-stuck": "both encoders repeat the count they gave at T",
    "overrun": "the step at T stalls 1.5 periods (once)",
    "rearm": "the re-arm command ARM arrives on the UART (once)",
    "go": "the command GO arrives on the UART (once)",
    "speed": "the drive command \"V X\" (forward speed, m/s) arrives on the UART (once; speed=X)",
    "turn": "the drive command \"W X\" (turn rate, rad/s, positive left) arrives on the UART (once; turn=X)",
}
# The drive commands' letters, and their number as the firmware reads it (twsb_safety.c).
_DRIVE = {"speed": "V", "turn": "W"}
_DRIVE_NUMBER = r"-?(?=\.?\d)\d*(?:\.\d*)?"
_ONCE = {"overrun": EVENT_OVERRUN, "rearm": EVENT_REARM, "go": EVENT_GO}


@dataclass(frozen=True)
class Fault:
    """One injected fault: ``kind`` (FAULT_KINDS) from ``start`` to ``end`` s (None: to the end;
    overrun and rearm act once, at the first period from start); value: gyro-bias's rad/s,
    accel-bias's m/s^2, or a drive command's number; text: a drive command's line as the UART receives it ("V 0.2")."""
    kind: str
    start: float
    end: float | None = None
    value: float = 0.0
    text: str = ""

    def active(self, t) -> bool:
        return t >= self.start - 1e-9 and (self.end is None or t < self.end - 1e-9)


def parse_fault(text: str) -> Fault:
    """KIND[=X]@T[-T2] (s; X in rad/s for gyro-bias, m/s^2 for accel-bias) as a Fault; TwsbError
    (one line) otherwise."""
    import re
    m = re.fullmatch(r"([a-z0-9-]+)(?:=([^@]*))?@([^@]*)", text.strip())
    usage = "expected KIND[=X]@T[-T2] with T in s, e.g. imu-zero@2 or gyro-bias=0.2@3-5"
    if m is None:
        raise TwsbError(f"--fault {text!r}: {usage}")
    kind, value, when = m.groups()
    if kind not in FAULT_KINDS:
        raise TwsbError(f"--fault {text!r}: unknown kind {kind!r} (known: {', '.join(FAULT_KINDS)})")
    valued = kind in ("gyro-bias", "accel-bias") or kind in _DRIVE
    if (value is not None) != valued:
        unit = {"speed": "m/s", "accel-bias": "m/s^2"}.get(kind, "rad/s")
        raise TwsbError(f"--fault {text!r}: " + (f"{kind} needs a value in {unit}: {kind}=X@T"
                                                 if valued else f"{kind} takes no value"))
    if kind in _DRIVE and not (re.fullmatch(_DRIVE_NUMBER, value)
                               and sum(c.isdigit() for c in value) <= 6):
        raise TwsbError(f"--fault {text!r}: the firmware reads [-]digits[.digits] with at most 6 "
                        f"digits, got {value!r}")
    try:
        x = float(value) if value is not None else 0.0
        times = [float(v) for v in when.split("-", 1)] if when.count("-") <= 1 else None
    except ValueError:
        times = None
    if not times or not all(math.isfinite(v) and v >= 0 for v in times) or not math.isfinite(x) \
            or (len(times) == 2 and times[1] <= times[0]):
        raise TwsbError(f"--fault {text!r}: {usage} (times >= 0, T2 after T, X finite)")
    return Fault(kind, times[0], times[1] if len(times) == 2 else None, x,
                 f"{_DRIVE[kind]} {value}" if kind in _DRIVE else "")


class FaultySensors:
    """A SensorModel with faults injected where the board's peripherals would show them (the
    PIL peripheral model: values for the IMU and encoders, events for the bus and the step):
    sample(x, qdd, p, t) -> the sample with an "event" (0 none, EVENT_*)."""

    def __init__(self, sensors, faults=()):
        self.sensors, self.faults = sensors, tuple(faults)
        self.frozen, self.fired = {}, set()

    def _on_grid(self, value, lsb):
        """``value`` as the IMU's register gives it (SensorModel._mpu, the board's ``lsb``)."""
        return SensorModel._mpu(value, getattr(self.sensors.board.imu, lsb))

    def sample(self, x, qdd, p, t=0.0):
        s = dict(self.sensors.sample(x, qdd, p), event=0)
        for i, f in enumerate(self.faults):
            if not f.active(t):
                continue
            if f.kind in _ONCE or f.kind in _DRIVE:
                # one event a sample: a second one due in the same period goes in the next
                if i not in self.fired and not s["event"]:
                    self.fired.add(i)
                    s["event"] = _ONCE.get(f.kind, EVENT_COMMAND)
                    if f.kind in _DRIVE:
                        s["command"] = f.text
            elif f.kind in ("i2c-nack", "i2c-hang"):
                s["event"] = EVENT_NACK if f.kind == "i2c-nack" else EVENT_HANG
            elif f.kind == "imu-zero":
                s.update(accel_forward=0.0, accel_up=0.0, gyro_pitch=0.0)
            elif f.kind == "imu-nan":
                s.update(accel_forward=math.nan, accel_up=math.nan, gyro_pitch=math.nan)
            elif f.kind == "gyro-bias":     # an offset in the chip: on its LSB grid
                s["gyro_pitch"] = self._on_grid(s["gyro_pitch"] + f.value, "gyro_lsb")
            elif f.kind == "accel-bias":
                s["accel_forward"] = self._on_grid(s["accel_forward"] + f.value, "accel_lsb")
            else:                                   # imu-stuck, encoder-stuck
                names = SENSOR_IMU if f.kind == "imu-stuck" else ("phi_left", "phi_right")
                held = self.frozen.setdefault(i, {k: s[k] for k in names})
                s.update(held)
        return s
