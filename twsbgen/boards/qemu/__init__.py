"""The qemu family: the controller on QEMU's netduinoplus2 (an STM32F405) with a test harness.

It reuses the stm32f4 family's startup code and linker script (the STM32F405 has the
STM32F407's core, flash and SRAM map), so its folder holds a copy of both and its Makefile finds
them there (STM32F4_DIR = .). It reads no board file: the harness needs no clock or pins.
"""

from __future__ import annotations

from .. import register
from ..base import Board
from ..stm32f4 import STARTUP

__all__ = ["Qemu"]


class Qemu(Board):
    name = "qemu"
    summary = ("QEMU netduinoplus2 (STM32F405) test harness: vectors.txt in, results and "
               "instruction counts out over semihosting")
    templates = (("qemu/Makefile.j2", "Makefile"), ("qemu/main_qemu.c.j2", "main_qemu.c")) + STARTUP
    build_hint = "make run VECTORS_DIR=<folder with vectors.txt>"

    def context(self, spec, controller, description):
        return {"stm32f4_dir": "."}


register(Qemu())
