"""The H-bridge and the DC motors between a firmware's duty and the plant, for SIL and PIL
(twsbgen.sil.closed_loop_through_sensors, `twsbgen pil --motor`): the board file's [motors]
constants, the family's PWM steps, a deadband and the supply's sag. docs/board.md, "The motor
in the loop"."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import TwsbError

__all__ = ["MotorModel", "motor_model"]


@dataclass(frozen=True)
class MotorModel:
    """The H-bridge and the two DC motors between the firmware's duty and the plant's input.

    command: "torque" (the plant's input is the motor torque, N m, which this model makes:
        kt (V - ke w) / Ra, w the wheel's rate relative to the body, at every RK4 stage of the
        period) or "voltage" (the plant's input is the voltage: the robot file models the motor);
    supply_voltage (V), torque_constant (N m/A), back_emf_constant (V s/rad), resistance (ohm):
        the board file's [motors], the constants twsb_duty inverts (so without a deadband, PWM
        steps or sag the motor gives the commanded torque wherever the duty is not clamped);
    pwm_top: the PWM period's counts (duty in steps of 1/pwm_top, rounded as
        twsb_motors_write rounds them; None: continuous);
    deadband (V): a commanded |voltage| below it drives no current (the bridge's and the
        motor's static threshold);
    supply_resistance (ohm): the battery's and wiring's, in series: the supply sags by it times
        the current drawn, sum of duty x motor current (torque command only: the current needs
        the motor's constants).
    The bridge is averaged: a driven motor sees d Vs (continuous conduction). A motor not driven
    (the outputs off, a zero duty, below the deadband) coasts: no current, so no torque and no
    back-EMF braking; on a voltage command it gets 0 V (the robot file's motor cannot coast)."""
    command: str
    supply_voltage: float
    torque_constant: float
    back_emf_constant: float
    resistance: float
    pwm_top: int | None = None
    deadband: float = 0.0
    supply_resistance: float = 0.0

    def duty(self, cmd: dict) -> np.ndarray:
        """twsb_duty in float32: the duties [-1, 1] for the firmware's command dict (torques and
        the measurement's wheel and pitch rates), as twsb_app.c computes them."""
        f = np.float32
        out = np.zeros(2, dtype=np.float32)
        for i, side in enumerate(("left", "right")):
            command = f(cmd[f"torque_{side}"])
            if self.command == "voltage":
                volts = command
            else:
                volts = (command * (f(self.resistance) / f(self.torque_constant))
                         + f(self.back_emf_constant) * (f(cmd[f"phi_{side}_dot"]) - f(cmd["pitch_rate"])))
            d = volts * f(1.0 / float(f(self.supply_voltage)))    # twsb_app.c's printed 1 / supply
            out[i] = f(1.0) if d > 1 else (f(-1.0) if d < -1 else (d if d == d else f(0.0)))
        return out

    def applied(self, duty) -> np.ndarray:
        """[d_left, d_right, driven_left, driven_right]: the duties the bridge applies, in PWM
        steps (twsb_motors_write's rounding, clamped to the period), and 1 for a motor driven,
        0 for one that coasts (a zero duty, or below the deadband). ``duty`` None: outputs off."""
        if duty is None:
            return np.zeros(4)
        d = np.asarray(duty, dtype=float)
        if self.pwm_top is not None:
            d = pwm_counts(d, self.pwm_top) / self.pwm_top
        driven = (d != 0) & (np.abs(d) * self.supply_voltage >= self.deadband)
        return np.concatenate([np.where(driven, d, 0.0), driven.astype(float)])

    def inputs(self, drive, x, n, slots):
        """The plant's input for ``drive`` (applied()'s four values) at state ``x`` (numpy or
        CasADi): the voltages d Vs, or the motors' torques with the supply's sag."""
        il, ir, ia = slots
        d, on = (drive[0], drive[1]), (drive[2], drive[3])
        if self.command == "voltage":
            out = [self.supply_voltage * d[0], self.supply_voltage * d[1]]
        else:
            ke, ra, rs, kt = (self.back_emf_constant, self.resistance, self.supply_resistance,
                              self.torque_constant)
            emf = [ke * (x[n + il] - x[n + ia]), ke * (x[n + ir] - x[n + ia])]
            # Vs' = Vs - Rs sum d_i I_i, I_i = (d_i Vs' - emf_i) / Ra for a driven motor, solved
            supply = ((self.supply_voltage + rs / ra * (on[0] * d[0] * emf[0] + on[1] * d[1] * emf[1]))
                      / (1 + rs / ra * (d[0] * d[0] + d[1] * d[1])))
            out = [on[i] * kt * (d[i] * supply - emf[i]) / ra for i in (0, 1)]
        return ca.vertcat(*out) if isinstance(x, (ca.SX, ca.MX)) else np.array(out, dtype=float)


def pwm_counts(duty, top):
    """The signed compare counts twsb_motors_write writes for ``duty`` (-1..1 each) with a PWM
    period of ``top`` counts: |duty| top + 0.5 truncated in float32, at most top."""
    d = np.asarray(duty, dtype=float)
    steps = np.floor(np.abs(d).astype(np.float32) * np.float32(top) + np.float32(0.5))
    return np.sign(d) * np.minimum(steps, top)


def motor_model(board, controller, spec) -> MotorModel:
    """The :class:`MotorModel` of a family's description ``board`` for ``controller`` on the
    robot ``spec``: its [motors] constants, the command kind (Board.check: the robot's input
    unit), the family's PWM steps (Board.pwm_top). TwsbError for a supply resistance on a
    voltage command."""
    from .. import boards
    family = boards.get(board.family)
    command = family.check(board, controller, spec)
    tm = board.torque_model
    sag = float(getattr(board, "supply_resistance", 0.0) or 0.0)
    if sag and command == "voltage":
        raise TwsbError(f"{board.path}: motors.supply_resistance needs the motor's current, which "
                        "a voltage command does not model (the robot file's motor does): drop it")
    return MotorModel(command, float(board.supply_voltage), float(tm["torque_constant"]),
                      float(tm["back_emf_constant"]), float(tm["resistance"]),
                      family.pwm_top(board),
                      float(getattr(board, "deadband", 0.0) or 0.0), sag)
