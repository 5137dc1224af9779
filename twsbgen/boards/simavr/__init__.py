"""The simavr family: the controller on an ATmega328P (the Arduino Uno's AVR) in simavr, with a
test harness.

The firmware (main_simavr.c) takes each vector from a mailbox in its SRAM and signals with
markers written to GPIOR0; the runner (twsb_simavr_run.c, a host program on libsimavr) loads the
ELF, fills the mailbox at each marker, prints the torques as float32 bits, the status and the
cycles of each twsb_controller_step. avr-libc has no fmaf, which the controller's
__builtin_fmaf calls: twsb_fmaf_avr.c is one, rounded once as C99 asks (avr-libc's fma is not).
It reads no board file: the harness needs no clock set-up or pins.
"""

from __future__ import annotations

from .. import register
from ..base import Board

__all__ = ["Simavr", "MCU", "F_CPU_HZ"]

MCU = "atmega328p"          # avr-gcc -mmcu and simavr's core name
F_CPU_HZ = 16_000_000       # the Arduino Uno's crystal, Hz


class Simavr(Board):
    name = "simavr"
    summary = ("simavr ATmega328P (16 MHz) test harness: vectors.txt in, torques as float32 "
               "bits, status and cycles per step out")
    templates = tuple((f"simavr/{name}.j2", name) for name in (
        "Makefile", "main_simavr.c", "twsb_fmaf_avr.c", "twsb_simavr_run.c"))
    build_hint = "make run VECTORS_DIR=<folder with vectors.txt>"

    def context(self, spec, controller, description):
        return {"mcu": MCU, "f_cpu_hz": F_CPU_HZ}


register(Simavr())
