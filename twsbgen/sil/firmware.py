"""twsb_app_step in Python (FirmwareReference): the generated float32 references of the
estimator and the controller, the board's reference trajectory, and twsb_safety.c's checks
and start sequence (SafetyReference), as the firmware runs them."""

from __future__ import annotations

import types

import numpy as np

from ..trajectory import jerk_limited_knots
from .sensors import (EVENT_COMMAND, EVENT_GO, EVENT_HANG, EVENT_NACK, EVENT_OVERRUN, EVENT_REARM,
                      SAFE_CALIBRATION, SAFE_FALL, SAFE_OVERRUN, SAFE_SENSOR, SAMPLE, SENSOR_IMU,
                      STAGE_ARMED, STAGE_CALIBRATED, STAGE_CALIBRATING, STAGE_MOVING)

__all__ = ["FirmwareReference", "SafetyReference", "load_module", "header_defines"]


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

    def __init__(self, header: str, fall_limit, period, madd):
        d = header_defines(header)     # twsb_safety.h's, and twsb_controller.h's trim
        self.madd = madd               # the target's multiply-add (the references' madd)
        self.fall_cos, self.fall_sin = d["TWSB_FALL_LIMIT_COS"], d["TWSB_FALL_LIMIT_SIN"]
        self.band_cos, self.arm_band_cos = d["TWSB_REARM_BAND_COS"], d["TWSB_ARM_BAND_COS"]
        self.trim_cos, self.trim_sin = d["TWSB_PITCH_TRIM_COS"], d["TWSB_PITCH_TRIM_SIN"]
        self.max_missed, self.tilt_hold = d["TWSB_IMU_MAX_MISSED"], d["TWSB_TILT_HOLD"]
        self.band, self.hold = d["TWSB_REARM_BAND"], d["TWSB_REARM_HOLD"]
        self.accel_end, self.gyro_end = d["TWSB_ACCEL_SATURATED"], d["TWSB_GYRO_SATURATED"]
        self.gravity = d["TWSB_GRAVITY"]
        self.cal_samples, self.cal_timeout = d["TWSB_CAL_SAMPLES"], d["TWSB_CAL_TIMEOUT"]
        self.gyro_motion, self.accel_motion = d["TWSB_CAL_GYRO_MOTION"], d["TWSB_CAL_ACCEL_MOTION"]
        self.arm_band, self.arm_hold = d["TWSB_ARM_BAND"], d["TWSB_ARM_HOLD"]
        self.trim = d["TWSB_PITCH_TRIM_RAD"]      # the bands' centre
        self.start_on_command = bool(d["TWSB_START_ON_COMMAND"])
        self.drive_enabled = bool(d["TWSB_DRIVE"])
        self.fall_limit, self.period = fall_limit, np.float32(period)
        self.last_raw = (np.float32(np.nan),) * 3
        self.missed = self.tilt_beyond = self.upright = 0
        self.tilt_over, self.norm, self.tilt_cos = False, np.float32(0.0), np.float32(0.0)
        self.rearm_pending = self.go_pending = False
        self.drive_pending, self.drive_value = 0, [np.float32(0.0), np.float32(0.0)]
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
        if event == EVENT_COMMAND:
            self.command_line(raw["command"])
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
        # the accelerometer's bound on the pitch and its direction, as cosines (twsb_safety.c)
        af, au = np.float32(used["accel_forward"]), np.float32(used["accel_up"])
        side, madd = np.float32(abs(af) * self.fall_sin), self.madd
        norm = np.sqrt(madd(af, af, np.float32(au * au)))
        reach = norm if norm < self.gravity else self.gravity
        over = au < np.float32(norm * self.fall_cos) and madd(au, self.fall_cos, side) < reach
        under = self.fall_cos > 0 and madd(au, self.fall_cos, -side) > self.gravity
        self.tilt_over, self.norm = bool(over or under), norm
        self.tilt_cos = madd(au, self.trim_cos, -np.float32(af * self.trim_sin))
        return safe

    def outputs(self, m: dict, status: int) -> int:
        """twsb_safety_outputs: the fall checks and the re-arm band."""
        safe = 0
        self.tilt_beyond = self.tilt_beyond + 1 if self.tilt_over else 0
        pitch = np.float32(m["pitch"])
        if self.stage >= STAGE_ARMED and (status & 2 or abs(pitch) > self.fall_limit
                                          or self.tilt_beyond >= self.tilt_hold):
            safe |= SAFE_FALL
        if status & 4 or not all(np.isfinite(float(m[k])) for k in m):
            safe |= SAFE_SENSOR
        near = (self.tilt_cos > np.float32(self.norm * self.band_cos)
                and abs(pitch - self.trim) < self.band)
        if self.missed == 0 and near:
            self.upright = min(self.upright + 1, self.hold)
        else:
            self.upright = 0
        return safe

    COMMAND_MAX = 12        # twsb_safety.c's TWSB_COMMAND_MAX

    def command_line(self, text: str):
        """twsb_command_byte over one line (without its CR or LF): ARM, GO, or a drive command,
        its number read as the C reads it (the digits' integer over a power of ten)."""
        if text == "ARM":
            self.rearm_pending = True
        elif text == "GO":
            self.go_pending = True
        elif (self.drive_enabled and 3 <= len(text) <= self.COMMAND_MAX and text[0] in "VW"
              and text[1] == " "):
            value = _command_number(text[2:])
            if value is not None:
                k = 0 if text[0] == "V" else 1
                self.drive_value[k] = value
                self.drive_pending |= 1 << k

    def drive_command(self):
        """twsb_drive_command: (bits, [speed, turn]) of the drive commands since the last call."""
        got, self.drive_pending = self.drive_pending, 0
        return got, list(self.drive_value)

    def rearm(self) -> bool:
        pending, self.rearm_pending = self.rearm_pending, False
        return pending and self.upright >= self.hold

    def sequence(self, m: dict, safe: int, tick: int) -> bool:
        """twsb_safety_sequence: arming (True in the period it happens), the move's start."""
        go, self.go_pending = self.go_pending, False
        armed = False
        if self.stage == STAGE_CALIBRATED:
            if (self.missed == 0 and self.tilt_cos > np.float32(self.norm * self.arm_band_cos)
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


def _command_number(text: str):
    """twsb_command_number: [-]digits[.digits] with 1 to 6 digits as float32, else None."""
    negative = text.startswith("-")
    body = text[1:] if negative else text
    whole, dot, decimals = body.partition(".")
    digits = whole + decimals
    if not digits or len(digits) > 6 or not digits.isdigit() or "." in decimals:
        return None
    value = np.float32(np.float32(int(digits)) / np.float32(10 ** len(decimals)))
    return -value if negative else value


class DriveReference:
    """twsb_app.c's drive state in float32 (twsb_drive_step): [speed, turn rate] ramped toward
    their targets, the speed's step as an acceleration, the position offset, the zero of the
    differential wheel mode the turns move."""

    def __init__(self, header: str, period, madd):
        d = header_defines(header)
        self.most = (d["TWSB_DRIVE_SPEED_MAX"], d["TWSB_TURN_RATE_MAX"])
        self.ramps = (d["TWSB_DRIVE_SPEED_STEP"], d["TWSB_TURN_RATE_STEP"])
        self.delta_step, self.timeout = d["TWSB_DELTA_STEP"], d["TWSB_DRIVE_TIMEOUT"]
        self.rate_hz = d["TWSB_DRIVE_RATE_HZ"]
        self.period, self.madd = np.float32(period), madd
        self.step(False, {"phi_left": 0.0, "phi_right": 0.0}, (0, [0.0, 0.0]))

    @staticmethod
    def _clamp(x, limit):
        return limit if x > limit else (-limit if x < -limit else x)

    def _ramp(self, k, got, value, expired):
        if got & (1 << k):
            self.target[k] = self._clamp(np.float32(value[k]), self.most[k])
        if expired:
            self.target[k] = np.float32(0.0)
        step = self._clamp(np.float32(self.target[k] - self.rate[k]), self.ramps[k])
        self.rate[k] = np.float32(self.rate[k] + step)
        return step

    def step(self, driving: bool, m, command) -> bool:
        """One period; True when the reference and the wheel angles are to be shifted (the C's
        return: False while nothing was ever commanded and the heading's zero is 0)."""
        got, value = command
        zero = np.float32(0.0)
        if not driving:
            self.target, self.rate = [zero, zero], [zero, zero]
            self.acceleration = self.offset = zero
            delta = np.float32(np.float32(0.5) * np.float32(np.float32(m["phi_right"])
                                                            - np.float32(m["phi_left"])))
            self.delta_zero = delta if delta == delta else zero
            self.age, self.busy, self.shifted = self.timeout, False, self.delta_zero != 0
            return False
        if not got and not self.busy:
            self.acceleration = zero            # at rest and nothing new (twsb_app.c's shortcut)
            return self.shifted
        if got:
            self.age = 0
        expired = self.age >= self.timeout
        self.age += 0 if expired else 1
        self.acceleration = np.float32(self._ramp(0, got, value, expired) * self.rate_hz)
        self._ramp(1, got, value, expired)
        self.offset = self.madd(self.rate[0], self.period, self.offset)
        self.delta_zero = self.madd(self.rate[1], self.delta_step, self.delta_zero)
        self.busy, self.shifted = any(self.target) or any(self.rate), True
        return True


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
                                      self.fall_limit, controller.period,
                                      self.controller_module.madd)
        self.estimator = self.estimator_module.Estimator()
        self.controller = self.controller_module.Controller()
        self.drive = (DriveReference(files["twsb_safety.h"], controller.period,
                                     self.controller_module.madd)
                      if self.safety.drive_enabled else None)

    def reference(self, t):
        """twsb_trajectory_sample(t) in float32: the same knots, and the segment polynomial
        printed by the float32 Python printer from the expressions the C is printed from."""
        if not hasattr(self, "_segment"):
            from ..codegen.printers import Float32PythonPrinter
            from ..trajectory import segment_polynomials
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
        controlled, d = m, self.drive
        if d is not None and d.step(self.safe == 0 and self.safety.stage >= STAGE_ARMED, m,
                                    self.safety.drive_command()):    # twsb_app.c's TWSB_DRIVE block
            ref = {"position": np.float32(ref["position"] + d.offset),
                   "velocity": np.float32(ref["velocity"] + d.rate[0]),
                   "acceleration": np.float32(ref["acceleration"] + d.acceleration)}
            controlled = dict(m, phi_left=np.float32(np.float32(m["phi_left"]) + d.delta_zero),
                              phi_right=np.float32(np.float32(m["phi_right"]) - d.delta_zero))
        cmd = self.controller.step(controlled, ref)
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
                **({} if d is None else {"delta_zero": float(d.delta_zero), "speed": float(d.rate[0]),
                                         "turn": float(d.rate[1])}),
                "cycles": None}

    def close(self):
        pass
