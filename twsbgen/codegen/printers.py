"""Float32 printers: one program, printed as C99 ``float`` code and as numpy float32 Python.

:class:`Float32CPrinter` subclasses SymPy's C99 printer so that nothing in its output is a
``double``: literals carry the ``F`` suffix, constants such as pi are float literals (never
``M_PI``), functions are the ``f`` variants (``sinf``, ``fabsf``, ``sqrtf``), integer powers
are products, half-integer powers use ``sqrtf`` (``x**(-1/2)`` -> ``1.0F/sqrtf(x)``,
``x**(3/2)`` -> ``x*sqrtf(x)``), other numeric exponents in (-1, 2] the generated
``twsb_powf`` (see :mod:`.fastpow`), ``powf`` only where nothing better holds, and Piecewise,
Min, Max and sign are ternaries. Each product that a sum adds is an explicit multiply-add,
``twsb_madd(a, b, c)`` (:meth:`Float32CPrinter._print_Add`), through the earlier values of the
function being printed (:meth:`Float32CPrinter.define`), so that no ``a*b + c`` is left for a
compiler to contract or not: the C gives the same bits under any -ffp-contract, -std and -O
(docs/firmware.md, "Compiler flags"). twsb_madd is fmaf (one rounding) on a target with an FMA
unit and the rounded product, then the sum, on the AVR (templates/c/fmaf.c.j2).

:class:`Float32PythonPrinter` subclasses the C printer and changes only the leaves (literal
syntax, function names, ternary syntax, boolean operators), so that both outputs have the same
expression trees. C and Python share the precedence and left-to-right associativity of
``+ - * /`` and unary minus, and numpy float32 scalars round every operation to float32 as the
FPU does, so the reference computes the same operations in the same order as the C (its
``madd``, templates/python/fmaf.py.j2, is its fmaf, which rounds once too, or the AVR's
product and sum).

Every literal is the float32 nearest the double nearest the exact number (what
``np.float32(float(value))`` gives); the C text is its shortest round-trip decimal form, which
a C compiler converts back to exactly that float.
"""

from __future__ import annotations

import math
import re

import numpy as np
import sympy as sp
from sympy.core.mul import _keep_coeff
from sympy.printing.c import C99CodePrinter
from sympy.printing.precedence import PRECEDENCE, precedence

from ..errors import TwsbError
from . import fastpow

__all__ = ["EmitError", "ControllerCPrinter", "ControllerPythonPrinter", "Float32CPrinter",
           "Float32PythonPrinter", "FUNCTIONS", "FAST_C_FUNCTIONS", "MAX_PRODUCT_POWER", "float32", "c_float_literal",
           "c_float_value",
           "python_float_literal", "read_names", "drop_unread"]

# SymPy function name -> (C name, numpy name).
FUNCTIONS = {
    "sin": ("sinf", "np.sin"),
    "cos": ("cosf", "np.cos"),
    "tan": ("tanf", "np.tan"),
    "exp": ("expf", "np.exp"),
    "log": ("logf", "np.log"),
    "Abs": ("fabsf", "np.abs"),
}
# The controller's C prints these instead (templates/c/fast_sincos.c.j2: one reduction for both,
# the same bits on host and target; see .fastsincos), and its Python reference the same
# functions ported (templates/python/fast_sincos.py.j2), as its twsb_powf is the C's.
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


def c_float_value(literal: str):
    """The float32 a C float literal (c_float_literal's text, 0.1F) reads as."""
    return float32(float(literal.strip().rstrip("Ff")))


def python_float_literal(value) -> str:
    """Python text for float32(value): ``f32(0.1)``, exact through the double conversion."""
    v = float32(value)
    short = c_float_literal(v)[:-1]
    # f32(short) rounds twice (decimal -> double -> float32); keep it only when that is exact.
    text = short if np.float32(float(short)) == v else repr(float(v))
    return f"f32({text})"


def _wrap(text):
    return f"({text})"


# A name the printed code reads: an identifier that is not a field (->x, .x), a literal's
# suffix (1.0F) or a key in quotes (m["x"]).
_NAME = re.compile(r'(?<![\w.>"])[A-Za-z_]\w*')


def read_names(code) -> set:
    """The names printed code reads (locals among them)."""
    return set(_NAME.findall(code))


def drop_unread(rows, keep, local=lambda row: True):
    """``rows`` ({"target", "code"}, one function's assignments in order) without the local ones
    no later row nor ``keep`` (names the template reads) reads: once the printer has fused a
    product into its sum (madd), the local that held it may be read no more, and C compilers
    warn about an unused variable. Rows that are not ``local`` (struct fields) stay."""
    live = set(keep)
    out = []
    for row in reversed(rows):
        if local(row) and row["target"] not in live:
            continue
        live |= read_names(row["code"])
        out.append(row)
    return out[::-1]


def _one_call(text):
    """True if ``text`` is one call, name(...), its parentheses closing at the end."""
    start = text.find("(")
    if start < 0 or not text.endswith(")"):
        return False
    depth = 0
    for i, ch in enumerate(text[start:], start):
        depth += ch == "("
        depth -= ch == ")"
        if depth == 0:
            return i == len(text) - 1
    return False


class Float32CPrinter(C99CodePrinter):
    """SymPy's C99 printer, float32 throughout; symbols are printed through ``names``.

    names: {Symbol: text}, e.g. {kp1: "p->kp1", phi_left: "m->phi_left", x: "x"}.
    A symbol missing from ``names`` or an unsupported expression raises EmitError.
    """

    language_functions = 0   # index into FUNCTIONS values
    # Print each product a sum adds as an explicit multiply-add (_fma_name(); _print_Add). A
    # language no compiler contracts (plain Python floats) may turn it off.
    multiply_add = True

    def __init__(self, names):
        super().__init__({
            "type_aliases": {sp.codegen.ast.real: sp.codegen.ast.float32},
            "math_macros": {},
            "strict": True,
        })
        self.names = dict(names)
        self.functions_used = set()
        self.powers_used = set()   # float32 exponents printed as twsb_powf (their tables)
        # The values the function being printed has computed (symbol -> expression), which a
        # compiler sees through: a sum of one of them that is a product is a multiply-add.
        self.definitions = {}

    def define(self, symbol, expr):
        """Record that ``symbol`` holds ``expr`` in the function being printed (a local, or a
        struct field it stored: the compiler forwards the store), so that a later sum of it is
        printed as the explicit multiply-add a contracting compiler could make of it."""
        self.definitions[symbol] = expr

    def begin_function(self):
        """Forget the definitions: the next lines are another function's."""
        self.definitions = {}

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
        factors = self._power_factors(expr)
        if factors is not None:
            text = "*".join(factors) if factors else self._literal(1)
            if exponent < 0:
                return _wrap(f"{self._literal(1)}/{_wrap(text) if len(factors) > 1 else text}")
            return _wrap(text) if len(factors) > 1 else text
        return self._pow_call(base, exponent)

    def _power_factors(self, expr):
        """The factors (texts) of base^|exponent| for a power printed as a product of its base
        (an integer or half-integer exponent up to MAX_PRODUCT_POWER), else None."""
        base, exponent = expr.base, expr.exp
        if expr.is_number or base is sp.E or not exponent.is_Number:
            return None
        if exponent.is_Integer or (exponent.is_Rational and exponent.q == 2):
            whole = abs(int(exponent.p)) // int(exponent.q)
            half = exponent.q == 2
            if whole <= MAX_PRODUCT_POWER:
                b = self.parenthesize(base, PRECEDENCE["Mul"], strict=True)
                return [b] * whole + ([self._sqrt(base)] if half else [])
        return None

    # -- products and sums: every multiply-add explicit ---------------------------------

    def _mul_parts(self, expr):
        """How SymPy's code printer writes the product ``expr`` (its _print_Mul, which this
        class's follows): (sign, numerator factors, their texts, denominator texts), printed
        sign + a*b*.../d or sign + a*b*.../(d*e)."""
        prec = precedence(expr)
        c, e = expr.as_coeff_Mul()
        if c < 0:
            expr = _keep_coeff(-c, e)
            sign = "-"
        else:
            sign = ""
        a, b, pow_paren = [], [], []
        if self.order not in ("old", "none"):
            args = expr.as_ordered_factors()
        else:
            args = sp.Mul.make_args(expr)
        for item in args:
            if item.is_commutative and item.is_Pow and item.exp.is_Rational and item.exp.is_negative:
                if item.exp != -1:
                    b.append(sp.Pow(item.base, -item.exp, evaluate=False))
                else:
                    if len(item.args[0].args) != 1 and isinstance(item.base, sp.Mul):
                        pow_paren.append(item)
                    b.append(sp.Pow(item.base, -item.exp))
            else:
                a.append(item)
        a = a or [sp.S.One]
        if len(a) == 1 and sign == "-":
            a_str = [self.parenthesize(a[0], 0.5 * (PRECEDENCE["Pow"] + PRECEDENCE["Mul"]))]
        else:
            a_str = [self.parenthesize(x, prec) for x in a]
        b_str = [self.parenthesize(x, prec) for x in b]
        for item in pow_paren:
            if item.base in b:
                b_str[b.index(item.base)] = "(%s)" % b_str[b.index(item.base)]
        return sign, a, a_str, b_str

    def _print_Mul(self, expr):
        sign, _, a_str, b_str = self._mul_parts(expr)
        if not b_str:
            return sign + "*".join(a_str)
        if len(b_str) == 1:
            return sign + "*".join(a_str) + "/" + b_str[0]
        return sign + "*".join(a_str) + "/(%s)" % "*".join(b_str)

    def _product(self, expr, depth=0):
        """(negative, factor texts) when ``expr``'s value is computed by a multiplication last
        (-a*b*c prints as ((-a)*b)*c, which is -(a*b*c)), seen through the definitions of
        the function being printed and through negation; else None (a quotient, a call, a
        ternary, a sum, a struct field or input read from memory)."""
        if depth > 64:
            return None
        if not self.multiply_add:
            return None
        if isinstance(expr, sp.Symbol):
            if expr in self.definitions:
                return self._product(self.definitions[expr], depth + 1)
            return None
        if isinstance(expr, sp.Pow):
            factors = self._power_factors(expr)
            if factors and len(factors) > 1 and expr.exp > 0:
                return False, factors
            return None
        if isinstance(expr, sp.Mul) and not expr.is_number:
            sign, a, a_str, b_str = self._mul_parts(expr)
            if b_str:
                return None
            if len(a_str) > 1:
                return sign == "-", a_str
            inner = self._product(a[0], depth + 1)
            if inner is not None and sign == "-":
                return not inner[0], inner[1]
            return inner
        return None

    def _fma_name(self):
        return "twsb_madd"

    def parenthesize(self, item, level, strict=False):
        text = super().parenthesize(item, level, strict)
        call = self._fma_name() + "("
        if isinstance(item, sp.Add) and text.startswith("(" + call) and _one_call(text[1:-1]):
            return text[1:-1]          # (madd(a, b, c)) -> madd(a, b, c): a call needs none
        return text

    def _fma(self, product, addend):
        """madd(a, b, addend) for the product (negative, factors) = +-(a*b), a the factors
        but the last."""
        negative, factors = product
        left = "*".join(factors[:-1])
        if negative:
            left = f"-({left})" if left.startswith("-") else f"-{left}"
        self.functions_used.add(self._fma_name())
        return f"{self._fma_name()}({left}, {factors[-1]}, {addend})"

    def _print_Add(self, expr, order=None):
        """A sum, left to right as SymPy prints it, with each multiplication whose result it
        adds written as an explicit multiply-add: a + b*c is madd(b, c, a), a*b + c is
        madd(a, b, c), a*b + c*d is madd(c, d, a*b), through the function's earlier values (see
        define). A compiler may contract a*b + c into one rounding or not (GCC's
        -ffp-contract=fast, the GNU C default, does it across statements after inlining);
        twsb_madd gives the target's bits whatever the flags (an fmaf, or on the AVR the
        rounded product and the sum), and the Python printer writes the same calls (its madd
        computes the same), so no product is left that a contraction could change."""
        terms = self._as_ordered_terms(expr, order=order)
        prec = precedence(expr)
        text, pending = None, None     # the sum so far; the first term, while it is a product
        for term in terms:
            product = self._product(term)
            t = self._print(term)
            if t.startswith("-") and not term.is_Add:
                sign, t = "-", t[1:]
            else:
                sign = "+"
            if precedence(term) < prec or term.is_Add:
                t = "(%s)" % t
            signed = ("-" if sign == "-" else "") + t
            if text is None:
                text, pending = signed, product
            elif product is not None:
                text, pending = self._fma(product, text), None
            elif pending is not None:
                text, pending = self._fma(pending, signed), None
            else:
                text = f"{text} {sign} {t}"
        return text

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

    def _fma_name(self):
        return "madd"      # the reference's own (templates/python/fmaf.py.j2)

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


class ControllerPythonPrinter(Float32PythonPrinter):
    """The controller's Python reference: sin and cos by the port of the C's twsb_sinf /
    twsb_cosf (templates/python/fast_sincos.py.j2), so the two compute the same bits; numpy's
    float32 sin differs from them in the last bit and between CPUs (its SIMD variants)."""

    def _function_name(self, sympy_name):
        return FAST_C_FUNCTIONS.get(sympy_name) or super()._function_name(sympy_name)

