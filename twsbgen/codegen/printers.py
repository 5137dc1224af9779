"""Float32 printers: one program, printed as C99 ``float`` code and as numpy float32 Python.

:class:`Float32CPrinter` subclasses SymPy's C99 printer so that nothing in its output is a
``double``: literals carry the ``F`` suffix, constants such as pi are float literals (never
``M_PI``), functions are the ``f`` variants (``sinf``, ``fabsf``, ``sqrtf``), integer powers
are products, half-integer powers use ``sqrtf`` (``x**(-1/2)`` -> ``1.0F/sqrtf(x)``,
``x**(3/2)`` -> ``x*sqrtf(x)``), other numeric exponents in (-1, 2] the generated
``twsb_powf`` (see :mod:`.fastpow`), ``powf`` only where nothing better holds, and Piecewise,
Min, Max and sign are ternaries.

:class:`Float32PythonPrinter` subclasses the C printer and changes only the leaves (literal
syntax, function names, ternary syntax, boolean operators), so that both outputs have the same
expression trees. C and Python share the precedence and left-to-right associativity of
``+ - * /`` and unary minus, and numpy float32 scalars round every operation to float32 as the
FPU does, so the reference computes the same operations in the same order as the C.

Every literal is the float32 nearest the double nearest the exact number (what
``np.float32(float(value))`` gives); the C text is its shortest round-trip decimal form, which
a C compiler converts back to exactly that float.
"""

from __future__ import annotations

import math

import numpy as np
import sympy as sp
from sympy.printing.c import C99CodePrinter
from sympy.printing.precedence import PRECEDENCE

from ..errors import TwsbError
from . import fastpow

__all__ = ["EmitError", "ControllerCPrinter", "Float32CPrinter", "Float32PythonPrinter",
           "FUNCTIONS", "FAST_C_FUNCTIONS", "MAX_PRODUCT_POWER", "float32", "c_float_literal",
           "python_float_literal"]

# SymPy function name -> (C name, numpy name).
FUNCTIONS = {
    "sin": ("sinf", "np.sin"),
    "cos": ("cosf", "np.cos"),
    "tan": ("tanf", "np.tan"),
    "exp": ("expf", "np.exp"),
    "log": ("logf", "np.log"),
    "Abs": ("fabsf", "np.abs"),
}
# The C prints these instead (templates/c/fast_sincos.c.j2: one reduction for both, the same
# bits on host and target; see .fastsincos); the Python reference keeps numpy's.
FAST_C_FUNCTIONS = {"sin": "twsb_sinf", "cos": "twsb_cosf"}
# Integer powers up to this order are written as products; beyond, powf.
MAX_PRODUCT_POWER = 8


class EmitError(TwsbError):
    """An expression the float32 printers cannot print (names what and why)."""


def float32(value) -> np.float32:
    """The float32 value of a literal: nearest float32 to the nearest double of ``value``."""
    number = float(value)
    if not math.isfinite(number):
        raise EmitError(f"the number {value} is not finite in float")
    result = np.float32(number)
    if not np.isfinite(result):
        raise EmitError(f"the number {value} overflows float32 (|x| > 3.4e38)")
    if number != 0 and abs(result) < np.finfo(np.float32).tiny:
        raise EmitError(f"the number {value:g} underflows float32 (0 < |x| < 1.2e-38): it would "
                        "become 0 or lose its precision in the firmware")
    return result


def c_float_literal(value) -> str:
    """Shortest decimal text that reads back as ``float32(value)``, with the F suffix: 0.1F."""
    v = float32(value)
    if v == 0:
        return "-0.0F" if math.copysign(1.0, float(v)) < 0 else "0.0F"
    magnitude = abs(float(v))
    if 1e-4 <= magnitude < 1e7:
        text = np.format_float_positional(v, unique=True, trim="0")
    else:
        text = np.format_float_scientific(v, unique=True, trim="0")
        if "." not in text.split("e")[0]:
            mantissa, exponent = text.split("e")
            text = f"{mantissa}.0e{exponent}"
    if "." not in text and "e" not in text:
        text += ".0"
    return text + "F"


def python_float_literal(value) -> str:
    """Python text for float32(value): ``f32(0.1)``, exact through the double conversion."""
    v = float32(value)
    short = c_float_literal(v)[:-1]
    # f32(short) rounds twice (decimal -> double -> float32); keep it only when that is exact.
    text = short if np.float32(float(short)) == v else repr(float(v))
    return f"f32({text})"


def _wrap(text):
    return f"({text})"


class Float32CPrinter(C99CodePrinter):
    """SymPy's C99 printer, float32 throughout; symbols are printed through ``names``.

    names: {Symbol: text}, e.g. {kp1: "p->kp1", phi_left: "m->phi_left", x: "x"}.
    A symbol missing from ``names`` or an unsupported expression raises EmitError.
    """

    language_functions = 0   # index into FUNCTIONS values

    def __init__(self, names):
        super().__init__({
            "type_aliases": {sp.codegen.ast.real: sp.codegen.ast.float32},
            "math_macros": {},
            "strict": True,
        })
        self.names = dict(names)
        self.functions_used = set()
        self.powers_used = set()   # float32 exponents printed as twsb_powf (their tables)

    def _print(self, expr, **kwargs):
        # SymPy's C99 printer knows more functions (tgamma, erf, ...) than float32 code should
        # hold: refuse everything but FUNCTIONS and what this class prints itself.
        if isinstance(expr, sp.Function) and not expr.is_number:
            name = type(expr).__name__
            if name not in FUNCTIONS and name not in ("sign", "Min", "Max", "Piecewise"):
                raise EmitError(f"cannot print the function {name}() as float32 code "
                                f"(supported: {', '.join(sorted(FUNCTIONS))}, sqrt, sign, "
                                "Min, Max, Piecewise)")
        return super()._print(expr, **kwargs)

    # -- leaves -------------------------------------------------------------------------

    def _literal(self, value):
        return c_float_literal(value)

    def _print_Symbol(self, expr):
        if expr not in self.names:
            raise EmitError(f"symbol '{expr}' is neither an input, a parameter nor an earlier step")
        return self.names[expr]

    def _print_Integer(self, expr):
        return self._literal(expr)

    def _print_Float(self, expr):
        return self._literal(expr)

    def _print_Rational(self, expr):
        p, q = int(expr.p), int(expr.q)
        if abs(p) < 2 ** 24 and q < 2 ** 24:   # both exact in float32: a folded division
            return f"{self._literal(p)}/{self._literal(q)}"
        return self._literal(expr)

    def _print_NumberSymbol(self, expr):
        return self._literal(sp.N(expr, 30))

    _print_Pi = _print_NumberSymbol
    _print_Exp1 = _print_NumberSymbol
    _print_GoldenRatio = _print_NumberSymbol
    _print_EulerGamma = _print_NumberSymbol
    _print_Catalan = _print_NumberSymbol
    _print_TribonacciConstant = _print_NumberSymbol

    def _print_not_supported(self, expr):
        raise EmitError(f"cannot print '{expr}' ({type(expr).__name__}) as float32 code")

    _print_Infinity = _print_not_supported
    _print_NegativeInfinity = _print_not_supported
    _print_NaN = _print_not_supported
    _print_ComplexInfinity = _print_not_supported
    _print_ImaginaryUnit = _print_not_supported

    # -- functions ----------------------------------------------------------------------

    def _call(self, name, *args):
        self.functions_used.add(name)
        return f"{name}({', '.join(self._print(a) for a in args)})"

    def _function_name(self, sympy_name):
        return FUNCTIONS[sympy_name][self.language_functions]

    def _sqrt(self, base):
        return self._call(self._function_name_sqrt(), base)

    def _function_name_sqrt(self):
        return "sqrtf"

    def _pow_call(self, base, exponent):
        if exponent.is_Number and fastpow.served(exponent):
            self.powers_used.add(float(float32(exponent)))
            return self._call("twsb_powf", base, sp.Float(float(exponent)))
        return self._plain_pow_call(base, exponent)

    def _plain_pow_call(self, base, exponent):
        return self._call(self._function_name_pow(), base,
                          sp.Float(exponent) if exponent.is_Number else exponent)

    def _function_name_pow(self):
        return "powf"

    def _print_Function(self, expr):
        if expr.is_number:    # a constant such as sin(1): one literal
            return self._literal(sp.N(expr, 30))
        name = expr.func.__name__
        if name not in FUNCTIONS:
            raise EmitError(f"cannot print the function {name}() as float32 code "
                            f"(supported: {', '.join(sorted(FUNCTIONS))}, sqrt, sign, Min, Max)")
        return self._call(self._function_name(name), *expr.args)

    _print_Abs = _print_Function
    _print_sin = _print_Function
    _print_cos = _print_Function
    _print_tan = _print_Function
    _print_exp = _print_Function
    _print_log = _print_Function

    def _print_Pow(self, expr):
        base, exponent = expr.base, expr.exp
        if expr.is_number:    # a constant such as sqrt(2): one literal
            return self._literal(sp.N(expr, 30))
        if base is sp.E:
            return self._print(sp.exp(exponent, evaluate=False))
        if not exponent.is_Number:
            return self._pow_call(base, exponent)
        if exponent.is_Integer or (exponent.is_Rational and exponent.q == 2):
            whole = abs(int(exponent.p)) // int(exponent.q)
            half = exponent.q == 2
            if whole <= MAX_PRODUCT_POWER:
                b = self.parenthesize(base, PRECEDENCE["Mul"], strict=True)
                factors = [b] * whole + ([self._sqrt(base)] if half else [])
                text = "*".join(factors) if factors else self._literal(1)
                if exponent < 0:
                    return _wrap(f"{self._literal(1)}/{_wrap(text) if len(factors) > 1 else text}")
                return _wrap(text) if len(factors) > 1 else text
        return self._pow_call(base, exponent)

    def _print_sign(self, expr):
        x = self._print(expr.args[0])
        one, zero = self._literal(1), self._literal(0)
        return self._ternary(f"{x} > {zero}", one,
                             self._ternary(f"{x} < {zero}", self._literal(-1), zero))

    # -- selection ----------------------------------------------------------------------

    def _ternary(self, condition, then, otherwise):
        return f"(({condition}) ? {then} : {otherwise})"

    def _print_Piecewise(self, expr):
        if expr.args[-1].cond is not sp.true:
            raise EmitError(f"a Piecewise without a default branch cannot be printed: {expr}")
        text = self._print(expr.args[-1].expr)
        for e, c in reversed(expr.args[:-1]):
            text = self._ternary(self._print(c), self._print(e), text)
        return text

    def _minmax(self, args, op):
        if len(args) == 1:
            return self._print(args[0])
        a, b = self._print(args[0]), self._minmax(args[1:], op)
        return self._ternary(f"{a} {op} {b}", a, b)

    def _print_Max(self, expr):
        return self._minmax(list(expr.args), ">")

    def _print_Min(self, expr):
        return self._minmax(list(expr.args), "<")

    def _print_Relational(self, expr):
        if expr.rel_op not in ("<", "<=", ">", ">="):
            raise EmitError(f"cannot print the comparison '{expr}' (only <, <=, >, >=)")
        prec = PRECEDENCE["Relational"]
        return f"{self.parenthesize(expr.lhs, prec)} {expr.rel_op} {self.parenthesize(expr.rhs, prec)}"

    def _print_And(self, expr):
        return " && ".join(_wrap(self._print(a)) for a in expr.args)

    def _print_Or(self, expr):
        return " || ".join(_wrap(self._print(a)) for a in expr.args)

    def _print_Not(self, expr):
        return f"!{_wrap(self._print(expr.args[0]))}"

    def _print_BooleanTrue(self, expr):
        return "1"

    def _print_BooleanFalse(self, expr):
        return "0"

    def expression(self, expr) -> str:
        """The code text of ``expr``, one line."""
        return self._print(expr)


class ControllerCPrinter(Float32CPrinter):
    """The controller's C: sin and cos by twsb_sinf / twsb_cosf (FAST_C_FUNCTIONS), which the
    controller template defines; other C files (estimator, trajectory) keep libm's."""

    def _function_name(self, sympy_name):
        return FAST_C_FUNCTIONS.get(sympy_name) or super()._function_name(sympy_name)


class Float32PythonPrinter(Float32CPrinter):
    """The same trees as :class:`Float32CPrinter`, as numpy float32 Python (``f32 = np.float32``)."""

    language_functions = 1

    def _literal(self, value):
        return python_float_literal(value)

    def _function_name_sqrt(self):
        return "np.sqrt"

    def _function_name_pow(self):
        return "np.power"

    def _pow_call(self, base, exponent):
        # The reference keeps numpy's power, which the C's twsb_powf approximates.
        return self._plain_pow_call(base, exponent)

    def _ternary(self, condition, then, otherwise):
        return f"({then} if {condition} else {otherwise})"

    def _print_And(self, expr):
        return " and ".join(_wrap(self._print(a)) for a in expr.args)

    def _print_Or(self, expr):
        return " or ".join(_wrap(self._print(a)) for a in expr.args)

    def _print_Not(self, expr):
        return f"not {_wrap(self._print(expr.args[0]))}"

    def _print_BooleanTrue(self, expr):
        return "True"

    def _print_BooleanFalse(self, expr):
        return "False"
