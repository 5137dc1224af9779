"""Software in the loop through the estimator: the firmware's step against the CasADi plant.

Each control period the plant's state goes through a sensor model to what the board's drivers
deliver: the IMU's specific force f = a_imu - g_vec at its mounting point (board ``imu.position``:
forward and up from the middle of the wheel axle) from the robot's own kinematics, expressed in
body axes, and the gyro rate (the pitch rate), each with a bias, seeded Gaussian noise and the
MPU-6050's LSB; the encoders' angles (the wheel relative to the body, counted in whole counts of
the board's counts per revolution x4 and gear ratio). That sample feeds the firmware's step
(:class:`FirmwareReference`: the generated numpy float32 references of the estimator and the
controller, the board's reference trajectory and the app's safe state, as twsb_app.c runs them),
whose command drives the plant, integrated by RK4 substeps with the command held over the
period; a body that falls lies still on the ground from the first sample whose |pitch| reaches
the robot's ground pitch (twsbgen.simulate.ground, as simulate's runs do). twsbgen.pil runs the
same loop with the emulated firmware in place of the reference.
The plant takes the controller's command directly: the duty map, H-bridge and motor are not
modelled, nor is yaw (the IMU model is planar, in the pitch plane).
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import sympy as sp

from .errors import TwsbError
# the MPU-6050's noise: the observer (estimator.observer_design) is designed with the same figures
from .estimator import ACCEL_NOISE, GYRO_NOISE
from .numeric import to_casadi
from .progress import bar
from .simulate import (SETTLE_PITCH, SETTLE_POSITION, ClosedLoop, Scenario, limit_cycle_floor,
                       metrics, transient_end)
from .simulate.ground import lying, touches
from .trajectory import jerk_limited_knots

__all__ = ["ImuModel", "SensorModel", "FirmwareReference", "SafetyReference", "SilRun", "Fault",
           "FAULT_KINDS", "parse_fault", "FaultySensors", "board_scenario", "hold_limit",
           "closed_loop_through_sensors", "firmware_files", "run_sil", "verdict", "load_module"]

GYRO_BIAS = 0.005                                                         # rad/s, calibrated

SAFE_FALL, SAFE_SENSOR, SAFE_OVERRUN, SAFE_CALIBRATION = 1, 2, 4, 8   # twsb_app.safe (TWSB_SAFE_*)
# twsb_safety_t.stage, the start sequence (TWSB_STAGE_*): measuring the gyro bias, waiting to be
# held upright, balancing in place (waiting for GO), moving.
STAGE_CALIBRATING, STAGE_CALIBRATED, STAGE_ARMED, STAGE_MOVING = 0, 1, 2, 3
# Events of the PIL peripheral model on a sample (twsb_io_replay.c): the IMU read NACKs, the bus
# hangs (the driver's bounded wait, then an error), the read stalls 1.5 periods (an overrun), the
# re-arm command arrives on the UART, the command GO does.
EVENT_NACK, EVENT_HANG, EVENT_OVERRUN, EVENT_REARM, EVENT_GO = 1, 2, 3, 4, 5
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

    def __call__(self, x, qdd, p):
        """[f_forward, f_up, gyro_pitch] (m/s^2, m/s^2, rad/s) for one state."""
        return np.asarray(self.function(x, qdd, p)).ravel()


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
        raw = np.clip(np.round(value / lsb), -32768, 32767)
        return float(np.float32(raw) * np.float32(lsb))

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
    "encoder-stuck": "both encoders repeat the count they gave at T",
    "overrun": "the step at T stalls 1.5 periods (once)",
    "rearm": "the re-arm command ARM arrives on the UART (once)",
    "go": "the command GO arrives on the UART (once)",
}
_ONCE = {"overrun": EVENT_OVERRUN, "rearm": EVENT_REARM, "go": EVENT_GO}


@dataclass(frozen=True)
class Fault:
    """One injected fault: ``kind`` (FAULT_KINDS) from ``start`` to ``end`` s (None: to the end;
    overrun and rearm act once, at the first period from start); value: gyro-bias's rad/s."""
    kind: str
    start: float
    end: float | None = None
    value: float = 0.0

    def active(self, t) -> bool:
        return t >= self.start - 1e-9 and (self.end is None or t < self.end - 1e-9)


def parse_fault(text: str) -> Fault:
    """KIND[=X]@T[-T2] (s; X in rad/s for gyro-bias) as a Fault; TwsbError (one line) otherwise."""
    import re
    m = re.fullmatch(r"([a-z0-9-]+)(?:=([^@]*))?@([^@]*)", text.strip())
    usage = "expected KIND[=X]@T[-T2] with T in s, e.g. imu-zero@2 or gyro-bias=0.2@3-5"
    if m is None:
        raise TwsbError(f"--fault {text!r}: {usage}")
    kind, value, when = m.groups()
    if kind not in FAULT_KINDS:
        raise TwsbError(f"--fault {text!r}: unknown kind {kind!r} (known: {', '.join(FAULT_KINDS)})")
    if (value is not None) != (kind == "gyro-bias"):
        raise TwsbError(f"--fault {text!r}: " + ("gyro-bias needs a value in rad/s: gyro-bias=X@T"
                                                 if kind == "gyro-bias" else f"{kind} takes no value"))
    try:
        x = float(value) if value is not None else 0.0
        times = [float(v) for v in when.split("-", 1)] if when.count("-") <= 1 else None
    except ValueError:
        times = None
    if not times or not all(math.isfinite(v) and v >= 0 for v in times) or not math.isfinite(x) \
            or (len(times) == 2 and times[1] <= times[0]):
        raise TwsbError(f"--fault {text!r}: {usage} (times >= 0, T2 after T, X finite)")
    return Fault(kind, times[0], times[1] if len(times) == 2 else None, x)


class FaultySensors:
    """A SensorModel with faults injected where the board's peripherals would show them (the
    PIL peripheral model: values for the IMU and encoders, events for the bus and the step):
    sample(x, qdd, p, t) -> the sample with an "event" (0 none, EVENT_*)."""

    def __init__(self, sensors, faults=()):
        self.sensors, self.faults = sensors, tuple(faults)
        self.frozen, self.fired = {}, set()

    def sample(self, x, qdd, p, t=0.0):
        s = dict(self.sensors.sample(x, qdd, p), event=0)
        for i, f in enumerate(self.faults):
            if not f.active(t):
                continue
            if f.kind in _ONCE:
                if i not in self.fired:
                    self.fired.add(i)
                    s["event"] = _ONCE[f.kind]
            elif f.kind in ("i2c-nack", "i2c-hang"):
                s["event"] = EVENT_NACK if f.kind == "i2c-nack" else EVENT_HANG
            elif f.kind == "imu-zero":
                s.update(accel_forward=0.0, accel_up=0.0, gyro_pitch=0.0)
            elif f.kind == "imu-nan":
                s.update(accel_forward=math.nan, accel_up=math.nan, gyro_pitch=math.nan)
            elif f.kind == "gyro-bias":
                s["gyro_pitch"] = float(np.float32(s["gyro_pitch"] + f.value))
            else:                                   # imu-stuck, encoder-stuck
                names = SENSOR_IMU if f.kind == "imu-stuck" else ("phi_left", "phi_right")
                held = self.frozen.setdefault(i, {k: s[k] for k in names})
                s.update(held)
        return s


def load_module(source: str, name: str, split_madd: bool = False) -> types.ModuleType:
    """A generated Python reference (its text) as a module; ``split_madd``: with the AVR's madd."""
    module = types.ModuleType(name)
    exec(compile(source, f"{name}.py", "exec"), module.__dict__)
    if split_madd:
        module.SPLIT_MADD = True
    return module


def header_defines(text: str) -> dict:
    """{name: number} of a generated header's ``#define TWSB_X value`` lines (1u, 0.1F, ...)."""
    out = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0] == "#define" and parts[1].startswith("TWSB_"):
            value = parts[2].rstrip("uUfF")
            try:
                out[parts[1]] = np.float32(value) if parts[2][-1] in "fF" else int(value, 0)
            except ValueError:
                pass
    return out


class SafetyReference:
    """twsb_safety.c in Python (float32), its numbers read from the generated twsb_safety.h: the
    IMU checks with the last good sample held, the start sequence (the gyro bias averaged while
    still, arming once held at the trim, the move's start on GO), the accelerometer's bound on the
    pitch and the fall check, the re-arm band (about the trim, TWSB_PITCH_TRIM_RAD)."""

    def __init__(self, header: str, fall_limit, period):
        d = header_defines(header)     # twsb_safety.h's, and twsb_controller.h's trim
        self.max_missed, self.tilt_hold = d["TWSB_IMU_MAX_MISSED"], d["TWSB_TILT_HOLD"]
        self.band, self.hold = d["TWSB_REARM_BAND"], d["TWSB_REARM_HOLD"]
        self.accel_end, self.gyro_end = d["TWSB_ACCEL_SATURATED"], d["TWSB_GYRO_SATURATED"]
        self.gravity = d["TWSB_GRAVITY"]
        self.cal_samples, self.cal_timeout = d["TWSB_CAL_SAMPLES"], d["TWSB_CAL_TIMEOUT"]
        self.gyro_motion, self.accel_motion = d["TWSB_CAL_GYRO_MOTION"], d["TWSB_CAL_ACCEL_MOTION"]
        self.arm_band, self.arm_hold = d["TWSB_ARM_BAND"], d["TWSB_ARM_HOLD"]
        self.trim = d["TWSB_PITCH_TRIM_RAD"]      # the bands' centre
        self.start_on_command = bool(d["TWSB_START_ON_COMMAND"])
        self.fall_limit, self.period = fall_limit, np.float32(period)
        self.last_raw = (np.float32(np.nan),) * 3
        self.missed = self.tilt_beyond = self.upright = 0
        self.tilt = self.lean = self.tilt_bound = np.float32(0.0)
        self.rearm_pending = self.go_pending = False
        self.stage = STAGE_CALIBRATING
        self.cal_count = self.cal_periods = self.cal_restarts = self.armed_for = self.move_start = 0
        self.cal_sum = self.gyro_bias = np.float32(0.0)
        self.cal_min, self.cal_max = [np.float32(0.0)] * 3, [np.float32(0.0)] * 3

    def _calibrate(self, imu, bad):
        """twsb_calibrate: one sample of the window; a move or a bad sample starts it again."""
        if bad:
            self.cal_count = 0
            return
        v, moved = list(imu), False
        if self.cal_count > 0:
            self.cal_min = [a if a < b else b for a, b in zip(v, self.cal_min)]
            self.cal_max = [a if a > b else b for a, b in zip(v, self.cal_max)]
            spread = [np.float32(hi - lo) for hi, lo in zip(self.cal_max, self.cal_min)]
            if (spread[0] > self.accel_motion or spread[1] > self.accel_motion
                    or spread[2] > self.gyro_motion):
                moved = True
                self.cal_restarts += 1
        if self.cal_count == 0 or moved:
            self.cal_min, self.cal_max = list(v), list(v)
            self.cal_count, self.cal_sum = 0, np.float32(0.0)
        self.cal_sum = np.float32(self.cal_sum + v[2])
        self.cal_count += 1
        if self.cal_count == self.cal_samples:
            self.gyro_bias = np.float32(self.cal_sum / np.float32(self.cal_samples))
            self.stage = STAGE_CALIBRATED

    def _bad(self, imu, event):
        if event in (EVENT_NACK, EVENT_HANG):
            return True
        if not all(np.isfinite(v) for v in imu):
            return True
        af, au, g = imu
        return (abs(af) >= self.accel_end or abs(au) >= self.accel_end or abs(g) >= self.gyro_end
                or (af == 0 and au == 0 and g == 0) or imu == self.last_raw)

    def sensors(self, raw: dict, used: dict) -> int:
        """twsb_safety_sensors: updates ``used`` in place, returns the bits to latch."""
        event = raw.get("event", 0)
        if event == EVENT_REARM:
            self.rearm_pending = True
        if event == EVENT_GO:
            self.go_pending = True
        imu = tuple(np.float32(raw[k]) for k in SENSOR_IMU)
        safe = 0
        bad = self._bad(imu, event)
        if self.stage == STAGE_CALIBRATING:
            if self.cal_periods >= self.cal_timeout:
                safe |= SAFE_CALIBRATION
            else:
                self.cal_periods += 1
                self._calibrate(imu, bad)
        if bad:
            self.missed += 1
            if self.missed > self.max_missed:
                safe |= SAFE_SENSOR
        else:
            used.update(zip(SENSOR_IMU, imu))
            used["gyro_pitch"] = np.float32(imu[2] - self.gyro_bias)
            self.missed = 0
        if event not in (EVENT_NACK, EVENT_HANG):
            self.last_raw = imu
        used["phi_left"], used["phi_right"] = np.float32(raw["phi_left"]), np.float32(raw["phi_right"])
        af, au = np.float32(used["accel_forward"]), np.float32(used["accel_up"])
        norm = np.sqrt(af * af + au * au)
        self.lean = np.arccos(self.gravity / norm) if norm > self.gravity else np.float32(0.0)
        self.tilt = np.arctan2(-af, au)
        self.tilt_bound = np.abs(np.abs(self.tilt) - self.lean)
        return safe

    def outputs(self, m: dict, status: int) -> int:
        """twsb_safety_outputs: the fall checks and the re-arm band."""
        safe = 0
        self.tilt_beyond = self.tilt_beyond + 1 if self.tilt_bound > self.fall_limit else 0
        pitch = np.float32(m["pitch"])
        if self.stage >= STAGE_ARMED and (status & 2 or abs(pitch) > self.fall_limit
                                          or self.tilt_beyond >= self.tilt_hold):
            safe |= SAFE_FALL
        if status & 4 or not all(np.isfinite(float(m[k])) for k in m):
            safe |= SAFE_SENSOR
        near = abs(self.tilt - self.trim) < self.band and abs(pitch - self.trim) < self.band
        if self.missed == 0 and near:
            self.upright = min(self.upright + 1, self.hold)
        else:
            self.upright = 0
        return safe

    def rearm(self) -> bool:
        pending, self.rearm_pending = self.rearm_pending, False
        return pending and self.upright >= self.hold

    def sequence(self, m: dict, safe: int, tick: int) -> bool:
        """twsb_safety_sequence: arming (True in the period it happens), the move's start."""
        go, self.go_pending = self.go_pending, False
        armed = False
        if self.stage == STAGE_CALIBRATED:
            if (self.missed == 0 and abs(self.tilt - self.trim) < self.arm_band
                    and abs(np.float32(m["pitch"]) - self.trim) < self.arm_band):
                self.armed_for += 1
            else:
                self.armed_for = 0
            if self.armed_for >= self.arm_hold:
                self.stage = STAGE_ARMED if self.start_on_command else STAGE_MOVING
                self.move_start, armed = tick, True
        elif self.stage == STAGE_ARMED and go and safe == 0:
            self.stage, self.move_start = STAGE_MOVING, tick
        return armed

    def rearmed(self):
        """twsb_safety_rearmed: a calibration that timed out starts again."""
        if self.stage == STAGE_CALIBRATING:
            self.cal_periods = self.cal_count = 0

    def move_time(self, tick: int):
        """twsb_safety_move_time: s on the move's clock, float32."""
        if self.stage != STAGE_MOVING:
            return np.float32(0.0)
        return np.float32(tick - self.move_start) * self.period


class FirmwareReference:
    """twsb_app_step in Python: estimator and controller from their generated float32 references,
    the reference trajectory of the board file, the safe state latched as twsb_app.c latches it
    (:class:`SafetyReference`: twsb_safety.c), the PIL peripheral model's events included.

    step(sensors) -> dict(torque_left, torque_right, status, safe, pitch, pitch_rate, ...): the
    command the motors get is zero while ``safe`` is set."""

    def __init__(self, files: dict, board, controller):
        self.files = files
        split = bool(getattr(board, "split_madd", False))     # the target's multiply-add
        self.estimator_module, self.controller_module = (load_module(
            files[f"{n}.py"], n, split) for n in ("twsb_estimator_ref", "twsb_controller_ref"))
        self.board, self.period = board, controller.period
        self.fall_limit = np.float32(board.fall_limit if board.fall_limit is not None
                                     else controller.fall_limit)
        self.max_overruns = board.max_overruns
        self.overrun_nests = bool(getattr(board, "overrun_nests", False))  # a nesting interrupt
        self.tick, self.safe, self.overruns, self.overrun_pending = 0, 0, 0, False
        self.used = {k: np.float32(0.0) for k in SAMPLE[:5]}
        self.safety = SafetyReference(files["twsb_safety.h"] + files["twsb_controller.h"],
                                      self.fall_limit, controller.period)
        self.estimator = self.estimator_module.Estimator()
        self.controller = self.controller_module.Controller()

    def reference(self, t):
        """twsb_trajectory_sample(t) in float32: the same knots, and the segment polynomial
        printed by the float32 Python printer from the expressions the C is printed from."""
        if not hasattr(self, "_segment"):
            from .codegen.printers import Float32PythonPrinter
            from .trajectory import segment_polynomials
            tr = self.board.trajectory
            self._knots = [tuple(np.float32(v) for v in k) for k in jerk_limited_knots(
                tr["distance"], tr["v_max"], tr["a_max"], tr["j_max"], tr["start"])]
            self._end = np.float32(tr["distance"])
            segment = segment_polynomials()
            names = {x: x.name for e in segment.values() for x in e.free_symbols}
            printer = Float32PythonPrinter(names)
            self._segment = {k: compile(printer.expression(e), k, "eval")
                             for k, e in segment.items()}
        zero = np.float32(0.0)
        t = np.float32(t)
        if t < self._knots[0][0]:
            return {"position": zero, "velocity": zero, "acceleration": zero}
        i = 0
        while i + 1 < len(self._knots) and t >= self._knots[i + 1][0]:
            i += 1
        if i + 1 == len(self._knots):
            return {"position": self._end, "velocity": zero, "acceleration": zero}
        t0, p0, v0, a0, j = self._knots[i]
        env = {"f32": np.float32, "madd": self.controller_module.madd, "s": np.float32(t - t0), "p0": p0, "v0": v0, "a0": a0, "j": j}
        return {k: eval(code, env) for k, code in self._segment.items()}

    def step(self, sensors):
        late = sensors.get("event", 0) == EVENT_OVERRUN
        # twsb_app_overrun: after the last step returned, or nested in this late one
        if self.overrun_pending or (late and self.overrun_nests):
            self.overrun_pending = False
            self.overruns += 1
            if self.overruns > self.max_overruns:
                self.safe |= SAFE_OVERRUN
        calibrating = self.safety.stage == STAGE_CALIBRATING
        self.safe |= self.safety.sensors(sensors, self.used)
        if self.tick == 0 or (calibrating and self.safety.stage != STAGE_CALIBRATING):
            self.estimator.start(self.used)      # and again from the first corrected sample
        if self.safety.rearm() and self.safe:
            self.safe, self.overruns = 0, 0
            self.safety.rearmed()
            self.controller = self.controller_module.Controller()
            self.estimator.start(self.used)
        m = self.estimator.step(self.used)
        if self.safety.sequence(m, self.safe, self.tick):
            self.controller = self.controller_module.Controller()    # armed: a fresh start
        ref = self.reference(self.safety.move_time(self.tick))
        cmd = self.controller.step(m, ref)
        self.safe |= self.safety.outputs(m, int(cmd["status"]))
        if late and not self.overrun_nests:
            self.overrun_pending = True
        self.tick += 1
        stage = self.safety.stage
        if "command" in self.estimator.state:     # the observer's input: twsb_app.c's line
            on = self.safe == 0 and stage >= STAGE_ARMED
            self.estimator.state["command"] = (np.float32(cmd["torque_left"]) + np.float32(cmd["torque_right"])
                                               if on else np.float32(0.0))
        return {"torque_left": float(cmd["torque_left"]), "torque_right": float(cmd["torque_right"]),
                "status": int(cmd["status"]), "safe": self.safe, "stage": stage,
                "motors": self.safe == 0 and stage >= STAGE_ARMED, "pitch": float(m["pitch"]),
                "pitch_rate": float(m["pitch_rate"]), "phi_left_dot": float(m["phi_left_dot"]),
                "phi_right_dot": float(m["phi_right_dot"]), "position": float(ref["position"]),
                "cycles": None}

    def close(self):
        pass


def board_scenario(board, case: str, duration: float, pulse: str = "printed",
                   period: float = 0.0) -> Scenario:
    """The simulation scenario the firmware runs: case 1 or 2 with the board file's move;
    ``pulse``: case 2's reading (twsbgen.simulate.Scenario: "printed" or "gravity_23deg").
    Its clock starts when the robot is armed and let go (:func:`closed_loop_through_sensors`);
    with the board's ``start_on = "command"`` the harness sends GO in the next period, so the
    firmware's move, and the scenario's, start one ``period`` later."""
    tr = board.trajectory
    start = tr["start"] + (period if getattr(board, "start_on", "time") == "command" else 0.0)
    return Scenario(case=case, duration=duration, reference="profile", distance=tr["distance"],
                    start=start, v_max=tr["v_max"], a_max=tr["a_max"], j_max=tr["j_max"],
                    pulse=pulse).validate()


def hold_limit(board) -> float:
    """s: how long the harness holds the robot for the firmware to arm before it lets go anyway:
    the calibration's timeout, the arming hold and half a second."""
    cal = getattr(board, "calibration", None) or {"timeout": 0.0}
    return cal["timeout"] + board.safety.get("arm_hold", 0.0) + 0.5


@dataclass
class SilRun:
    """One run, sampled at each period's start from power-on: true plant values (t, x, pitch), the
    estimate (pitch_est), the reference position, the applied torques, the firmware's status,
    safe bits and start-sequence stage and, from the emulated firmware, its instructions per step
    (cycles, else None); sensors: the samples sent (N x 6: SAMPLE, the fault event last);
    release: the time (s from power-on) the robot was armed and let go, where the scenario's clock
    starts (None: not armed within hold_limit, let go with the motors off); metrics as
    twsbgen.simulate.metrics gives them, on the scenario's part and clock."""
    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    pitch: np.ndarray
    pitch_est: np.ndarray
    torque_left: np.ndarray
    torque_right: np.ndarray
    status: np.ndarray
    safe: np.ndarray
    sensors: np.ndarray
    cycles: np.ndarray | None
    metrics: dict
    stage: np.ndarray | None = None
    release: float | None = 0.0



def closed_loop_through_sensors(loop: ClosedLoop, sensors, firmware,
                                scenario: Scenario, go: bool = False,
                                hold: float = 15.0, desc: str | None = None) -> SilRun:
    """``firmware`` (an object with step(sensors) -> command dict, like FirmwareReference)
    closed around the plant of ``loop`` through ``sensors`` (a SensorModel, or FaultySensors)
    over ``scenario``, after the firmware's start sequence.

    From power-on the robot is held upright and still at the scenario's initial state (a hand
    holds it: no motion, the samples read the state at rest) while the firmware calibrates and
    arms; in the period its stage reaches ARMED (or after ``hold`` s, armed or not) it is let go
    and the scenario's clock starts. ``go``: the board starts its move on the UART's GO, which
    the harness sends in the period after the release (board_scenario moves the scenario's
    start by that period). Fault times are from power-on.

    Each sample at t_k is taken before the new command: the accelerations it reads come from the
    command still held (the previous one) and the disturbance at t_k. The plant then integrates
    the period with the new command held (zero unless the firmware drives the motors: armed, no
    safe bit), in loop.substeps RK4 steps with the disturbance at each substep's middle, as
    ClosedLoop does. From the first sample whose |pitch| reaches the ground (loop.ground) the
    body lies still there (twsbgen.simulate.ground.lying: pitch +-ground, rates 0, the wheels
    held) and the samples read it at rest, whatever the command. ``desc``: a progress bar of
    that name over the scenario's time (the emulated seconds; twsbgen.progress), none without.
    """
    t, ref, xi, _ = loop.inputs(scenario)
    nm = loop.numeric
    n, k = nm.n, nm.k
    p = nm.p0
    il, ir, ia = loop.slots
    radius = loop.model.spec.wheel_radius_in(p)
    xs, us, xis = ca.SX.sym("x", 2 * n), ca.SX.sym("u", nm.m), ca.SX.sym("xi", k * loop.substeps)
    xk = xs
    for s in range(loop.substeps):
        xk = nm.rk4(xk, us, xis[s * k:(s + 1) * k], p, loop.dt)
    period = ca.Function("plant_period", [xs, us, xis], [ca.cse(xk)])
    state = np.asarray(loop.initial_carry(scenario)[:2 * n], dtype=float)
    u = np.zeros(nm.m)
    dt = loop.controller.period
    N, most = len(t), int(round(hold / dt))
    rows = {name: [] for name in ("x", "x_ref", "pitch", "pitch_est", "torque_left", "torque_right",
                                  "status", "safe", "stage", "cycles", "sample")}
    pulse = loop.pulse(scenario, t) if scenario.case == "2" else np.zeros(N)
    release, armed, i, step, down = None, None, 0, 0, False
    progress = bar(desc or "", N * dt, wanted=False if desc is None else None,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} emulated s "
                              "[{elapsed}<{remaining}]")
    try:
        while i < N:
            held = release is None
            if not held and not down and touches(state[ia], loop.ground):
                state, down = lying(state, ia, loop.ground), True
            xi_now = np.zeros(k)
            if not held and k and scenario.case == "2":
                xi_now[loop.disturbance_slot] = pulse[i]
            qdd = np.zeros(n) if held or down else nm.forward_dynamics(state, u, xi_now)[n:]
            now = step * dt
            sample = (sensors.sample(state, qdd, p, now) if isinstance(sensors, FaultySensors)
                      else dict(sensors.sample(state, qdd, p), event=0))
            if go and armed is not None and step == armed + 1 and not sample["event"]:
                sample["event"] = EVENT_GO
            cmd = firmware.step(sample)
            stage = cmd.get("stage", STAGE_MOVING)
            if held and (stage >= STAGE_ARMED or step + 1 >= most):
                release = now
                armed = step if stage >= STAGE_ARMED else None
                held = False
            motors = not cmd["safe"] and stage >= STAGE_ARMED
            u = np.array([cmd["torque_left"], cmd["torque_right"]]) if motors else np.zeros(2)
            for name, value in (("x", radius * (state[il] + state[ir]) / 2),
                                ("x_ref", 0.0 if held else ref[0][i]), ("pitch", state[ia]),
                                ("pitch_est", cmd["pitch"]), ("torque_left", u[0]),
                                ("torque_right", u[1]), ("status", cmd["status"]),
                                ("safe", cmd["safe"]), ("stage", stage),
                                ("cycles", cmd.get("cycles")),
                                ("sample", [sample[s] for s in SAMPLE])):
                rows[name].append(value)
            if not held:
                if not down:
                    state = np.asarray(period(state, u, xi[:, i])).ravel()
                i += 1
                progress.update(min(dt, progress.total - progress.n))   # no float overshoot
            step += 1
    finally:
        progress.close()
        firmware.close()
    out = {name: np.array(rows[name], dtype=float) for name in
           ("x", "x_ref", "pitch", "pitch_est", "torque_left", "torque_right")}
    status, safe, stages = (np.array(rows[name], dtype=np.int64) for name in ("status", "safe", "stage"))
    first = int(round(release / dt))
    c = loop.controller
    # on the scenario's part and clock; the tail from the end of the move and push, as simulate's
    part = slice(first, first + N)
    m = metrics(t, out["x"][part], ref[0], out["pitch"][part], out["torque_left"][part],
                out["torque_right"][part], c.period, c.fall_limit,
                quiet_from=transient_end(t, ref, pulse), floor=limit_cycle_floor(scenario),
                ground=loop.ground, trim=loop.pitch_trim)
    m["safe"] = int(safe.max(initial=0))
    m["released_at"] = release
    cycles = rows["cycles"]
    cyc = None if any(v is None for v in cycles) else np.array(cycles, dtype=np.int64)
    times = np.arange(len(status)) * dt
    return SilRun(t=times, status=status, safe=safe, sensors=np.array(rows["sample"], dtype=float),
                  cycles=cyc, metrics=m, stage=stages, release=release if armed is not None else None,
                  **out)


def verdict(run: SilRun) -> str:
    """One honest line: fell (and when), settled (and when), never left the bands, or stayed up
    without settling, with the peak-to-peak pitch of the last 3 s (oscillating or not)."""
    m = run.metrics
    if run.release is None:
        return (f"NOT ARMED within {m['released_at']:.2f} s of power-on (safe state {m['safe']}: "
                "let go with the motors off)")
    if m["fallen"] or m["safe"]:
        when = m["fall_time"] if m["fall_time"] is not None else \
            float(run.t[np.nonzero(run.safe)[0][0]]) - run.release
        return f"FELL at {when:.2f} s (safe state {m['safe']})"
    if m["settling_time"] is not None:
        return f"balanced, settled at {m['settling_time']:.2f} s"
    last = run.pitch[run.t >= run.t[-1] - 3.0]
    swing = float(last.max() - last.min())
    # The sensors' noise keeps the pitch moving by a few mrad, which the classifier's 1 mrad
    # floor may call a cycle: a run that never left the bands says so, with its swing.
    up = run.t >= run.release
    if (np.all(np.abs(run.pitch[up]) <= SETTLE_PITCH)
            and np.all(np.abs(run.x_ref[up] - run.x[up]) <= SETTLE_POSITION)):
        return (f"balanced, never left the {SETTLE_PITCH:g} rad and {SETTLE_POSITION:g} m bands "
                f"(pitch peak to peak {swing:.3g} rad over the last 3 s)")
    crossings = int(np.sum(np.diff(np.sign(last - last.mean())) != 0))
    kind = "oscillating" if crossings >= 2 and swing > 0.01 else "not oscillating"
    return (f"stayed up but did not settle within 0.02 rad and 0.02 m ({kind}: pitch peak to "
            f"peak {swing:.3g} rad over the last 3 s)")


def firmware_files(model, controller, board, law=None) -> dict:
    """The firmware's files for the description ``board`` (what emit-c writes for its family,
    board.family) plus the controller's Python reference (what emit-py writes), from one
    printed program."""
    from . import boards
    from .codegen.render import board_files, generate
    from .controllers import build_law
    generated = generate(model.spec, controller, law or build_law(model, controller))
    files = dict(generated.controller)
    files.update(board_files(model.spec, controller, boards.get(board.family), board))
    files.update(generated.reference)
    return files


def run_sil(model, controller, board, case="1", duration=10.0, seed=0, sensors=None,
            loop=None, pulse="printed", faults=()) -> SilRun:
    """The SIL run of ``case`` ("1" or "2") with the board file's move and the firmware's Python
    references: the start sequence with the robot held (closed_loop_through_sensors), then
    ``duration`` s of the scenario; sensors: a SensorModel (default: the MPU-6050 figures
    above); faults: Fault records injected into it (FaultySensors), times from power-on."""
    loop = loop or ClosedLoop(model, controller)
    scenario = board_scenario(board, case, duration, pulse, controller.period)
    sensors = sensors or SensorModel(ImuModel(model, board.imu.position), board,
                                     tuple(model.spec.slots), seed=seed)
    files = firmware_files(model, controller, board, loop.law)
    firmware = FirmwareReference(files, board, controller)
    return closed_loop_through_sensors(loop, FaultySensors(sensors, faults), firmware, scenario,
                                       go=board.start_on == "command", hold=hold_limit(board))
