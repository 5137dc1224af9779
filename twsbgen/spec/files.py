"""Reading a description file and the checked lookups every loader makes of its values.

:func:`read_toml` reads a bounded, regular TOML file (its data and the SHA-256 of its bytes),
:func:`parse_toml` a TOML text (both refuse nesting deeper than MAX_NESTING);
:func:`table`, :func:`number` and :func:`free_text` give a section, a finite number and a line of
free text, or a SpecError naming the file and the key. The robot, controller, scenario, campaign
and board loaders all read with them.
"""

from __future__ import annotations

import hashlib
import math
import os
import stat
import tomllib
from pathlib import Path

from ..errors import SpecError
from ..text import visible

__all__ = ["MAX_FILE_BYTES", "MAX_NESTING", "read_toml", "parse_toml", "table", "number",
           "free_text"]

MAX_FILE_BYTES = 1 << 20         # a description file
MAX_NESTING = 32                 # tables and arrays inside each other (a description needs 4)


def free_text(value, path, key, limit):
    """A unit or description: a single printable line of at most ``limit`` characters."""
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise SpecError(path, key, f"expected text, got {type(value).__name__}")
    text = str(value)
    if not text.isprintable():
        raise SpecError(path, key, f"'{visible(text[:60])}' is not a single printable line "
                        "(no newlines or control characters)")
    if len(text) > limit:
        raise SpecError(path, key, f"is {len(text)} characters long (at most {limit})")
    return text



def read_toml(path):
    """(data, sha256 of the bytes) of a TOML file; SpecError naming the file on any problem."""
    path = Path(path)
    try:
        # Regular files only (a FIFO would block, /dev/zero never ends), and a bounded size.
        with open(path, "rb", opener=lambda p, flags: os.open(p, flags | os.O_NONBLOCK)) as f:
            info = os.fstat(f.fileno())
            if not stat.S_ISREG(info.st_mode):
                raise SpecError(path, None, "not a regular file")
            text = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise SpecError(path, None, f"cannot read: {exc.strerror or exc}") from None
    if len(text) > MAX_FILE_BYTES:
        raise SpecError(path, None, f"file is larger than {MAX_FILE_BYTES} bytes")
    try:
        decoded = text.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SpecError(path, None, f"malformed TOML: {exc}") from None
    return parse_toml(decoded, path), hashlib.sha256(text).hexdigest()


def parse_toml(text, path):
    """The data of TOML ``text`` (from the file ``path``); SpecError naming the file when it is
    malformed or nested deeper than MAX_NESTING (tomllib recurses once per level: 5,000 nested
    inline tables were a RecursionError)."""
    too_deep = SpecError(path, None, f"malformed TOML: tables or arrays nested more than "
                                     f"{MAX_NESTING} deep")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(path, None, f"malformed TOML: {exc}") from None
    except RecursionError:
        raise too_deep from None
    level = [data]
    for _ in range(MAX_NESTING):    # breadth first, no recursion of our own
        level = [v for x in level for v in (x.values() if isinstance(x, dict) else x)
                 if isinstance(v, (dict, list))]
        if not level:
            return data
    raise too_deep


def table(data, key, path, required=True):
    """data[key] as a table ({} when absent and not required); SpecError otherwise."""
    value = data.get(key)
    if value is None:
        if required:
            raise SpecError(path, key, "missing section")
        return {}
    if not isinstance(value, dict):
        raise SpecError(path, key, "expected a table")
    return value


def number(value, path, key):
    """value as a finite float; SpecError(path, key) for anything else (bools included)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(path, key, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        raise SpecError(path, key, f"value {value} is not finite")
    return float(value)
