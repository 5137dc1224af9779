"""The host family: the controller as a shared library (libtwsb_controller.so) for tests and SIL.

Only a Makefile beside the controller files; it reads no board file.
"""

from __future__ import annotations

from .. import register
from ..base import Board

__all__ = ["Host"]


class Host(Board):
    name = "host"
    summary = "host shared library libtwsb_controller.so (tests, SIL through ctypes)"
    templates = (("host/Makefile.j2", "Makefile"),)
    build_hint = "make          # libtwsb_controller.so"


register(Host())
