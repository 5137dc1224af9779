"""The arduino family: Arduino Uno and Nano firmware (ATmega328P, 16 MHz) from a board file.

Two registered boards, ``arduino-uno`` and ``arduino-nano``: the same chip and the same pins
(the Nano adds A6 and A7, analog-only, which no role here can use, so a Uno file loads on a
Nano too). The board file loads into a :class:`.description.Description`, checked against the
ATmega328P's pin map in .chip; .context turns it, the robot and the controller into the
variables of templates/board/arduino/. The folder builds bare with avr-gcc (make, make size,
make flash with avrdude) and is an Arduino library and sketch (make arduino). This module stays
cheap (the registry imports it for --help): the loader and the context are imported on use.
"""

from __future__ import annotations

from pathlib import Path

from .. import register
from ..base import Board, PilRecipe

__all__ = ["Arduino", "ARDUINO_UNO", "ARDUINO_NANO", "OWN", "SHARED", "PIL_SIMAVR"]

# The family's own templates (templates/board/arduino/), and the ones it shares by path: the
# stm32f4 family's chip-neutral ones (the control step, the safety layer's header, the
# estimator and the reference) and the simavr family's fmaf. twsb_safety.c includes the stm32f4
# safety layer's portable part (twsb_safety_logic.c.j2).
OWN = tuple((f"arduino/{name}.j2", name) for name in (
    "Makefile", "twsb_board.h", "twsb_board.c", "twsb_drivers.c", "twsb_safety.c",
    "main_arduino.c", "TwsbRobot.h", "twsb_robot.ino", "library.properties", "twsb_pil_probe.c",
    "twsb_pil_simavr.c"))
SHARED = tuple((f"stm32f4/{name}.j2", name) for name in (
    "twsb_app.c", "twsb_safety.h", "twsb_estimator.h", "twsb_estimator.c",
    "twsb_trajectory.h", "twsb_trajectory.c")) + (("simavr/twsb_fmaf_avr.c.j2", "twsb_fmaf_avr.c"),)

# Processor in the loop: make pil-simavr builds twsb_pil.elf (the firmware and its drivers, with
# twsb_pil_probe.c publishing each step's record) and the host runner twsb_pil_simavr
# (libsimavr), which runs it on simavr's ATmega328P as the MPU-6050 on its TWI, the encoders'
# lines and the UART's far end, reads the PWM from the pins, and bridges pil_in/pil_out.
PIL_SIMAVR = PilRecipe(
    target="pil-simavr", elf="twsb_pil.elf", emulator=("twsb_pil_simavr",),
    argv=("{folder}/twsb_pil_simavr", "{elf}"), tools=("make", "avr-gcc", "cc"),
    install="apt-get install gcc-avr avr-libc simavr libsimavr-dev make gcc",
    pwm_top=255,
    refuses=(("imu-nan", "the MPU-6050's registers are int16 counts: no NaN crosses the TWI; "
                         "`twsbgen pil --board stm32f4` and the host replay test it"),))


class Arduino(Board):
    """One board of the family; ``name`` is its --board value and its board files' family."""

    templates = OWN + SHARED
    user_files = (("stm32f4/twsb_user.c.j2", "twsb_user.c"),)
    # the estimator's float32 reference, which SIL's and PIL's FirmwareReference runs
    python_templates = (("python/twsb_estimator_ref.py.j2", "twsb_estimator_ref.py"),)
    pil = PIL_SIMAVR
    build_hint = ("make          # twsb_firmware.elf, .hex (avr-gcc); make size; "
                  "make flash PORT=/dev/ttyACM0; make arduino: library + sketch; "
                  "make sketch: arduino-builder's build of it")

    def __init__(self, name, summary):
        self.name = name
        self.summary = summary

    def load(self, path):
        from .description import load
        return load(path, self.name)

    def default_description(self):
        from .description import default
        return default(self.name)

    def check(self, description, controller, spec):
        from .description import check_against
        return check_against(description, controller, spec)

    def context(self, spec, controller, description):
        from .context import firmware_context
        return firmware_context(description, spec, controller)

    def pwm_top(self, description):
        """255: twsb_motors_write's OCR2x steps (phase-correct PWM applies OCR / 255; fast PWM
        (OCR + 1) / 256, within a step of it)."""
        return 255

    def inputs(self, description):
        return [(Path(description.path).name, description.digest)]


# No hyphen in a summary: the --help text wraps there and the flattened line would differ.
ARDUINO_UNO = register(Arduino(
    "arduino-uno", "Arduino Uno (ATmega328P, 16 MHz) from a board description: Timer1 step, "
    "L298N or TB6612FNG PWM, encoders, IMU on the TWI, UART, watchdog; an Arduino library and "
    "sketch, or a bare Makefile"))
ARDUINO_NANO = register(Arduino(
    "arduino-nano", "Arduino Nano (ATmega328P, 16 MHz): the Uno's pins and firmware; A6 and A7 "
    "are analog only"))
