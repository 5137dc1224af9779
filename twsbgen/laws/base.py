"""What a control law is to twsbgen: one :class:`Law` record, the single home of everything a
command needs to know about it (how it names and draws itself, its P and D terms, what its
linear form is, which exponents it prints, its own fields and state, how tune seeds and bounds
it). twsbgen.controllers builds the law's SymPy program on a robot from its record; every
command reads laws from the registry (twsbgen.laws), never from a list of its own.

This module is data and plain functions: importing it (and the registry) costs no SymPy, so a
controller file is validated without it. Term functions import SymPy when they are called.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

__all__ = ["Field", "Law", "Cascade", "INPUT_UNIT", "TABLE1_BOUNDS"]

INPUT_UNIT = "input units"   # a Field unit that stands for the robot input's own unit (N m, V)
# Table 1 of the paper: the GA's search range of the four cascade gains.
TABLE1_BOUNDS = {"kp1": (0.0, 100.0), "kd1": (0.0, 200.0), "kp2": (0.0, 30.0), "kd2": (0.0, 30.0)}


@dataclass(frozen=True)
class Field:
    """One field of a controller description: the single place it is defined.

    name: the ControllerSpec attribute (a law's own field: its key in ``law_fields``); key: its
    TOML key (``units.output`` for a unit table entry); unit: its unit (INPUT_UNIT: the robot
    input's unit); default: None if required; doc: one line for docs, the C header and the
    Python reference; check: "gain" (finite, >= 0), "exponent" (finite, > 0: the class-K
    condition), "positive", "period" (positive, whole microseconds, a whole number of
    integration steps) or "choice" (a key of ``choices``); param: the name of the field in the
    firmware's params struct (the runtime-tunable parameters of the law, in struct order), or
    None; choices: unit -> scale for "choice" fields, whose params entry is the scale.
    """
    name: str
    unit: str
    default: float | str | None
    doc: str
    check: str
    param: str | None = None
    key: str | None = None
    choices: dict | None = None
    param_doc: str | None = None

    @property
    def toml_key(self):
        return self.key or self.name


@dataclass
class Cascade:
    """What a law's hooks get while twsbgen.controllers builds its program on a robot.

    gain(name): the parameter symbol of a control parameter (kp1, delta1, a law field's param);
    state(name, update): the law state ``name`` (a symbol read in this step), whose next value
    is ``update(symbol)``, stored after the step; derived(name, expr): a value computed once at
    init from the parameters; period: the control period (s), an exact number.
    """
    gain: Callable
    state: Callable
    derived: Callable
    period: object


@dataclass(frozen=True)
class Law:
    """One control law of the cascade in the paper's Fig. 2 (twsbgen.controllers):

        pitch_ref = clamp(outer(e1, e1'), pitch_ref_limit),  u = -so inner(e2, e2')

    with outer = P(e1; kp1) + D(e1'; kd1) and inner = P(e2; kp2) + D(e2'; kd2) unless the law
    gives its own (``outer``).

    name: the controller file's ``law``; label: its name in tables, plots and the CLI's lines;
    cite: what follows the label in simulate's comparison (a reference); title: the C header's
    title; colour: its matplotlib colour in every plot; doc: one line for --help and the docs.
    term(cascade, e, gain, c, delta): the P or D term of error ``e`` with gain parameter name
        ``gain``, exponent ``c`` (exact) and threshold parameter name ``delta`` (SymPy).
    power(c): the exponent of |e| the term prints for exponent c (c - 1 for e |e|^(c-1)), or
        None when it prints no power (the C header's note on c1 and c2).
    linear: the law's linearisation at upright, for analyze's poles, margins and
        --require-stable: "self" (the law is differentiable at e = 0: its own Jacobian), "band"
        (linear inside a threshold band: its Jacobian there, the band gains), or None (no linear
        form analyze checks, ``nonlinear`` says why: NPD's gain is unbounded at e = 0, PID's
        integral is state). No other law's form stands in: a law is passed on its own evidence.
    nonlinear: why a law with linear None has no linear form (a clause after "it").
    paper: one of the paper's three laws (Table 2), which analyze simulates beside the own law.
    compensation: adds ANPD's model feedforward (eq. 24) to the wheel commands.
    fields: the law's own controller fields (after the common ones in twsb_params_t).
    outer: outer(cascade, e1, e1_dot, P) -> the outer loop's value before the clamp, where
        P(e, gain, c, delta) is the law's term; None: P(e1, kp1) + D(e1', kd1).
    seed: seed(linear_gains, controller) -> tune's starting gains from a linear design (the
        LQR's cascade gains): None takes them as they are.
    bounds: tune's search range per gain (Table 1's by default).
    design: for a law whose four gains are a design's rather than the user's (lqr), what
        computes them from the robot and the controller's period (a phrase for the lines that
        say so); "" for a law whose gains are the user's. simulate runs another law's
        controller as this law with the design's gains (the other law's limits and period
        kept), and tune refuses the law, saying what to tune instead.
    """
    name: str
    label: str
    title: str
    colour: str
    doc: str
    term: Callable
    power: Callable = lambda c: None
    linear: str | None = "self"
    nonlinear: str = ""
    compensation: bool = False
    fields: tuple = ()
    outer: Callable | None = None
    seed: Callable | None = None
    bounds: dict = None
    cite: str = ""
    paper: bool = False
    design: str = ""

    def __post_init__(self):
        if self.bounds is None:
            object.__setattr__(self, "bounds", dict(TABLE1_BOUNDS))

    @property
    def table_label(self):
        """The law's name in simulate's comparison table (label and reference)."""
        return f"{self.label} {self.cite}".strip()
