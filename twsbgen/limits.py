"""Resource limits: work is estimated before it is allocated, and refused past the limit.

A scenario or campaign that would need more memory than :data:`max_memory` (2 GiB unless the
user raises it with ``twsbgen --max-memory SIZE`` or TWSBGEN_MAX_MEMORY) is refused with the
estimate and the limit in one line, instead of dying with a MemoryError minutes later.
"""

from __future__ import annotations

import os
import re

from .errors import TwsbError

__all__ = ["max_memory", "set_max_memory", "parse_size", "require_memory", "format_size"]

_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def parse_size(text) -> int:
    """'2G', '512M', '1000000' -> bytes; TwsbError otherwise."""
    m = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?)\s*([kKmMgGtT]?)(?:i?B)?\s*", str(text))
    if not m:
        raise TwsbError(f"--max-memory: '{text}' is not a size (e.g. 512M, 4G)")
    return int(float(m.group(1)) * _UNITS[m.group(2).lower()])


max_memory = parse_size(os.environ.get("TWSBGEN_MAX_MEMORY", "2G"))


def set_max_memory(size):
    global max_memory
    max_memory = parse_size(size) if isinstance(size, str) else int(size)


def format_size(nbytes) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes} B"


def require_memory(nbytes, what, where=None):
    """Refuse ``what`` (a phrase: "the scenario (10 s at ...)") if it needs more than the limit;
    ``where`` names who asked for the size ("file.toml: duration", "--population")."""
    if nbytes > max_memory:
        raise TwsbError(f"{where + ': ' if where else ''}{what} needs about {format_size(nbytes)} of memory, more than the limit "
                        f"of {format_size(max_memory)} (raise it with twsbgen --max-memory SIZE)")
