"""The stm32f4 family: STM32F407VG firmware from a board description (docs/board.md).

Its board file loads into a :class:`.description.Description` (checked against the F407's
timers, pins and clock tree in .chip); .context turns it, the robot and the controller into the
variables of templates/board/stm32f4/ (register values, pins, estimator, trajectory). Its
twsb_user.c is the user's and is written only when missing. This module stays cheap (the
registry imports it for --help): the loader and the context are imported on use.
"""

from __future__ import annotations

from pathlib import Path

from .. import register
from ..base import Board, PilRecipe

__all__ = ["Stm32f4", "STARTUP", "PIL_QEMU"]

# The reset handler, vector table and linker script; the qemu family ships a copy of both.
STARTUP = (("stm32f4/startup_stm32f407.c.j2", "startup_stm32f407.c"),
           ("stm32f4/stm32f407vg.ld.j2", "stm32f407vg.ld"))
# QEMU's netduinoplus2 is an STM32F405: the STM32F407's Cortex-M4F core, flash and SRAM map.
PIL_QEMU = PilRecipe(
    target="pil-qemu", elf="twsb_pil_qemu.elf",
    emulator=("qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none",
              "-serial", "null", "-serial", "null", "-semihosting-config",
              "enable=on,target=native", "-icount", "shift=0,sleep=off"),
    tools=("make", "arm-none-eabi-gcc", "qemu-system-arm"),
    install="apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm make")


class Stm32f4(Board):
    name = "stm32f4"
    summary = ("STM32F407VG firmware from a board description: clock tree, timer interrupt, "
               "IMU/encoder/motor/UART drivers, estimator, trajectory, safe state")
    templates = tuple((f"stm32f4/{name}.j2", name) for name in (
        "Makefile", "CMakeLists.txt", "twsb_stm32f4.h", "twsb_board.h", "twsb_board.c",
        "twsb_drivers.c", "twsb_io_replay.c", "twsb_app.c", "twsb_safety.h", "twsb_safety.c",
        "twsb_estimator.h",
        "twsb_estimator.c", "twsb_trajectory.h", "twsb_trajectory.c",
        "main_stm32f4.c")) + STARTUP
    user_files = (("stm32f4/twsb_user.c.j2", "twsb_user.c"),)
    python_templates = (("python/twsb_estimator_ref.py.j2", "twsb_estimator_ref.py"),)
    build_hint = "make          # twsb_firmware.elf (arm-none-eabi-gcc); make flash"
    pil = PIL_QEMU

    def load(self, path):
        from .description import load
        return load(path)

    def default_description(self):
        from .description import default
        return default()

    def check(self, description, controller, spec):
        """The cross-checks with the controller and robot (period, command kind): the kind."""
        from .description import check_against
        return check_against(description, controller, spec)

    def context(self, spec, controller, description):
        from .context import firmware_context
        return firmware_context(description, spec, controller)

    def pwm_top(self, description):
        """ARR + 1 at the nominal clock (twsb_drivers.c computes it from the running one)."""
        return description.clock.timer_clock_hz(description.pwm_timer) // description.pwm_hz

    def inputs(self, description):
        return [(Path(description.path).name, description.digest)]


register(Stm32f4())
