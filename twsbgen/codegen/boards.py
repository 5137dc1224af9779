"""Board profiles: which board templates (templates/board/) go with the controller, and how.

Each board's output folder is self-contained: the controller (twsb_controller.h/.c) plus the
board files rendered from its templates. stm32f4 renders the board layer from a board
description (twsbgen.board; context from .firmware); its twsb_user.c is the user's and is
written only when missing. qemu reuses the stm32f4 startup code and linker script
(the STM32F405 of QEMU's netduinoplus2 has the STM32F407's core, flash and SRAM map), so its
folder holds a copy of both and its Makefile finds them there (STM32F4_DIR = .).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import TwsbError

__all__ = ["Board", "BOARDS", "board"]


@dataclass(frozen=True)
class Board:
    """name: the --board value; templates: (template under templates/board/, output file name);
    core_clock_hz: SYSCLK the firmware's tick is computed from (None: no firmware main);
    variables: extra template variables; summary: one line for --help and the command's output."""
    name: str
    summary: str
    templates: tuple
    core_clock_hz: int | None = None
    variables: dict = field(default_factory=dict)
    build_hint: str = "make"
    firmware: bool = False       # renders the board layer from a board description
    user_files: tuple = ()       # (template, name): written only where no such file exists
    python_templates: tuple = ()  # (template, name): Python references of board-layer C


_STARTUP = (("stm32f4/startup_stm32f407.c.j2", "startup_stm32f407.c"),
            ("stm32f4/stm32f407vg.ld.j2", "stm32f407vg.ld"))

BOARDS = {
    "stm32f4": Board(
        name="stm32f4",
        summary="STM32F407VG firmware from a board description: clock tree, timer interrupt, "
                "IMU/encoder/motor/UART drivers, estimator, trajectory, safe state",
        templates=tuple((f"stm32f4/{name}.j2", name) for name in (
            "Makefile", "CMakeLists.txt", "twsb_stm32f4.h", "twsb_board.h", "twsb_board.c",
            "twsb_drivers.c", "twsb_io_replay.c", "twsb_app.c", "twsb_estimator.h",
            "twsb_estimator.c", "twsb_trajectory.h", "twsb_trajectory.c",
            "main_stm32f4.c")) + _STARTUP,
        firmware=True,
        user_files=(("stm32f4/twsb_user.c.j2", "twsb_user.c"),),
        python_templates=(("python/twsb_estimator_ref.py.j2", "twsb_estimator_ref.py"),),
        build_hint="make          # twsb_firmware.elf (arm-none-eabi-gcc); make flash"),
    "qemu": Board(
        name="qemu",
        summary="QEMU netduinoplus2 (STM32F405) test harness: vectors.txt in, results and "
                "instruction counts out over semihosting",
        templates=(("qemu/Makefile.j2", "Makefile"),
                   ("qemu/main_qemu.c.j2", "main_qemu.c")) + _STARTUP,
        core_clock_hz=168_000_000,
        variables={"stm32f4_dir": "."},
        build_hint="make run VECTORS_DIR=<folder with vectors.txt>"),
    "host": Board(
        name="host",
        summary="host shared library libtwsb_controller.so (tests, SIL through ctypes)",
        templates=(("host/Makefile.j2", "Makefile"),),
        build_hint="make          # libtwsb_controller.so"),
}


def board(name: str) -> Board:
    """The profile of board ``name``; a TwsbError naming the choices if there is none."""
    try:
        return BOARDS[name]
    except KeyError:
        raise TwsbError(f"unknown board '{name}' (choose {', '.join(BOARDS)})") from None
