"""The parts every board family wires up the same way: the MPU-6050 IMU and quadrature encoders.

A family's description records its own pins and buses; the chip's facts (ranges, scale factors,
the FS_SEL codes, the axis choice the templates read) and an encoder's counts-to-angle scale
live here once, as mixins of the families' dataclasses and one template context.
"""

from __future__ import annotations

import math

from ..codegen.printers import c_float_literal

__all__ = ["ACCEL_RANGES_G", "GYRO_RANGES_DPS", "AXES", "Mpu6050", "QuadratureEncoder",
           "imu_context"]

ACCEL_RANGES_G = (2, 4, 8, 16)            # MPU-6050 AFS_SEL 0..3
GYRO_RANGES_DPS = (250, 500, 1000, 2000)  # MPU-6050 FS_SEL 0..3
AXES = ("+x", "-x", "+y", "-y", "+z", "-z")


class Mpu6050:
    """A family's Imu record's scale factors from its ``accel_range_g`` and ``gyro_range_dps``."""

    @property
    def accel_lsb(self):
        """m/s^2 per LSB of the int16 accelerometer output (standard gravity)."""
        return self.accel_range_g * 9.80665 / 32768.0

    @property
    def gyro_lsb(self):
        """rad/s per LSB of the int16 gyro output."""
        return self.gyro_range_dps * math.pi / 180.0 / 32768.0


class QuadratureEncoder:
    """A family's Encoder record's scale from ``counts_per_rev`` (per motor turn, before
    quadrature) and ``gear_ratio`` (motor turns per wheel turn), counted x4."""

    @property
    def rad_per_count(self):
        return 2 * math.pi / (4 * self.counts_per_rev * self.gear_ratio)


def imu_context(imu) -> dict:
    """What the families' MPU-6050 templates print: the record, each body axis as the IMU axis
    index and sign it reads, the scale factors as C literals and the range codes."""
    axis = {"x": 0, "y": 1, "z": 2}

    def pick(a):
        return {"index": axis[a[1]], "sign": "" if a[0] == "+" else "-"}
    return {"imu": imu, "imu_forward": pick(imu.forward), "imu_left": pick(imu.left),
            "imu_up": pick(imu.up), "accel_lsb": c_float_literal(imu.accel_lsb),
            "gyro_lsb": c_float_literal(imu.gyro_lsb),
            "accel_fs_sel": ACCEL_RANGES_G.index(imu.accel_range_g),
            "gyro_fs_sel": GYRO_RANGES_DPS.index(imu.gyro_range_dps)}
