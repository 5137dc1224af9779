"""What every family's board-file loader shares: the file's tables merged over the family's
defaults with every unknown key refused, and the checks of one value (a whole number, a positive
number, one of a set, a sign, the IMU's axes as a right-handed frame). Each problem is a
SpecError naming the file and the key; the CLI prints it as one line and exits 2.
"""

from __future__ import annotations

from ..errors import SpecError
from ..spec import number, table

__all__ = ["merged", "whole", "positive", "non_negative", "one_of", "sign", "flag", "imu_axes"]


def _known(keys):
    return ", ".join(sorted(keys))


def merged(data, path, defaults, sections):
    """The file's tables over ``defaults`` (section -> default values, a nested table merged
    key by key); a key not in ``defaults`` (top level), ``sections[key]`` (a section's) or the
    nested default table, anywhere, refused. Top-level values that are not tables (a name) are
    taken as given."""
    for key in data:
        if key not in defaults and key != "description":
            raise SpecError(path, key, f"unknown key (known: {_known(defaults)})")
    out = {}
    for key, default in defaults.items():
        if not isinstance(default, dict):
            out[key] = data.get(key, default)
            continue
        given = table(data, key, path, required=False)
        merged_table = dict(default)
        for k, v in given.items():
            if k not in sections[key]:
                raise SpecError(path, f"{key}.{k}", f"unknown key (known: {_known(sections[key])})")
            if isinstance(default.get(k), dict):
                if not isinstance(v, dict):
                    raise SpecError(path, f"{key}.{k}", "expected a table")
                for kk in v:
                    if kk not in default[k]:
                        raise SpecError(path, f"{key}.{k}.{kk}",
                                        f"unknown key (known: {_known(default[k])})")
                merged_table[k] = {**default[k], **v}
            else:
                merged_table[k] = v
        out[key] = merged_table
    return out


def whole(value, path, key, lo=None, hi=None):
    """``value`` as a whole number (not a bool) in lo..hi (either end None: open)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise SpecError(path, key, f"expected a whole number, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise SpecError(path, key, f"{value} is outside {lo}..{hi}")
    return value


def positive(value, path, key):
    """``value`` as a number > 0."""
    v = number(value, path, key)
    if v <= 0:
        raise SpecError(path, key, f"{v} must be positive")
    return v


def non_negative(value, path, key):
    """``value`` as a number >= 0."""
    v = number(value, path, key)
    if v < 0:
        raise SpecError(path, key, f"{v} must not be negative")
    return v


def one_of(value, choices, path, key):
    if value not in choices:
        raise SpecError(path, key, f"{value!r} is not one of {', '.join(map(str, choices))}")
    return value


def sign(value, path, key):
    """1 or -1 (a bool is neither)."""
    if isinstance(value, bool) or value not in (1, -1):
        raise SpecError(path, key, f"{value!r}: expected 1 or -1")
    return value


def flag(value, path, key):
    """``value`` as true or false (TOML's booleans; 1 and "yes" are not)."""
    if not isinstance(value, bool):
        raise SpecError(path, key, f"{value!r}: expected true or false")
    return value


def imu_axes(imu, path, axes):
    """{forward, left, up}: three signed IMU axes of ``axes`` ("+x", "-y", ...) that make a
    proper rotation, so that the body frame is right-handed (forward x left = up)."""
    chosen = {r: one_of(imu[r], axes, path, f"imu.{r}") for r in ("forward", "left", "up")}
    if len({a[1] for a in chosen.values()}) != 3:
        raise SpecError(path, "imu.up", f"forward, left and up ({', '.join(chosen.values())}) "
                        "must be three different IMU axes")

    def unit(a):
        return tuple((1 if a[0] == "+" else -1) * (a[1] == c) for c in "xyz")
    (f0, f1, f2), (l0, l1, l2) = unit(chosen["forward"]), unit(chosen["left"])
    if (f1 * l2 - f2 * l1, f2 * l0 - f0 * l2, f0 * l1 - f1 * l0) != unit(chosen["up"]):
        raise SpecError(path, "imu.up", f"forward {chosen['forward']}, left {chosen['left']}, "
                        f"up {chosen['up']} is a left-handed frame (a mirrored IMU?): up must "
                        "be forward x left")
    return chosen
