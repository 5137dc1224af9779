"""Units in a robot description: a parameter may be given in any unit pint reads (mm, g, g cm^2,
deg, rpm, ...) and is converted to SI on loading; coordinates, inputs and disturbances are symbols
the equations read in SI, so their units must be coherent SI (rad, m, N m, V, ...).

A unit written only with coherent SI units (the paper's and the examples' are) is taken as is,
without importing pint (about a second at start-up); any other goes through pint, and one pint
cannot read is refused, so a misspelt unit never silently means SI.
"""

from __future__ import annotations

import math
import re
from functools import lru_cache

from .errors import SpecError

__all__ = ["parameter_to_si", "require_si", "is_coherent_si", "coherent_dimensions", "dimensions",
           "effort_unit"]

# Coherent SI units (no prefix, no scale: a product of their powers has the factor 1), each in
# the base units' powers (rad and sr are ratios: they count as 1).
_BASE_POWERS = {
    "m": {"m": 1}, "kg": {"kg": 1}, "s": {"s": 1}, "A": {"A": 1}, "K": {"K": 1},
    "mol": {"mol": 1}, "cd": {"cd": 1}, "rad": {}, "sr": {}, "Hz": {"s": -1},
    "N": {"kg": 1, "m": 1, "s": -2}, "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3}, "Pa": {"kg": 1, "m": -1, "s": -2}, "C": {"A": 1, "s": 1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "S": {"kg": -1, "m": -2, "s": 3, "A": 2}, "F": {"kg": -1, "m": -2, "s": 4, "A": 2},
    "H": {"kg": 1, "m": 2, "s": -2, "A": -2}, "T": {"kg": 1, "s": -2, "A": -1},
    "Wb": {"kg": 1, "m": 2, "s": -2, "A": -1},
}
COHERENT_SI = frozenset(_BASE_POWERS)
_TOKEN = re.compile(r"[A-Za-z]+")
_POWER = r"(?:\^-?\d{1,2}|\*\*-?\d{1,2}|\d)?"
_FACTOR = rf"[A-Za-z]+{_POWER}"
_PRODUCT = re.compile(rf"^(?:1|{_FACTOR}(?:\s*[ */]\s*{_FACTOR})*|1\s*/\s*{_FACTOR}(?:\s*[ */]\s*{_FACTOR})*)$")
# What pint is given: unit names, numbers, products, quotients, powers and parentheses only.
_SYNTAX = re.compile(r"^[A-Za-z0-9 *\/^().\-]*$")


def is_coherent_si(unit: str) -> bool:
    """True when ``unit`` ("", "N m s/rad", "kg*m^2", "m/s^2", "kg m2") is a product of powers
    of coherent SI units, i.e. a value in it is already SI."""
    unit = unit.strip()
    if not unit:
        return True
    return bool(_PRODUCT.match(unit)) and all(t in COHERENT_SI for t in _TOKEN.findall(unit))


_SI_FACTOR = re.compile(r"(/)?\s*([A-Za-z]+)(?:\^(-?\d{1,2})|(\d))?")


def coherent_dimensions(unit: str) -> dict | None:
    """The base-unit powers of a coherent SI ``unit``, without pint: "kg m^2", "m^2 kg" and
    "N m s^2/rad" -> {"kg": 1, "m": 2}; "m/s^2", "m s^-2" and "N/kg" -> {"m": 1, "s": -2}.
    A "/" divides by the one factor after it ("m/s/s" is m s^-2). None when ``unit`` is not
    a product of powers of coherent SI units (:func:`is_coherent_si`)."""
    if not is_coherent_si(unit):
        return None
    powers = {}
    for divide, name, power, digit in _SI_FACTOR.findall(unit.strip().replace("**", "^")):
        exponent = int(power or digit or 1) * (-1 if divide else 1)
        for base, count in _BASE_POWERS[name].items():
            powers[base] = powers.get(base, 0) + count * exponent
    return {base: count for base, count in powers.items() if count}


@lru_cache(maxsize=1)
def _registry():
    import pint
    return pint.UnitRegistry()


def _si(value, unit, path, key):
    """(value in SI base units, the SI unit as text, the pint dimensionality) or SpecError."""
    if not _SYNTAX.match(unit):
        raise SpecError(path, key, f"unit '{unit}' is not one twsbgen can read (letters, digits, "
                        "spaces and * / ^ ( ) . - only)")
    ureg = _registry()
    try:
        quantity = ureg.Quantity(value, unit).to_base_units()
        magnitude = float(quantity.magnitude)
        if not math.isfinite(magnitude):
            raise ValueError(f"{value:g} {unit} is not a finite number in SI")
    except Exception as exc:   # pint's parser raises many kinds (TokenError, ZeroDivisionError, ...)
        raise SpecError(path, key, f"unit '{unit}' is not one twsbgen can read ({exc}); write it "
                        "as pint reads it, e.g. m, mm, kg, g, kg m^2, g cm^2, N m, rad, deg") from None
    return magnitude, _coherent_form(unit) or _text(quantity.units), quantity.dimensionality


def _text(units):
    """pint's units as twsbgen prints them: "kg m^2/s^2"."""
    return f"{units:~}".replace(" * ", " ").replace(" ** ", "^").replace("1 / ", "1/")


def effort_unit(unit: str) -> str:
    """The unit of a control effort, the sum over time of squared commands in ``unit`` (a
    product of powers: "N m" -> "N^2 m^2 s", "V" -> "V^2 s", "" -> "s")."""
    def doubled(match):
        power = match.group(2)
        return f"{match.group(1)}^{2 * int(power or 1)}"
    return (re.sub(r"([A-Za-z]+)(?:(?:\^|\*\*)(-?\d{1,2}))?", doubled, unit.strip()) + " s").strip()


def dimensions(unit: str) -> dict:
    """The dimensions of ``unit`` as pint counts them ({"[mass]": 1, "[length]": 2} for kg m^2;
    rad is dimensionless, so N m/A and V s/rad are one dimension)."""
    return dict(_registry().Quantity(1.0, unit).dimensionality)


def parameter_to_si(value: float, unit: str, path, key):
    """``value`` in ``unit`` as (SI value, SI unit, what was written or ""): e.g. 50, "mm" ->
    (0.05, "m", "50 mm"). A coherent SI unit (or none) is returned unchanged."""
    if is_coherent_si(unit):
        return value, unit, ""
    si_value, si_unit, _ = _si(value, unit, path, key)
    if si_value == value:            # "N m/(rad/s)": SI already, keep the file's spelling
        return value, unit, ""
    return si_value, si_unit, f"{value:g} {unit}"


def require_si(unit: str, path, key, what: str) -> str:
    """``unit`` if a value in it is SI (factor 1); SpecError otherwise: ``what`` (a coordinate, an
    input, ...) is a symbol of the equations, which read it in SI."""
    if is_coherent_si(unit):
        return unit
    factor, si_unit, _ = _si(1.0, unit, path, key)
    if abs(factor - 1.0) > 1e-12:
        raise SpecError(path, key, f"{what} in '{unit}': the equations take it in SI (1 {unit} = "
                        f"{factor:g} {si_unit}); declare it in {_without_prefixes(unit) or si_unit} "
                        "and scale the parameters that multiply it")
    return unit


#: coherent SI units with a name of their own, which a written unit of their dimension prints as
NAMED_SI = ("N", "V", "W", "J", "Pa")


def _coherent_form(unit):
    """``unit`` in the coherent SI units an engineer writes, token by token, or None: each
    prefixed SI unit without its prefix ("mN m/A" -> "N m/A", "g cm^2" -> "kg m^2"), any other
    unit as its SI form ("deg" -> "rad", "rpm" -> "(rad/s)"). None when that is not the same
    dimension at factor 1 (a value in the result must be the SI value)."""
    ureg = _registry()

    def coherent(match):
        token = match.group(0)
        if token in COHERENT_SI:
            return token
        try:
            _, name, _ = ureg.parse_unit_name(token)[0]
            symbol = {"gram": "kg", "ohm": "ohm"}.get(name) or ureg.get_symbol(name)
            if symbol in COHERENT_SI:
                return symbol
            dimension = ureg.Quantity(1.0, name).dimensionality
            for named in NAMED_SI:          # "kgf" -> "N", not "(kg m/s^2)"
                if ureg.Quantity(1.0, named).dimensionality == dimension:
                    return named
            text = _text(ureg.Quantity(1.0, name).to_base_units().units).replace(" / ", "/")
            return f"({text})" if re.search(r"[ /]", text) else text
        except (IndexError, ValueError, KeyError, AttributeError):
            return token
    candidate = _TOKEN.sub(coherent, unit).strip()
    if re.fullmatch(r"\([^()]*\)", candidate):      # "rpm" -> "rad/s", not "(rad/s)"
        candidate = candidate[1:-1]
    try:
        unit_q, candidate_q = ureg.Quantity(1.0, unit), ureg.Quantity(1.0, candidate)
        same = (unit_q.dimensionality == candidate_q.dimensionality
                and abs(candidate_q.to_base_units().magnitude - 1.0) < 1e-12)
    except Exception:   # pint's parser raises many kinds
        return None
    return candidate if same else None


def _without_prefixes(unit):
    """``unit`` with its SI prefixes dropped ("mN m" -> "N m") if that is coherent SI, else None."""
    candidate = _coherent_form(unit)
    return candidate if candidate and is_coherent_si(candidate) else None
