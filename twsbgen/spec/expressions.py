"""The expression language of a robot description: whitelisted, parsed, never evaluated.

Expressions are parsed with :mod:`ast` and translated node by node into SymPy. Only declared
names, numbers, ``+ - * / **``, unary signs and the functions in :data:`FUNCTIONS` (and the
constants of :data:`CONSTANTS`) are accepted; anything else raises :class:`SpecError` naming the
file, the key and the offending token. The budgets (MAX_*) bound what one expression may ask of
the parser and of SymPy. :func:`identifier` checks a name a description declares. See
docs/robot-spec.md.
"""

from __future__ import annotations

import ast
import keyword
import math
import re

from ..errors import SpecError
from ..text import visible

__all__ = ["FUNCTIONS", "CONSTANTS", "MAX_EXPRESSION", "MAX_NODES", "MAX_DEPTH", "MAX_CONSTANT",
           "MAX_POWER", "MAX_TERMS", "NAME", "C_KEYWORDS", "parse_expression", "expression_size", "identifier"]

# Whitelisted functions of spec expressions and the SymPy function each one builds (by name:
# SymPy is imported where expressions are parsed, so that a plain description, robot_summary,
# needs none).
FUNCTIONS = {
    "sin": "sin", "cos": "cos", "tan": "tan", "exp": "exp", "log": "log",
    "sqrt": "sqrt", "abs": "Abs", "sign": "sign",
}
CONSTANTS = {"pi": "pi"}
# Names a declared name must not take: it becomes a C struct field and a Python name of the
# generated code (C keywords, <math.h>'s and <stdbool.h>'s macros; Python's: keyword.iskeyword).
C_KEYWORDS = frozenset("""
    auto break case char const continue default do double else enum extern float for goto if
    inline int long register restrict return short signed sizeof static struct switch typedef
    union unsigned void volatile while _Bool _Complex _Imaginary
    bool true false NULL NAN INFINITY HUGE_VAL HUGE_VALF errno isfinite isnan isinf signbit
    fpclassify math_errhandling
""".split())

# Budgets: what one expression may ask of the parser and of SymPy before it is refused with a
# clear error, instead of hanging or exhausting memory (a robot needs far less than this).
MAX_EXPRESSION = 10_000          # characters of one expression
MAX_NODES = 2_000                # syntax-tree nodes of one expression
MAX_DEPTH = 200                  # nesting depth of one expression (a flat sum of n terms is n deep)
MAX_CONSTANT = 1e15              # magnitude of a number written in an expression
MAX_POWER = 64                   # |integer exponent| of a power of a symbolic base
MAX_TERMS = 100_000              # size (tree nodes) of a definition or energy after substitution


def _ordinal(node):
    return f" at column {node.col_offset + 1}" if hasattr(node, "col_offset") else ""


def parse_expression(text, symbols, path, key):
    """Translate the expression string ``text`` into SymPy using only ``symbols`` (name -> expr).

    Raises SpecError(path, key, ...) on anything outside the grammar.
    """
    import sympy as sp
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise SpecError(path, key, f"expected an expression string, got {type(text).__name__}")
    if not isinstance(text, str):
        if not math.isfinite(text):
            raise SpecError(path, key, f"number {text} is not finite")
        return sp.Integer(text) if isinstance(text, int) else sp.Float(text)
    source = text.strip()
    if not source:
        raise SpecError(path, key, "empty expression")
    stray = next((ch for ch in source if not (32 <= ord(ch) < 127)), None)
    if stray is not None:
        raise SpecError(path, key, f"character '{visible(stray)}' at column "
                        f"{source.index(stray) + 1} is not allowed (expressions are ASCII)")
    if len(source) > MAX_EXPRESSION:
        raise SpecError(path, key, f"expression is {len(source)} characters long "
                        f"(at most {MAX_EXPRESSION})")
    try:
        tree = ast.parse(source, mode="eval")
    except (SyntaxError, RecursionError, MemoryError) as exc:
        raise SpecError(path, key, f"cannot parse {visible(source[:80])!r}: "
                        f"{getattr(exc, 'msg', 'too deeply nested')}") from None
    if sum(1 for _ in ast.walk(tree)) > MAX_NODES:
        raise SpecError(path, key, f"expression has more than {MAX_NODES} terms")
    stack = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise SpecError(path, key, f"expression is nested more than {MAX_DEPTH} deep")
        stack += [(child, depth + 1) for child in ast.iter_child_nodes(node)]

    def build(node):
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise SpecError(path, key, f"{node.value!r} is not a number{_ordinal(node)}")
            if isinstance(node.value, float) and not math.isfinite(node.value):
                raise SpecError(path, key, f"number {node.value} is not finite")
            if abs(node.value) > MAX_CONSTANT:
                raise SpecError(path, key, f"number {node.value:.6g} is larger than "
                                f"{MAX_CONSTANT:g}{_ordinal(node)}")
            return sp.Integer(node.value) if isinstance(node.value, int) else sp.Float(repr(node.value))
        if isinstance(node, ast.Name):
            if node.id in symbols:
                return symbols[node.id]
            if node.id in CONSTANTS:
                return getattr(sp, CONSTANTS[node.id])
            if node.id in FUNCTIONS:
                raise SpecError(path, key, f"function '{node.id}' used without a call")
            raise SpecError(path, key, f"unknown name '{node.id}'{_ordinal(node)}")
        if isinstance(node, ast.BinOp):
            left, right = build(node.left), build(node.right)
            op = type(node.op)
            if op is ast.Add:
                return left + right
            if op is ast.Sub:
                return left - right
            if op is ast.Mult:
                return left * right
            if op is ast.Div:
                if right.is_zero:
                    raise SpecError(path, key, f"division by zero in '{visible(ast.unparse(node))}'")
                return left / right
            if op is ast.Pow:
                return _power(left, right, node)
            hint = " (use ** for powers)" if op is ast.BitXor else ""
            raise SpecError(path, key, f"operator '{ast.unparse(node)}' is not allowed{hint}")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            value = build(node.operand)
            return -value if isinstance(node.op, ast.USub) else value
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                raise SpecError(path, key, f"call of '{ast.unparse(node.func)}' is not allowed")
            name = node.func.id
            if name not in FUNCTIONS:
                allowed = ", ".join(sorted(FUNCTIONS))
                raise SpecError(path, key, f"function '{name}' is not allowed (allowed: {allowed})")
            if node.keywords or len(node.args) != 1:
                raise SpecError(path, key, f"function '{name}' takes exactly one argument")
            return getattr(sp, FUNCTIONS[name])(build(node.args[0]))
        if isinstance(node, ast.Attribute):
            raise SpecError(path, key, f"attribute access '{ast.unparse(node)}' is not allowed")
        if isinstance(node, ast.Lambda):
            raise SpecError(path, key, "lambda is not allowed")
        token = ast.unparse(node) if hasattr(ast, "unparse") else type(node).__name__
        raise SpecError(path, key, f"'{token}' is not allowed in an expression")

    def _power(base, exponent, node):
        # Fold powers safely: 10**10**10 or x**10**10 would hang SymPy or exhaust memory.
        where = f"'{visible(ast.unparse(node))}'"
        if not exponent.is_number:
            return base ** exponent
        if not exponent.is_real or abs(float(exponent)) > MAX_POWER:
            raise SpecError(path, key, f"exponent in {where} is larger than {MAX_POWER}")
        if base.is_number:
            if base.is_zero and float(exponent) <= 0:
                raise SpecError(path, key, f"division by zero in {where}")
            magnitude = abs(float(exponent)) * math.log10(max(abs(complex(base)), 1e-300))
            if magnitude > 300:
                raise SpecError(path, key, f"{where} is larger than 1e300")
        return base ** exponent

    try:
        value = build(tree)
    except RecursionError:
        raise SpecError(path, key, "expression is nested too deeply") from None
    if value.has(sp.zoo, sp.oo, -sp.oo, sp.nan):
        raise SpecError(path, key, f"'{visible(source[:80])}' is not finite (a division by zero or log(0)?)")
    _check_size(value, path, key)
    return value


def expression_size(expr) -> int:
    """Nodes of ``expr`` as a tree (a shared subexpression counts each time it is used),
    computed on the DAG, so that an exponentially large tree is measured in linear time."""
    sizes = {}
    stack = [expr]
    while stack:
        e = stack[-1]
        if e in sizes:
            stack.pop()
            continue
        pending = [a for a in e.args if a not in sizes]
        if pending:
            stack += pending
            continue
        stack.pop()
        sizes[e] = 1 + sum(sizes[a] for a in e.args)
    return sizes[expr]


def _check_size(expr, path, key):
    size = expression_size(expr)
    if size > MAX_TERMS:
        raise SpecError(path, key, f"expands to {size} terms after substituting the definitions "
                        f"(at most {MAX_TERMS}); simplify it or split it")


NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}\Z")


def identifier(name, path, key):
    # ASCII only: Python's parser folds Unicode names by NFKC (h-with-stroke reads as h), so
    # a non-ASCII name could silently alias another.
    if not isinstance(name, str) or not NAME.match(name):
        raise SpecError(path, key, f"'{visible(name)}' is not a valid name (ASCII letters, "
                        "digits and _, starting with a letter, at most 64 characters)")
    if name in FUNCTIONS or name in CONSTANTS:
        raise SpecError(path, key, f"'{name}' is reserved (a function or constant name)")
    if name in C_KEYWORDS or keyword.iskeyword(name):
        raise SpecError(path, key, f"'{name}' is a C or Python keyword, a name of the generated "
                        "code: rename it")
    return name
