"""PD, NPD and ANPD in the cascade of the paper's Fig. 2, as SymPy expressions.

This is the one source of every controller target: CasADi (simulation, tuning), C (firmware)
and the Python reference all print the same :class:`ControlLaw`. docs/controller.md derives it.

Cascade (ERRATA 9):
    x = R (phi_left + phi_right) / 2,  v = R (phi_left_dot + phi_right_dot) / 2
    (a 2-coordinate robot's mean wheel angle is read as both phi_left and phi_right: x = R theta)
    e1 = sx (x_ref - x),  e1' = sx (v_ref - v)                    position error, in its units
    pitch_ref = pitch_trim + clamp(P(e1; kp1, c1, delta1) + D(e1'; kd1, c2, delta2), limit) / sa
    e2 = sa (pitch_ref - pitch),  e2' = -sa pitch_rate            pitch error, in its units
    u = -so (P(e2; kp2, c1, delta1) + D(e2'; kd2, c2, delta2))    common wheel command
    turn = clamp(-(kh delta + kdh delta'), min(HEADING_SHARE torque_limit, room))   heading loop
    torque_left = u/2 + ff_left - turn,  torque_right = u/2 + ff_right + turn
with delta = (phi_right - phi_left)/2 the differential wheel mode (the heading is
2 R delta / track width) and kh, kdh placed by :func:`heading_design` from the model; a
2-coordinate robot has no differential mode, no heading and no turn term.
(pitch_trim, and hold_left, hold_right in place of ff for PD and NPD: the robot's trim,
model.Trim; 0 for a robot that balances upright on flat ground.)
P and D are k e (PD), k |e|^c sign(e) (NPD) or k fal(e, c, delta) (ANPD). ff is ANPD's model
compensation B+ (M(q) q''_d + C(q, q') q'_d + G(q) - Q(q, q', 0)), zero for PD and NPD.
The robot's inputs are U [torque_left, torque_right] (spec.Structure.input_map: each wheel its
own, or one common command, their mean). The minus sign on u: a forward wheel torque pitches the body backwards, so a forward lean
(pitch > pitch_ref) needs a forward torque.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import sympy as sp

from . import cache
from .errors import SpecError
from .model import Model, require_trim
from . import laws
from .spec import ControllerSpec, for_robot, law_param_fields

#: rad/s: the heading loop's double pole on the differential mode (|s| = this), at most
#: HEADING_MAX_STEP / period. Slow on purpose: the loop reads the wheels' rate from encoder
#: differences, and its gain on that rate is what the encoders' quantisation turns into torque.
HEADING_BANDWIDTH = 3.0
HEADING_MAX_STEP = 0.1
#: the turn term's clamp, a fraction of the torque limit, and never more than the room the
#: balancing commands leave below the limit (room = torque_limit - max |u/2 + ff|): balancing
#: keeps priority, and the wheels' clamp never changes their sum.
HEADING_SHARE = 0.2

MEASUREMENT = ("phi_left", "phi_right", "phi_left_dot", "phi_right_dot", "pitch", "pitch_rate")
REFERENCE = ("position", "velocity", "acceleration")


@dataclass(frozen=True)
class Guards:
    """What every target does around the law (C, Python reference, simulation), in this order:

    1. a non-finite measurement or reference: torques 0, status INVALID_INPUT (and FALLEN if
       latched);
    2. the fall latch set, or ``fall`` true: set the latch, torques 0, status FALLEN (latched
       until init);
    3. otherwise the law; a non-finite torque: torques 0, INVALID_INPUT; else each of
       ``outputs`` clamped to +-``limit``, SATURATED if either was.

    fall: a SymPy condition on the measurement and parameters (|pitch| > fall_limit);
    limit: the parameter symbol of the torque clamp; outputs: the law's torque step symbols.
    """
    fall: sp.Basic
    limit: sp.Symbol
    outputs: tuple


@dataclass
class ControlLaw:
    """A control law ready to print: a straight-line program over named inputs.

    measurement, reference: input symbols (the C struct field names);
    parameters: (symbol, value) in params-struct order: control parameters, then the model
        parameters the law uses (SI);
    derived: (symbol, expression of parameters), computed once at init (e.g. k delta^(c-1));
    steps: (symbol, expression) assignments in order; each uses inputs, parameters, derived
        symbols and earlier steps. torque_left, torque_right (robot input units, before the
        guards) and pitch_ref (rad) are among them;
    c1, c2: the exponents as exact numbers, specialised at generation time;
    guards: the :class:`Guards` around the law;
    state: (state symbol, next-value step symbol) per law state (Law's cascade.state; e.g.
        PID's integral), read by the steps, its next value stored when the step's torques pass
        the guards; every state starts at 0 at init;
    heading: the :class:`HeadingDesign` of the turn term, None for a robot without a
        differential mode;
    trim_pitch, hold: the robot's trim (model.Trim) the law regulates about: its pitch (rad)
        and the wheel commands [torque_left, torque_right] it holds there with zero error
        (robot input units; 0 and (0, 0) for a robot that balances upright on flat ground).
    """
    law: str
    measurement: list
    reference: list
    parameters: list
    derived: list
    steps: list
    c1: sp.Rational
    c2: sp.Rational
    guards: Guards
    state: list = field(default_factory=list)
    trim_pitch: float = 0.0
    hold: tuple = (0.0, 0.0)
    heading: "HeadingDesign | None" = None

    @property
    def rest_state(self):
        """The law state at rest at the trim: each wheel's last command (rate limit) the holding
        one, any other state (PID's integral) 0; the point the linear form is taken at."""
        hold = {"command_left_last": self.hold[0], "command_right_last": self.hold[1]}
        return [hold.get(s.name, 0.0) for s in self.state_symbols]

    def guards_casadi(self, measurement, parameters):
        """(fall, limit) of :attr:`guards` as CasADi expressions of the given inputs."""
        from .numeric import to_casadi
        env = dict(zip(self.measurement, measurement))
        env.update(zip(self.parameter_symbols, parameters))
        return to_casadi(self.guards.fall, env), to_casadi(self.guards.limit, env)

    @property
    def parameter_symbols(self):
        return [s for s, _ in self.parameters]

    @property
    def parameter_values(self):
        return [v for _, v in self.parameters]

    @property
    def state_symbols(self):
        return [s for s, _ in self.state]

    def next_state(self, out):
        """The next law state from :meth:`to_casadi`'s output, in ``self.state`` order."""
        return [out[n.name] for _, n in self.state]

    def output(self, name):
        """The symbol assigned to output ``name`` (torque_left, torque_right, pitch_ref)."""
        return next(s for s, _ in self.steps if s.name == name)

    def to_casadi(self, measurement, reference, parameters, pitch_ref_in=None, state=None):
        """The law's steps as CasADi expressions of the given inputs: {step name: expression}.

        measurement, reference, parameters: sequences of CasADi scalars in the order of
        ``self.measurement``, ``self.reference``, ``self.parameters``; state: the law state's
        values in ``self.state`` order (None: its initial zeros). With ``pitch_ref_in``
        the inner loop reads it instead of the pitch reference the outer loop computes (which
        stays under "pitch_ref"): the cut the linear analysis makes at the pitch reference.
        This is the one translation of the law to CasADi (simulation and analysis use it).
        """
        from .numeric import to_casadi
        env = dict(zip(self.measurement, measurement))
        env.update(zip(self.reference, reference))
        env.update(zip(self.parameter_symbols, parameters))
        env.update(zip(self.state_symbols, state if state is not None else [0.0] * len(self.state)))
        out = {}
        pitch_ref = self.output("pitch_ref")
        for s, e in self.derived + self.steps:
            out[s.name] = env[s] = to_casadi(e, env)
            if s == pitch_ref and pitch_ref_in is not None:
                env[s] = pitch_ref_in
        return out

    def evaluate(self, measurement, reference, parameters=None, state=None):
        """Evaluate the law once in exact-ish SymPy floats (for tests): returns {step name: float}.
        Each step at 30 digits with the values so far (evalf's subs: mpmath on the expression,
        without building the substituted one, a third of subs-then-N's time)."""
        values = dict(zip(self.measurement, measurement))
        values.update(zip(self.reference, reference))
        values.update(zip(self.parameter_symbols, parameters or self.parameter_values))
        values.update(zip(self.state_symbols, state or [0] * len(self.state)))
        for s, e in self.derived + self.steps:
            values[s] = e.evalf(30, subs=values)
        return {s.name: float(values[s]) for s, _ in self.steps}


def exact(value):
    """A float from a description as the exact rational it was written as (0.5 -> 1/2)."""
    return sp.Rational(repr(float(value)))


def build_law(model: Model, controller: ControllerSpec) -> ControlLaw:
    """The symbolic control law of ``controller`` on ``model``: the cascade with the P and D
    terms (and any outer-loop hook, state and compensation) of its record in twsbgen.laws."""
    spec = model.spec
    spec.structure       # refuses a robot the cascade cannot drive, naming the key
    controller = for_robot(controller, spec)
    record = laws.get(controller.law)

    m = sp.symbols(" ".join(MEASUREMENT), real=True)
    r = sp.symbols(" ".join(REFERENCE), real=True)
    phi_l, phi_r, phi_l_dot, phi_r_dot, pitch, pitch_rate = m
    x_ref, v_ref, a_ref = r
    P = {f.param: sp.Symbol(f.param, positive=True) for f in law_param_fields(controller.law)}
    c1, c2 = exact(controller.c1), exact(controller.c2)
    R = spec.wheel_radius_in(spec.p)
    derived, steps, state, updates = [], [], [], []

    def let(name, expr):
        sym = sp.Symbol(name, real=True)
        steps.append((sym, expr))
        return sym

    def derive(name, expr):
        sym = sp.Symbol(name, positive=True)
        derived.append((sym, expr))
        return sym

    def keep(name, update):
        sym = sp.Symbol(name, real=True)
        state.append(sym)
        updates.append((name, update(sym)))
        return sym

    cascade = laws.Cascade(gain=P.__getitem__, state=keep, derived=derive,
                           period=exact(controller.period))
    exponent = {"kp1": c1, "kp2": c1, "kd1": c2, "kd2": c2}
    threshold = {"kp1": "delta1", "kp2": "delta1", "kd1": "delta2", "kd2": "delta2"}

    def term(e, gain):
        return record.term(cascade, e, gain, exponent[gain], threshold[gain])

    sx, sa, so = P["position_scale"], P["angle_scale"], P["output_scale"]
    x = let("x", R * (phi_l + phi_r) / 2)
    v = let("v", R * (phi_l_dot + phi_r_dot) / 2)
    e1 = let("e1", sx * (x_ref - x))
    e1_dot = let("e1_dot", sx * (v_ref - v))
    if record.outer is None:
        outer = term(e1, "kp1") + term(e1_dot, "kd1")
    else:
        outer = record.outer(cascade, e1, e1_dot, term)
    outer = let("outer", outer)
    limit = P["pitch_ref_limit"]
    # The law regulates about the robot's trim: the pitch it rests at (the clamp is about it)
    # and the wheel commands that hold it there; both 0 for a robot balanced upright on flat
    # ground, which leaves its program as it was. Computed from the nominal parameters at
    # generation time, as the controller's other model knowledge.
    trim = require_trim(model)
    hold = spec.structure.wheel_commands(trim.inputs)
    offset = exact(trim.pitch) if trim.pitch else sp.Integer(0)
    pitch_ref = let("pitch_ref", offset + sp.Min(sp.Max(outer / sa, -limit), limit))
    e2 = let("e2", sa * (pitch_ref - pitch))
    e2_dot = let("e2_dot", -sa * pitch_rate)
    u = let("u", -so * (term(e2, "kp2") + term(e2_dot, "kd2")))
    ff = _compensation(model, m, r) if record.compensation else None
    heading = None
    if spec.structure.has_differential:
        # ANPD's compensation has a differential part (it cancels the motors' back-EMF on each
        # wheel, so their damping of the mode): the turn term is designed on what remains
        turn_ff = (ff[-1] - ff[0]) / 2 if ff is not None else sp.Integer(0)
        heading = heading_design(model, float(controller.period), (turn_ff, m))
    commons = []
    for index, side in ((0, "left"), (-1, "right")):
        if ff is not None:
            commons.append(u / 2 + let(f"ff_{side}", ff[index]))
        else:   # ANPD's compensation holds the trim itself (its G - Q at the trim is B u_trim)
            commons.append(u / 2 + (exact(hold[index]) if hold[index] else 0))
    turn = 0
    if heading is not None:
        # the differential wheel mode, held at 0 (a turn command moves its zero: the firmware);
        # the turn takes only the torque the balancing commands leave below the limit, so the
        # clamp never cuts into their sum
        delta = let("delta", (phi_r - phi_l) / 2)
        delta_dot = let("delta_dot", (phi_r_dot - phi_l_dot) / 2)
        limit_u = P["torque_limit"]
        room = let("turn_room", sp.Min(exact(HEADING_SHARE) * limit_u, sp.Max(
            limit_u - sp.Max(sp.Abs(commons[0]), sp.Abs(commons[1])), 0)))
        turn = let("turn", sp.Min(sp.Max(-(exact(heading.kp) * delta + exact(heading.kd) * delta_dot),
                                         -room), room))
    rates = spec.input_rate_limits * (2 // len(spec.inputs))    # one per wheel command
    for index, side, rate, wheel_rate in zip((0, -1), ("left", "right"), rates,
                                             (phi_l_dot, phi_r_dot)):
        command = commons[index] + (turn if side == "right" else -turn)
        command = _speed_limited(let, side, command, wheel_rate - pitch_rate,
                                 spec.wheel_speed_limit)
        if rate is None:
            let(f"torque_{side}", command)
            continue
        # the command moves at most rate * period from the last one the motor got, a law state
        # stored as the guards clamp it (so a saturated command does not wind up)
        last = sp.Symbol(f"command_{side}_last", real=True)
        most = exact(rate) * cascade.period
        out = let(f"torque_{side}", sp.Min(sp.Max(command, last - most), last + most))
        clamp = P["torque_limit"]
        state.append(last)
        updates.append((last.name, sp.Min(sp.Max(out, -clamp), clamp)))
    next_state = [(s, let(f"{name}_next", e)) for s, (name, e) in zip(state, updates)]

    parameters = [(P[k], v) for k, v in controller.param_values().items()]
    used = set().union(*(e.free_symbols for _, e in steps))
    parameters += [(spec.symbols[p.name], p.value) for p in spec.parameters
                   if spec.symbols[p.name] in used]
    outputs = tuple(s for s, _ in steps if s.name in ("torque_left", "torque_right"))
    guards = Guards(fall=sp.Abs(pitch) > P["fall_limit"], limit=P["torque_limit"], outputs=outputs)
    return ControlLaw(controller.law, list(m), list(r), parameters, derived, steps, c1, c2, guards,
                      next_state, float(offset), tuple(hold), heading)


@dataclass(frozen=True)
class HeadingDesign:
    """The heading loop on the differential wheel mode delta = (phi_right - phi_left)/2 (rad).

    The mode's linearisation at the trim, projected on e = d q / d delta (-1 on the left wheel,
    +1 on the right): m delta'' = k delta + c delta' + b turn, with turn the command added to
    the right wheel and taken from the left (the robot's input unit). kp, kd (input units per
    rad, per rad/s) make the closed loop m s^2 + D s + K (D = b kd - c, K = b kp - k) critically
    damped with both poles at -bandwidth (rad/s), or, where the motors' back-EMF already damps
    the mode more (-c > 2 m bandwidth), keep that damping (kd = 0) and put the slower pole at
    -bandwidth: the loop does not feed the wheels' noisy rate back to undo the motor's damping.
    """
    inertia: float      # m: e^T M e (kg m^2 per rad^2 of delta)
    stiffness: float    # k: e^T d(Q - G)/dq e
    damping: float      # c: e^T dQ/dq' e (back-EMF makes it negative)
    gain: float         # b: e^T B U [-1, 1]^T (generalised force per unit of turn)
    bandwidth: float
    kp: float
    kd: float


def heading_design(model: Model, period: float, compensation=None) -> HeadingDesign:
    """:class:`HeadingDesign` of a robot with a differential mode, for a control ``period`` (s):
    the double pole at min(HEADING_BANDWIDTH, HEADING_MAX_STEP / period). compensation: (the
    differential part (ff_right - ff_left)/2 of the law's other wheel terms, the MEASUREMENT
    symbols it reads), folded into the mode's stiffness and damping. The projection
    neglects the mode's coupling to pitch and position, which a left-right symmetric robot
    does not have (analysis reports the closed loop's differential poles on the full state)."""
    spec, st = model.spec, model.spec.structure
    q0, u0 = model.rest_point()
    at = {**{spec.symbols[k]: v for k, v in spec.parameter_values.items()},
          **dict(zip(spec.q, q0)), **{s: 0 for s in spec.qd}, **dict(zip(spec.u, u0))}
    e = sp.zeros(st.n, 1)
    e[st.left], e[st.right] = -1, 1
    Q, G = model.generalized_forces, model.gravity_vector
    value = lambda expr: float(sp.N((e.T * expr * e)[0].subs(at)))
    inertia = value(model.mass_matrix)
    stiffness = value((Q - G).jacobian(spec.q))
    damping = value(Q.jacobian(spec.qd))
    U = sp.Matrix(st.input_map) * sp.Matrix([-1, 1])
    gain = float(sp.N((e.T * Q.jacobian(spec.u) * U)[0].subs(at)))
    if compensation is not None and compensation[0] != 0:
        expr, (phi_l, phi_r, phi_l_dot, phi_r_dot, pitch, pitch_rate) = compensation
        d, d_dot = sp.symbols("delta delta_dot", real=True)
        along = expr.subs({phi_l: -d, phi_r: d, phi_l_dot: -d_dot, phi_r_dot: d_dot,
                           pitch: q0[st.pitch], pitch_rate: 0})
        along = along.subs(at)              # the nominal parameters
        rest = {x: 0 for x in along.free_symbols}      # delta, its rate and the reference at 0
        stiffness += gain * float(sp.N(sp.diff(along, d).subs(rest)))
        damping += gain * float(sp.N(sp.diff(along, d_dot).subs(rest)))
    if not (inertia > 0 and gain != 0):
        raise SpecError(spec.path, "generalized_forces.inputs",
                        f"the wheels' differential mode has inertia {inertia:g} and input gain "
                        f"{gain:g}: no heading loop can hold it")
    w = min(HEADING_BANDWIDTH, HEADING_MAX_STEP / period)
    D = max(2 * inertia * w, -damping)
    kp = (D * w - inertia * w * w + stiffness) / gain
    kd = (D + damping) / gain
    return HeadingDesign(inertia, stiffness, damping, gain, w, kp, kd)


def _speed_limited(let, side, command, speed, limit):
    """The wheel command with the robot's wheel-speed limit (rad/s, against the body: the motor's
    speed; RobotSpec.wheel_speed_limit): at or past it, no command that drives the wheel faster
    the same way (the law's own command otherwise). ``command`` itself without a limit."""
    if limit is None:
        return command
    top = exact(limit)
    return let(f"command_{side}_speed", sp.Piecewise((sp.Min(command, 0), speed >= top),
                                                     (sp.Max(command, 0), speed <= -top),
                                                     (command, True)))


def _compensation(model: Model, m, r):
    """ANPD's model terms J q''_d + F q'_d + G (eq. 24) mapped onto the robot's inputs.

    q_d puts the wheel coordinates at x_ref / R and the pitch at pitch_ref; the pitch reference
    is held between samples, so its rate and acceleration are taken as zero. The torque vector
    is mapped onto the inputs with the pseudo-inverse of the input matrix B (least squares: with
    tau = [Ml, Mr, 0] the pitch row, which no motor drives, drops out). Returns one term per
    input: a robot with one common input gets the same term on both wheels (their mean is it).
    A mean-wheel robot reads its wheel coordinate as (phi_left + phi_right) / 2.
    """
    spec = model.spec
    if model.input_matrix is None:
        raise SpecError(spec.path, "generalized_forces.inputs",
                        "ANPD's model compensation needs inputs that enter linearly")
    R = spec.wheel_radius_in(spec.p)
    phi_l, phi_r, phi_l_dot, phi_r_dot, pitch, pitch_rate = m
    x_ref, v_ref, a_ref = r
    st = spec.structure
    q_read, qd_read = [0] * st.n, [0] * st.n
    if st.has_differential:
        q_read[st.left], q_read[st.right] = phi_l, phi_r
        qd_read[st.left], qd_read[st.right] = phi_l_dot, phi_r_dot
    else:
        q_read[st.left] = (phi_l + phi_r) / 2
        qd_read[st.left] = (phi_l_dot + phi_r_dot) / 2
    q_read[st.pitch], qd_read[st.pitch] = pitch, pitch_rate
    measured = dict(zip(spec.q, q_read)) | dict(zip(spec.qd, qd_read))
    qd_des, qdd_des = sp.zeros(st.n, 1), sp.zeros(st.n, 1)
    for slot in {st.left, st.right}:
        qd_des[slot], qdd_des[slot] = v_ref / R, a_ref / R
    tau = model.mass_matrix * qdd_des + model.coriolis_matrix * qd_des + model.gravity_vector
    drift = model.generalized_forces.subs({u: 0 for u in spec.u})
    B = model.input_matrix
    gram = B.T * B
    # (B^T B)^-1 B^T when B has full column rank; else (two inputs on a planar robot act
    # through their sum) the Moore-Penrose inverse, the least-squares split with least norm.
    pinv = gram.inv() * B.T if sp.simplify(gram.det()) != 0 else B.pinv()
    ff = (pinv * (tau - drift)).subs(measured)
    # simplify takes seconds on the paper robot: the result is cached on disk by its input.
    return cache.remember("expressions", ["compensation", sp.__version__, sp.srepr(ff)],
                          lambda: [sp.simplify(f) for f in ff])
