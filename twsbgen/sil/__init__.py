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
By default the plant takes the controller's command directly; with a MotorModel (.motor: the
board file's [motors], ``motor=True`` in run_sil and run_pil) it takes what the H-bridge and DC
motors make of the firmware's duty: PWM steps, a deadband, the supply's limit and sag, and for a
torque command the winding and the back-EMF on the wheel's rate relative to the body, along the
period. Yaw is not modelled (the IMU model is planar, in the pitch plane).

The modules: .sensors (the IMU and encoder models, the faults), .firmware (the references of
twsb_app_step), .motor, .loop (the closed loop, runs, verdicts); this package re-exports them.
"""

from __future__ import annotations

from .firmware import FirmwareReference, SafetyReference, header_defines, load_module
from .loop import (SilRun, board_scenario, closed_loop_through_sensors, firmware_files, hold_limit,
                   run_sil, sample_latency, verdict)
from .motor import MotorModel, motor_model
from .sensors import (EVENT_COMMAND, EVENT_GO, EVENT_HANG, EVENT_NACK, EVENT_OVERRUN, EVENT_REARM, FAULT_KINDS,
                      GYRO_BIAS, SAFE_CALIBRATION, SAFE_FALL, SAFE_OVERRUN, SAFE_SENSOR, SAFE_WATCHDOG, SAMPLE,
                      SENSOR_IMU, STAGE_ARMED, STAGE_CALIBRATED, STAGE_CALIBRATING, STAGE_MOVING,
                      Fault, FaultySensors, ImuModel, SensorModel, parse_fault)

__all__ = ["ImuModel", "SensorModel", "MotorModel", "motor_model", "FirmwareReference",
           "SafetyReference", "SilRun", "Fault", "FAULT_KINDS", "parse_fault", "FaultySensors",
           "board_scenario", "hold_limit", "sample_latency", "closed_loop_through_sensors", "firmware_files",
           "run_sil", "verdict", "load_module", "header_defines",
           "GYRO_BIAS", "SAFE_FALL", "SAFE_SENSOR", "SAFE_OVERRUN", "SAFE_CALIBRATION", "SAFE_WATCHDOG",
           "STAGE_CALIBRATING", "STAGE_CALIBRATED", "STAGE_ARMED", "STAGE_MOVING", "EVENT_NACK",
           "EVENT_HANG", "EVENT_OVERRUN", "EVENT_REARM", "EVENT_GO", "EVENT_COMMAND", "SAMPLE",
           "SENSOR_IMU"]
