"""The controller program both printers print: a ControlLaw validated, CSE'd and scheduled.

A :class:`Program` is two straight-line lists of float assignments:

- ``init`` (run by twsb_controller_init): CSE temporaries and the law's ``derived`` values
  (the ANPD band gains k delta^(c-1)), functions of the parameters only, then the body's own
  terms of the parameters only (hoisted there, see :func:`hoist_parameter_terms`);
- ``body`` (run by twsb_controller_step once the input guards pass): CSE temporaries and the
  law's steps, ending with torque_left and torque_right (before the output guards).

Everything a printer needs is decided here, once, so the C and the Python reference cannot
drift apart: the order of the assignments, the temporaries, the expression trees.
Validation comes first and names the offending step (SymForce's and PyDy's lesson): a name
that is not a C identifier or is a keyword, two things with one name, a symbol that is not an
input, parameter or earlier step, a function or number float32 code cannot hold.
"""

from __future__ import annotations

import keyword
import re
from dataclasses import dataclass, field

import sympy as sp
from sympy.logic.boolalg import Boolean, BooleanFalse, BooleanTrue

from ..controllers import ControlLaw
from ..spec.expressions import C_KEYWORDS
from .printers import FUNCTIONS, MAX_PRODUCT_POWER, EmitError

__all__ = ["Assignment", "Program", "build_program", "hoist_parameter_terms", "lower",
           "temporaries", "OUTPUTS"]

OUTPUTS = ("torque_left", "torque_right")
# Local names of the printed step functions (C and Python).
RESERVED_LOCALS = frozenset({"c", "p", "m", "r", "d", "out", "status", "np", "f32", "self",
                             "math", "left", "right"})
IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")

ALLOWED_NODES = (sp.Symbol, sp.Add, sp.Mul, sp.Pow, sp.Piecewise, sp.Min, sp.Max, sp.sign,
                 sp.StrictLessThan, sp.LessThan, sp.StrictGreaterThan, sp.GreaterThan,
                 sp.And, sp.Or, sp.Not, BooleanTrue, BooleanFalse)
ALLOWED_FUNCTIONS = frozenset(FUNCTIONS)


@dataclass(frozen=True)
class Assignment:
    """``symbol = expr``; ``named`` for the law's own steps and derived values, else a CSE temporary."""
    symbol: sp.Symbol
    expr: sp.Expr
    named: bool

    @property
    def name(self):
        return self.symbol.name


@dataclass
class Program:
    """A control law ready to print.

    measurement, reference: input symbols in struct-field order;
    parameters: (symbol, value) in params-struct order (SI; see ControlLaw);
    derived: the symbols set by init and kept in the controller struct;
    init, body: the assignment lists (see the module docstring);
    outputs: {"torque_left": symbol, "torque_right": symbol} among the body's assignments;
    guards: the law's Guards (fall condition, torque limit, outputs), printed by every target;
    c1, c2: the exponents specialised into the code (exact);
    state: (state symbol, next-value symbol) per law state: kept in the controller struct,
    zero at init, read by the body and stored from the next-value step once the torques pass;
    trim_pitch, hold: the trim the law regulates about (ControlLaw's), for the header's note.
    """
    law: str
    measurement: list
    reference: list
    parameters: list
    derived: list
    init: list
    body: list
    outputs: dict
    guards: object
    c1: sp.Rational
    c2: sp.Rational
    functions: set = field(default_factory=set)
    state: list = field(default_factory=list)
    trim_pitch: float = 0.0
    hold: tuple = (0.0, 0.0)

    @property
    def parameter_names(self):
        return [s.name for s, _ in self.parameters]


def build_program(law: ControlLaw) -> Program:
    """Validate ``law`` and turn it into a :class:`Program`. Raises EmitError (a TwsbError)."""
    _check_names(law)
    inputs = set(law.measurement) | set(law.reference)
    params = set(law.parameter_symbols)
    for s, e in law.derived:
        _check_expr(e, params, f"derived value '{s.name}' (computed at init from parameters)")
    known = inputs | params | {s for s, _ in law.derived} | set(law.state_symbols)
    for s, e in law.steps:
        _check_expr(e, known, f"step '{s.name}'")
        known.add(s)
    names = {s.name: s for s, _ in law.steps}
    missing = [o for o in OUTPUTS if o not in names]
    if missing:
        raise EmitError(f"the law has no step named {', '.join(missing)}")
    _check_expr(law.guards.fall, inputs | params, "the fall guard")
    if law.guards.limit not in params:
        raise EmitError(f"the torque guard's limit '{law.guards.limit}' is not a parameter")
    if tuple(law.guards.outputs) != tuple(names[o] for o in OUTPUTS):
        raise EmitError("the guards must act on the law's torque_left and torque_right")

    taken = ({s.name for s in inputs | params | set(law.state_symbols)}
             | {s.name for s, _ in law.derived + law.steps})
    temps = temporaries(taken)
    init = lower([Assignment(s, e, True) for s, e in law.derived], temps, keep=None)
    outputs = {o: names[o] for o in OUTPUTS}
    body = lower([Assignment(s, e, True) for s, e in law.steps], temps,
                 keep=set(outputs.values()) | {n for _, n in law.state})
    body, hoisted = hoist_parameter_terms(body, params | {s for s, _ in law.derived}, temps)
    init += hoisted
    functions = set()
    for a in init + body:
        functions |= {type(f).__name__ for f in a.expr.atoms(sp.Function)}
    return Program(law=law.law, measurement=list(law.measurement), reference=list(law.reference),
                   parameters=list(law.parameters),
                   derived=[s for s, _ in law.derived] + [a.symbol for a in hoisted],
                   init=init, body=body, outputs=outputs, guards=law.guards, c1=law.c1, c2=law.c2,
                   functions=functions, state=list(law.state), trim_pitch=law.trim_pitch,
                   hold=tuple(law.hold))


# -- validation ------------------------------------------------------------------------

def _check_names(law: ControlLaw):
    seen = {}
    groups = [("measurement", law.measurement), ("reference", law.reference),
              ("parameter", law.parameter_symbols), ("derived value", [s for s, _ in law.derived]),
              ("law state", law.state_symbols),
              ("step", [s for s, _ in law.steps])]
    for kind, symbols in groups:
        for s in symbols:
            name = s.name
            if not IDENTIFIER.match(name):
                raise EmitError(f"{kind} name '{name}' is not a C identifier "
                                "(letters, digits and _, starting with a letter)")
            if name in C_KEYWORDS or keyword.iskeyword(name):
                raise EmitError(f"{kind} name '{name}' is a C or Python keyword; rename it")
            if name.startswith("twsb_") or name.startswith("TWSB_"):
                raise EmitError(f"{kind} name '{name}': the twsb_ prefix is the generator's")
            if kind in ("step",) and name in RESERVED_LOCALS:
                raise EmitError(f"step name '{name}' is a local name of the generated code")
            if name in seen and seen[name][1] != s:
                raise EmitError(f"the {seen[name][0]} '{name}' and the law's {kind} '{name}' "
                                "share a name; rename the robot parameter")
            seen[name] = (kind, s)


def _check_expr(expr, known, where):
    for node in sp.preorder_traversal(expr):
        if isinstance(node, sp.Symbol):
            if node not in known:
                raise EmitError(f"{where} uses '{node}', which is neither an input, a parameter "
                                "nor an earlier step")
        elif isinstance(node, sp.NumberSymbol):
            continue
        elif isinstance(node, sp.Number):
            if not (node.is_real and node.is_finite):
                raise EmitError(f"{where} contains the number {node}, which float code cannot hold")
        elif isinstance(node, sp.Function) and type(node).__name__ in ALLOWED_FUNCTIONS:
            continue
        elif isinstance(node, sp.Piecewise):
            if node.args[-1].cond is not sp.true:
                raise EmitError(f"{where} has a Piecewise without a default branch")
        elif isinstance(node, ALLOWED_NODES) or type(node).__name__ == "ExprCondPair":
            continue
        elif node.is_number and node.is_real and node.is_finite:
            continue   # a constant such as sin(1): printed as one literal
        else:
            raise EmitError(f"{where}: the generator cannot emit {type(node).__name__} "
                            f"('{node}'); supported: + - * /, powers, "
                            f"{', '.join(sorted(ALLOWED_FUNCTIONS))}, sign, Min, Max, Piecewise")


# -- lowering: CSE, atomic Min/Max arguments, scheduling, dead code -------------------------

def temporaries(taken):
    """Fresh real symbols t0, t1, ... skipping the names in ``taken`` (a generator)."""
    i = 0
    while True:
        name = f"t{i}"
        i += 1
        if name not in taken:
            yield sp.Symbol(name, real=True)


def lower(assignments, temps, keep):
    """Straight-line code for ``assignments`` (also the estimator's, twsbgen.estimator): CSE over ``assignments`` (in order), then schedule each temporary just before its first
    user. ``keep``: symbols that must survive dead-code removal (None: keep every named one)."""
    if not assignments:
        return []
    replacements, reduced = sp.cse([a.expr for a in assignments], symbols=temps)
    replacements, reduced = _inline_booleans(replacements, reduced)
    temp_list = []   # (symbol, expr) in dependency order
    for t, e in replacements:
        extra, e = _atomize(e, temps)
        temp_list += [(x.symbol, x.expr) for x in extra] + [(t, e)]
    temp_exprs = dict(temp_list)
    emitted, flat = set(), []
    for a, e in zip(assignments, reduced):
        extra, e = _atomize(e, temps)
        stack = list(e.free_symbols.union(*(x.expr.free_symbols for x in extra)))
        wanted = set()
        while stack:
            s = stack.pop()
            if s in temp_exprs and s not in emitted and s not in wanted:
                wanted.add(s)
                stack += list(temp_exprs[s].free_symbols)
        for s, te in temp_list:
            if s in wanted:
                flat.append(Assignment(s, te, False))
                emitted.add(s)
        flat += extra
        flat.append(Assignment(a.symbol, e, True))
    return _live(flat, keep)


def hoist_parameter_terms(body, constants, temps):
    """Move the body's terms of the parameters only (``constants``: parameters and derived
    values) to init, which stores them in the controller struct, so the step does not redo
    them: a temporary of constants only, and within a sum or product the group of its
    arguments that are constants (the step's R/2, 1/kt, M Ra g h/3). Trivial groups stay (a
    symbol, a number, -symbol), and so does a lone 1/p in a product, printed as a division.
    The tree changes (the group is computed first), the same for every printer.
    Returns (body, the new init assignments)."""
    known = set(constants)
    hoisted, out = [], []

    def fixed(e):
        return isinstance(e, sp.Expr) and not e.is_number and e.free_symbols <= known

    def hoist(e):
        s = next(temps)
        hoisted.append(Assignment(s, e, True))
        known.add(s)
        return s

    def group_first(e, args):
        if isinstance(e, (sp.Add, sp.Mul)):
            group = [a for a in args if fixed(a) or (a.is_Number and e.is_Mul)]
            if any(fixed(a) for a in group) and len(group) < len(args):
                term = e.func(*group)
                if not (_trivial(term) or (term.is_Pow and term.exp == -1 and term.base.is_Symbol)):
                    return e.func(hoist(term), *[a for a in args if a not in group])
        return None

    for a in body:
        if not a.named and fixed(a.expr):
            hoisted.append(Assignment(a.symbol, a.expr, True))
            known.add(a.symbol)
        else:
            out.append(Assignment(a.symbol, _bottom_up(a.expr, lambda e: e.is_Atom, group_first),
                                  a.named))
    return out, hoisted


def _trivial(e):
    """A symbol, a number or -symbol: printed as it is, nothing to give a name to."""
    return e.is_Symbol or e.is_Number or (e.is_Mul and len(e.args) == 2
                                          and e.args[0] == -1 and e.args[1].is_Symbol)


def _bottom_up(expr, leaf, rule):
    """``expr`` rewritten from its leaves up. ``leaf(e)`` stops the descent at e (and so does a
    node without arguments); ``rule(e, args)`` is the new node for e whose arguments became
    ``args``, or None for e.func(*args) (e itself when no argument changed)."""
    def visit(e):
        if not e.args or leaf(e):
            return e
        args = [visit(a) for a in e.args]
        new = rule(e, args)
        if new is not None:
            return new
        return e.func(*args) if args != list(e.args) else e
    return visit(expr)


def _inline_booleans(replacements, reduced):
    """Temporaries must be floats: substitute any boolean one (a shared condition) back."""
    booleans = {t: e for t, e in replacements if isinstance(e, Boolean)}
    if not booleans:
        return replacements, reduced

    def back(expr):
        previous = None
        while previous != expr:
            previous, expr = expr, expr.xreplace(booleans)
        return expr
    kept = [(t, back(e)) for t, e in replacements if t not in booleans]
    return kept, [back(e) for e in reduced]


def _atomize(expr, temps):
    """Give repeated operands their own temporaries, so that printing does not repeat work:
    the non-trivial arguments of Min/Max (printed as ternaries, Max(a, b) -> a > b ? a : b)
    and the non-symbol base of a power printed as a product (|e|^(3/2) -> t*sqrtf(t)); and a
    ternary that a sum adds to a constant its own, so that no compiler pushes the sum into its
    branches (there it could contract a product the printer did not fuse).
    Returns (new assignments, new expr)."""
    extra = []

    def temporary(a):
        t = next(temps)
        extra.append(Assignment(t, a, False))
        return t

    def name_operands(e, args):
        if isinstance(e, sp.Add) and any(a.is_Number for a in args) and any(
                isinstance(a, (sp.Piecewise, sp.Min, sp.Max)) for a in args):
            # (c ? a*b : 0) + 1 in one C expression: GCC folds it to c ? a*b + 1 : 1, a sum
            # of the product it may contract; from a local, it adds the selected value.
            return sp.Add(*[temporary(a) if isinstance(a, (sp.Piecewise, sp.Min, sp.Max)) else a
                            for a in args], evaluate=False)
        if isinstance(e, (sp.Min, sp.Max)):
            return type(e)(*[a if _trivial(a) else temporary(a) for a in args], evaluate=False)
        if isinstance(e, sp.Pow) and _repeats_base(e.exp) and not args[0].is_Symbol:
            return sp.Pow(temporary(args[0]), args[1], evaluate=False)
        return None
    new = _bottom_up(expr, lambda e: e.is_number, name_operands)
    return extra, new


def _repeats_base(exponent):
    """True if the printers write base**exponent with the base more than once."""
    if not exponent.is_Rational or exponent.q not in (1, 2):
        return False
    whole = abs(int(exponent.p)) // int(exponent.q)
    return whole + (exponent.q == 2) > 1 and whole <= MAX_PRODUCT_POWER


def _live(assignments, keep):
    """Drop assignments nothing needs (keep=None: only temporaries can be dropped)."""
    if keep is None:
        keep = {a.symbol for a in assignments if a.named}
    live = set(keep)
    out = []
    for a in reversed(assignments):
        if a.symbol in live:
            out.append(a)
            live |= a.expr.free_symbols
    return out[::-1]
