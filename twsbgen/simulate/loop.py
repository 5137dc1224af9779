"""A control law closed around the plant: :class:`ClosedLoop`, compiled once, run on many scenarios.

One control period is one CasADi function: measure (with noise), run the law, apply the guards
(fall cut-off, torque clamp), then integrate the plant with fixed-step RK4 substeps while the
command is held. ``mapaccum`` chains the periods into a whole run; a batch of runs (a GA
generation, a robustness chunk) is one call of the vectorised batch kernel printed from the same
period function (twsbgen.batch_kernel, W runs per SIMD instruction, on threads), or of CasADi's
``map`` when there is no C compiler. A loop's image (its period function's serialisation) is
cached, so a second simulate builds no SymPy (:meth:`ClosedLoop.load`). What a scenario puts
into a run is twsbgen.simulate.scenario's; a run's figures and verdict are
twsbgen.simulate.metrics' and twsbgen.simulate.verdicts'.
"""

from __future__ import annotations

from dataclasses import replace
from functools import cached_property
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .. import cache
from ..errors import TwsbError
from ..result import Result
from ..spec import ControllerSpec, RobotSpec, for_robot, with_expressions
from .ground import grounded
from .metrics import (PERTURBATION, metrics, metrics_and_squares, objectives, ranking_metrics, reproducible_digits,
                      upright_samples)
from .scenario import (Scenario, disturbance_channel, disturbance_input, measurement_noise,
                       pulse_amplitude, pulse_at, pulse_label, reference_of, require_runs,
                       scenario_steps)
from .verdicts import LIMIT_CYCLE_FLOOR, limit_cycle_floor, transient_end

if TYPE_CHECKING:       # SymPy-built; imported where a loop is built, not where one is loaded
    from ..controllers import ControlLaw
    from ..model import Model
    from ..numeric import NumericModel

__all__ = ["ClosedLoop", "IMAGE_SOURCES"]

#: the modules whose code builds a loop's period function (this one, the law, the model and
#: how a description is read): a loop image's cache key holds their source
IMAGE_SOURCES = tuple(f"twsbgen.{m}" for m in (
    "simulate.loop", "controllers", "numeric", "model", "spec.files", "spec.expressions",
    "spec.robot", "spec.controller"))

class ClosedLoop:
    """A control law closed around the plant, compiled once and run on many scenarios.

    Parameters
    ----------
    model : Model
    controller : ControllerSpec
        law, gains, limits, control period and integration step.
    compile : bool
        JIT-compile the per-period function with the system C compiler (worth it for batches).
    measurement_delay, actuation_delay : int
        Whole control periods between sampling and the law, and between the law and the motors.
    """

    def __init__(self, model: Model, controller: ControllerSpec, compile: bool = False,
                 measurement_delay: int = 0, actuation_delay: int = 0):
        from ..controllers import build_law
        from ..numeric import NumericModel
        self.model = model
        self.law = build_law(model, controller)
        self.numeric = NumericModel(model)
        self._setup(model.spec, controller, compile, measurement_delay, actuation_delay)
        self._bind([s.name for s in self.law.parameter_symbols], self.law.parameter_values)

    def with_delays(self, measurement_delay: int = 0, actuation_delay: int = 0) -> "ClosedLoop":
        """This closed loop with other delays (whole control periods): the same model,
        controller, law and numeric model, not built again (the law's SymPy work is done once
        for a campaign's delay variants); its own period function and compiled code."""
        other = type(self).__new__(type(self))
        other.model, other.law, other.numeric = self.model, self.law, self.numeric
        other._setup(self.spec, self.controller, self.compile, measurement_delay, actuation_delay)
        other._bind(self.control_names, self._parameter_values)
        return other

    def _setup(self, spec, controller, compile, measurement_delay, actuation_delay):
        if min(measurement_delay, actuation_delay) < 0:
            raise TwsbError("delays must be whole numbers of control periods >= 0")
        self.measurement_delay, self.actuation_delay = int(measurement_delay), int(actuation_delay)
        self.spec: RobotSpec = spec
        # bound to the robot: torque_limit is the input limit the law clamps at (for_robot), so
        # everything that reads the loop's limits (runs, pulse bounds, the bound) reads that one
        self.controller = for_robot(controller, spec)
        self.compile = compile
        self.substeps = controller.substeps
        self.dt = controller.integration_step
        self.structure = spec.structure
        self.slots = list(self.structure.slots)
        # x = [q, q'] (2n), xi (k), p (the description's parameters, SI): as NumericModel's
        self.n, self.k = len(spec.coordinates), len(spec.disturbances)
        self.p0 = np.array([p.value for p in spec.parameters], dtype=float)

    def _bind(self, control_names, parameter_values):
        self.control_names = list(control_names)
        self._parameter_values = list(parameter_values)

    # -- a loop loaded from its image: the model, law and numeric model on first use -------

    @cached_property
    def model(self) -> Model:
        """The derived model. A loop :meth:`load` ed from its image derives it (from the model
        cache, with SymPy) only when something asks for it."""
        from ..model import derive
        return derive(with_expressions(self.spec))

    @cached_property
    def law(self) -> ControlLaw:
        from ..controllers import build_law
        return build_law(self.model, self.controller)

    @cached_property
    def pitch_trim(self) -> float:
        """The pitch (rad) the robot rests at and the law regulates about (model.Trim; 0 for a
        robot balanced upright): the angle error of a run's metrics is measured from it."""
        return self.law.trim_pitch

    @cached_property
    def numeric(self) -> NumericModel:
        from ..numeric import NumericModel
        return NumericModel(self.model)

    @classmethod
    def load(cls, spec: RobotSpec, controller: ControllerSpec) -> "ClosedLoop":
        """The closed loop of ``controller`` on ``spec`` (a load_robot or robot_summary), from its
        image in the cache when one was stored for this robot content, law and exponents,
        control and integration steps and code: then without SymPy (no model, no law is built;
        :attr:`model` and :attr:`law` are built on first use), with the period function read
        back from its CasADi serialisation, so it runs the same operations and gives the same
        bits as the loop built anew (tests/test_loop_image.py). Otherwise
        ``ClosedLoop(derive(spec), controller)``, whose image is then stored."""
        bound = for_robot(controller, spec)      # its refusals, on either path
        name = cls._image_key(spec, controller)
        image = cache.read_value("loops", name)
        if image is not None:
            try:
                return cls._from_image(spec, controller, bound, image)
            except Exception:   # an image this version cannot use: build the loop again
                pass
        from ..model import derive
        loop = cls(derive(with_expressions(spec)), controller)
        try:
            slot = loop.model.pitch_disturbance
        except TwsbError:
            slot = None
        cache.write_value("loops", name, {
            "period": loop.period_graph.serialize(), "control_names": loop.control_names,
            "pitch_disturbance": slot, "law_states": loop.law_states,
            "pitch_trim": loop.pitch_trim})
        return loop

    @classmethod
    def _from_image(cls, spec, controller, bound, image):
        loop = cls.__new__(cls)
        loop._setup(spec, controller, False, 0, 0)
        period = ca.Function.deserialize(image["period"])
        names = image["control_names"]
        if period.size1_in(4) != len(names):
            raise ValueError("the image's parameters do not match its period function")
        values, robot = bound.param_values(), spec.parameter_values
        loop._bind(names, [values[n] if n in values else robot[n] for n in names])
        loop.__dict__["period_graph"] = period
        loop.__dict__["law_states"] = int(image["law_states"])
        loop.__dict__["pitch_trim"] = float(image["pitch_trim"])
        if image["pitch_disturbance"] is not None:
            loop.__dict__["disturbance_slot"] = image["pitch_disturbance"]
        return loop

    @classmethod
    def _image_key(cls, spec, controller):
        """What a loop's image depends on: the robot's bytes; the law and what the period
        function bakes in (exponents, substeps and their step); the versions; the source of the
        modules that build it (IMAGE_SOURCES, the law's module and its base: a changed twsbgen
        never reads an older image)."""
        from ..version import __version__
        if cls is not ClosedLoop:
            raise TwsbError(f"{cls.__name__} has no image: build it")
        from ..laws import LAWS
        sources = cache.sources(*IMAGE_SOURCES, "twsbgen.laws.base",
                                LAWS[controller.law].term.__module__)
        # the period too: a law's state update may bake it in (PID's integral, T e1)
        return cache.key("loop", spec.digest, __version__,   # cache.key adds CasADi's and SymPy's
                         controller.law, repr(float(controller.c1)), repr(float(controller.c2)),
                         repr(float(controller.period)),
                         controller.substeps, repr(float(controller.integration_step)), *sources)

    def __repr__(self):
        c = self.controller
        delays = (f", delays {self.measurement_delay}/{self.actuation_delay} periods"
                  if self.measurement_delay or self.actuation_delay else "")
        return (f"ClosedLoop('{self.spec.name}', {c.law.upper()}, period {c.period:g} s, "
                f"{self.substeps} RK4 substep(s) of {self.dt:g} s"
                f"{', compiled' if self.compile else ''}{delays})")

    # -- the per-period function ---------------------------------------------------------

    @cached_property
    def period_function(self) -> ca.Function:
        """:attr:`period_graph`, JIT-compiled when compile=True."""
        from ..numeric import jit
        f = self.period_graph
        return jit(f) if self.compile else f

    @cached_property
    def period_graph(self) -> ca.Function:
        """(carry, reference, xi, noise, control parameters, plant parameters) -> (carry+, y).

        carry = [x (2n), fallen, the last measurement_delay measurements (6 each, oldest first),
        the last actuation_delay commands (2 each, oldest first), the law's own state
        (law_states entries)];
        reference = [position, velocity, acceleration];
        xi = disturbance at each substep (k * substeps); noise added to the 6 measurements;
        y = [position, pitch, pitch_ref, torque_left, torque_right, fallen] at the period's start,
        with the torques as applied to the motors.
        """
        nm, law = self.numeric, self.law
        n = nm.n
        dm, da = self.measurement_delay, self.actuation_delay
        carry = ca.SX.sym("carry", 2 * n + 1 + 6 * dm + 2 * da + self.law_states)
        ref = ca.SX.sym("ref", 3)
        xi = ca.SX.sym("xi", nm.k * self.substeps)
        noise = ca.SX.sym("noise", 6)
        cp = ca.SX.sym("cp", len(law.parameters))
        p = ca.SX.sym("p", len(nm.p0))
        x, fallen = carry[:2 * n], carry[2 * n]
        measured = [x[i] for i in self.structure.measurement_indices]
        sampled = ca.vertcat(*[measured[i] + noise[i] for i in range(6)])
        mbuf = carry[2 * n + 1:2 * n + 1 + 6 * dm]
        cbuf = carry[2 * n + 1 + 6 * dm:2 * n + 1 + 6 * dm + 2 * da]
        state = carry[2 * n + 1 + 6 * dm + 2 * da:]
        if dm:  # the law sees the sample taken dm periods ago
            measured, mbuf = mbuf[:6], ca.vertcat(mbuf[6:], sampled)
        else:
            measured = sampled
        measured = [measured[i] for i in range(6)]
        u, pitch_ref, cut, state = self.guarded_law(measured, ref, cp, fallen, state)
        if da:  # the motors get the command computed da periods ago
            u, cbuf = cbuf[:2], ca.vertcat(cbuf[2:], u)
        step = nm.rk4
        xk = x
        plant_u = self._plant_inputs(u)
        for s in range(self.substeps):
            xk = step(xk, plant_u, xi[s * nm.k:(s + 1) * nm.k], p, self.dt)
        y = ca.vertcat(self._position(x, p), x[self.structure.pitch], pitch_ref, u[0], u[1], cut)
        # cse merges the repeated nodes SymPy's expressions give (cos(alpha) 4 times per
        # dynamics call, parameter products per stage): the same values, 40% fewer operations.
        return ca.Function("period", [carry, ref, xi, noise, cp, p],
                           ca.cse([ca.vertcat(xk, cut, mbuf, cbuf, state), y]),
                           ["carry", "ref", "xi", "noise", "cp", "p"], ["carry_next", "y"])

    def guarded_law(self, measured, ref, cp, fallen, state):
        """One sample of the law and its Guards, SX: (u = [torque_left, torque_right] as the
        motors get them, pitch_ref, cut (the fall latch after this sample), the next law state).

        measured: the 6 measurements; ref: [position, velocity, acceleration]; cp: the control
        parameters; fallen: the latch before this sample; state: the law's carry entries. The
        Guards as the C and the Python reference print them: a non-finite sample or torque
        gives zero torque; a fall latches the cut; the torques are clamped. Shared by the period
        function and the python-control law (twsbgen.simulate.iosys)."""
        law = self.law
        held = state
        torque_left, torque_right, pitch_ref, state = self.law_outputs(measured, ref, cp, state)
        fall, limit = law.guards_casadi(measured, [cp[i] for i in range(cp.numel())])
        finite_in = _all_finite(measured + [ref[i] for i in range(3)])
        cut = ca.fmax(fallen, ca.logic_and(finite_in, fall))
        finite_out = _all_finite([torque_left, torque_right])

        off = ca.logic_or(cut, ca.logic_not(ca.logic_and(finite_in, finite_out)))

        def guard(torque):
            clamped = ca.fmin(ca.fmax(torque, -limit), limit)
            return ca.if_else(off, 0, clamped)
        u = ca.vertcat(guard(torque_left), guard(torque_right))
        if self.law_states and self.state_holds_when_off:   # as the C: stored when the law ran
            state = ca.if_else(off, held, state)
        return u, pitch_ref, cut, state

    @cached_property
    def law_states(self) -> int:
        """Entries of the carry that belong to the law itself (its ControlLaw.state: PID's
        integral; none for PD, NPD, ANPD). A subclass with a law of its own sets it."""
        return len(self.law.state)

    #: the law's state keeps its value in a period whose torques the guards switch off, as the
    #: C and the Python reference store it only when the law ran (the LQR of analysis does not)
    state_holds_when_off = True

    def law_outputs(self, measured, ref, cp, state):
        """The law on one sample: (torque_left, torque_right, pitch_ref, next law state), SX.

        measured: the 6 measurements (C struct order); ref: [position, velocity, acceleration];
        cp: the control parameter vector; state: the law's carry entries (law_states of them).
        The guards (fall cut-off, clamp), delays and plant are the caller's.
        """
        law = self.law
        out = law.to_casadi(measured, [ref[i] for i in range(3)],
                            [cp[i] for i in range(cp.numel())],
                            state=[state[i] for i in range(self.law_states)])
        if self.law_states:
            state = ca.vertcat(*law.next_state(out))
        return out["torque_left"], out["torque_right"], out["pitch_ref"], state

    @property
    def command_unit(self) -> str:
        """The unit of the wheel commands: the robot's first input's, else N m."""
        return self.spec.command_unit

    def _plant_inputs(self, u):
        """The robot's inputs from the two guarded wheel commands (Structure.input_map)."""
        if self.structure.inputs == 2:
            return u
        return (u[0] + u[1]) / 2

    def _position(self, x, p):
        R = self.model.spec.wheel_radius_in(p)
        il, ir, _ = self.slots
        return R * (x[il] + x[ir]) / 2

    def run_function(self, steps: int) -> ca.Function:
        """The whole run of ``steps`` periods: (carry0, ref 3xN, xi, noise 6xN, cp, p) -> y 6xN.

        cp and p are single columns, the same for every period (repeated inside). With
        compile=True the whole run, the loop over the periods included, is JIT-compiled into one
        C function, so no period pays a call through CasADi's virtual machine. Cached per steps.
        """
        cache = self.__dict__.setdefault("_run_functions", {})
        if steps not in cache:
            f = self.period_graph
            accum = f.mapaccum("periods", steps)
            args = [ca.MX.sym(name, f.size1_in(i), 1 if name in ("carry", "cp", "p") else steps)
                    for i, name in enumerate(f.name_in())]
            carry, ref, xi, noise, cp, p = args
            _, y = accum(carry, ref, xi, noise, ca.repmat(cp, 1, steps), ca.repmat(p, 1, steps))
            run = ca.Function("run", args, [y], f.name_in(), ["y"])
            if self.compile:
                from ..numeric import jit
                run = jit(run)
            cache[steps] = run
        return cache[steps]

    def batch_call(self, steps: int, count: int, threads: int, inputs, kernel: bool = True):
        """``count`` runs of ``steps`` periods on ``threads`` threads, called on ``inputs`` =
        (carry0, ref, xi, noise, cp, p) as numpy arrays: each either one run's columns (shared
        by all runs) or ``count`` runs side by side. Returns y (6 x steps*count).

        With compile=True (and ``kernel``) the runs go through twsbgen.batch_kernel: the period
        function printed as vectorised C, W runs per SIMD instruction, the periods looped in C,
        blocks of runs on ``threads`` threads. It equals the CasADi path to about 1e-15 relative
        (its own vector sin and cos are within 1 ulp of libm's, and a shared divisor is inverted
        once; chaotic runs drift further) and gives
        the same bits for any thread count. Otherwise, or when the kernel cannot be built (no C
        compiler), run_function(steps) mapped over the runs by CasADi: the mapped function is
        cached per input shapes and called through a CasADi FunctionBuffer (numpy in and out,
        no conversion to DM), one buffer per thread.
        """
        return self.start_batch_call(steps, count, threads, inputs, kernel, eager=False)()

    def start_batch_call(self, steps: int, count: int, threads: int, inputs, kernel: bool = True,
                         eager: bool = True):
        """:meth:`batch_call` begun: a function that returns its y. With the kernel the runs
        start on ``threads - 1`` helper threads now (BatchKernel.start) and the calling thread
        is free until it calls the function; CasADi's map runs them here, at once."""
        inputs = [np.asarray(a, float).reshape(a.shape[0], -1) if np.ndim(a) == 2
                  else np.asarray(a, float).reshape(-1, 1) for a in inputs]
        if kernel and self.batch_kernel() is not None:
            return self._batch_kernel.start(steps, count, threads, inputs, eager)
        y = self._mapped(steps, count, threads, inputs)
        return lambda: y

    def _mapped(self, steps, count, threads, inputs):
        key = (steps, count, threads, tuple(a.shape for a in inputs))
        cache = self.__dict__.setdefault("_batch_functions", {})
        if key not in cache:
            run = self.run_function(steps)
            mapped = run.map(count, "thread", threads) if threads > 1 else run.map(count)
            args = [ca.MX.sym(name, *a.shape) for name, a in zip(run.name_in(), inputs)]
            from ..numeric import BufferedFunction
            cache[key] = BufferedFunction(ca.Function("batch", args, [mapped(*args)], run.name_in(), ["y"]))
        return cache[key](*inputs)[0]

    def batch_kernel(self):
        """The vectorised kernel :meth:`batch_call` runs (twsbgen.batch_kernel, built once), or
        None: not compiled, or no kernel on this machine (CasADi's map then runs the batches)."""
        if "_batch_kernel" not in self.__dict__:
            from .. import batch_kernel
            self.__dict__["_batch_kernel"] = (batch_kernel.build(self.period_graph)
                                              if self.compile else None)
        return self._batch_kernel

    # -- scenario inputs -----------------------------------------------------------------

    #: scenarios whose inputs :meth:`inputs` keeps (the GA runs the same two every generation)
    INPUTS_KEPT = 8

    def inputs(self, scenario: Scenario):
        """Time grid and the per-period inputs of ``scenario``: t, ref (3xN), xi, noise (6xN).

        Computed once per scenario (the last INPUTS_KEPT of them are kept: the reference's
        bisection and the pulse cost more than the copies) and returned as fresh copies."""
        kept = self.__dict__.setdefault("_inputs", {})
        inputs = kept.get(scenario)
        if inputs is None:      # (pop with defaults: safe if threads share the loop)
            inputs = self._scenario_inputs(scenario)
            if len(kept) >= self.INPUTS_KEPT:
                kept.pop(next(iter(kept), None), None)
            kept[scenario] = inputs
        return tuple(a.copy() for a in inputs)

    def _scenario_inputs(self, scenario: Scenario):
        scenario.validate()
        c = self.controller
        steps = scenario_steps(scenario, c.period)
        self.require_size(steps)
        t = np.arange(steps) * c.period
        ref = reference_of(scenario, t)
        xi = disturbance_input(scenario, t, self.substeps, self.dt, self.k,
                               lambda times: self.pulse(scenario, times),
                               lambda: self.channel(scenario))
        return t, ref, xi, measurement_noise(scenario, steps)

    def require_size(self, steps: int, runs: int = 1):
        """Refuse a run (or a batch of ``runs``) of ``steps`` periods (:func:`require_runs`)."""
        require_runs(self.spec, self.controller, steps, runs)

    def pulse(self, scenario: Scenario, t):
        """Case 2's disturbance at times ``t`` (s) on this robot (twsbgen.simulate.scenario.pulse_at)."""
        return pulse_at(scenario, t, self.pulse_amplitude(scenario))

    def pulse_amplitude(self, scenario: Scenario) -> float:
        """Case 2's pulse amplitude on this robot, in the disturbance input's unit
        (twsbgen.simulate.scenario.pulse_amplitude)."""
        return pulse_amplitude(scenario, self._pitch_gravity)

    def _pitch_gravity(self, angle: float) -> float:
        """|G_pitch| (the gravity torque on the pitch) at a lean of ``angle`` rad, from the model."""
        spec = self.model.spec
        at = {spec.q[self.slots[2]]: angle}
        at.update({spec.symbols[p.name]: p.value for p in spec.parameters})
        return abs(float(self.model.gravity_vector[self.slots[2]].subs(at)))

    def pulse_label(self, scenario: Scenario) -> str:
        """Case 2's pulse in words, its reading and amplitude with the input's unit."""
        d = self.spec.disturbances[self.channel(scenario)]
        return pulse_label(scenario, d, self.pulse_amplitude(scenario))

    def channel(self, scenario: Scenario) -> int:
        """Index in xi of the disturbance ``scenario`` acts on (its disturbance_channel, or the
        one on the pitch)."""
        return disturbance_channel(scenario, self.spec, lambda: self.disturbance_slot)

    @cached_property
    def disturbance_slot(self) -> int:
        """Index in xi of the disturbance that acts on the pitch (Case 2's pulse goes there)."""
        return self.model.pitch_disturbance

    def initial_carry(self, scenario: Scenario):
        """[x0, not fallen, delayed measurements of x0, zero delayed commands, zero law state];
        x0 at rest, its pitch the scenario's initial_tilt from the trim (0 upright)."""
        n = self.n
        x0 = np.zeros(2 * n)
        x0[self.slots[2]] = self.pitch_trim + scenario.initial_tilt if self.pitch_trim else scenario.initial_tilt
        sample = x0[list(self.structure.measurement_indices)]
        return np.concatenate([x0, [0.0], np.tile(sample, self.measurement_delay),
                               np.zeros(2 * self.actuation_delay), np.zeros(self.law_states)])

    def control_parameters(self, **overrides):
        """The law's parameter vector, with named entries (e.g. kp1=...) replaced."""
        values = dict(zip(self.control_names, self._parameter_values))
        for key, value in overrides.items():
            if key not in values:
                raise TwsbError(f"unknown control parameter '{key}'")
            values[key] = value
        return np.array([values[k] for k in self.control_names], dtype=float)

    # -- running -------------------------------------------------------------------------

    def simulate(self, scenario: Scenario = Scenario(), cp=None, p=None) -> Result:
        """One run of ``scenario``; cp and p default to the controller's and robot's values."""
        t, ref, xi, noise = self.inputs(scenario)
        cp = self.control_parameters() if cp is None else np.asarray(cp, float)
        p = self.p0 if p is None else np.asarray(p, float)
        y = np.asarray(self.run_function(len(t))(self.initial_carry(scenario), ref, xi, noise, cp, p))
        return self.result(t, ref, xi, y, limit_cycle_floor(scenario), self._recorded(scenario))

    def simulate_reproducible(self, scenario: Scenario = Scenario()) -> Result:
        """:meth:`simulate`, with metrics["reproducible_digits"] (:meth:`reproduced_digits`)."""
        run = self.simulate(scenario)
        run.metrics["reproducible_digits"] = self.reproduced_digits(scenario, run.metrics)
        return run

    def reproduced_digits(self, scenario: Scenario, m) -> dict:
        """{figure: the significant digits (0 to 4) of metrics ``m`` of a run of ``scenario``
        that survive when it is made again from an initial pitch PERTURBATION rad away}
        (simulate.metrics.reproducible_digits; a chaotic run keeps few). One more run."""
        again = self.simulate(replace(scenario, initial_tilt=scenario.initial_tilt + PERTURBATION))
        return reproducible_digits(m, again.metrics)

    def _recorded(self, scenario):
        """The disturbance slot a Result records for ``scenario``."""
        return self.channel(scenario) if scenario.case == "2" else None

    def result(self, t, ref, xi, y, floor=LIMIT_CYCLE_FLOOR, slot=None) -> Result:
        """A Result with its metrics from a run's inputs (t, ref, xi as :meth:`inputs` gives
        them) and outputs y (6 x N, as :meth:`run_function` returns), the body stopped where it
        touches the ground (twsbgen.simulate.ground); floor: the smallest peak-to-peak pitch
        swing (rad) called a limit cycle (:func:`limit_cycle_floor`)."""
        c = self.controller
        y = grounded(y, self.ground)
        disturbance = self._disturbance(xi, slot, len(t))
        res = Result(t=t, x=y[0], x_ref=ref[0], pitch=y[1], pitch_ref=y[2], torque_left=y[3],
                     torque_right=y[4], disturbance=disturbance, fallen=y[5] > 0.5,
                     period=c.period, fall_limit=c.fall_limit, law=c.law,
                     command_unit=self.command_unit, command_limit=c.torque_limit,
                     pitch_ref_limit=c.pitch_ref_limit)
        res.metrics = metrics(t, res.x, res.x_ref, res.pitch, res.torque_left, res.torque_right,
                              c.period, c.fall_limit, transient_end(t, ref, disturbance), floor,
                              self.ground, self.pitch_trim)
        return res

    @property
    def ground(self) -> float:
        """|pitch| (rad) where the body touches the ground (RobotSpec.ground_pitch): a run
        stops there."""
        return self.spec.ground_pitch

    def _disturbance(self, xi, slot, N):
        """The disturbance a run records (N samples): the first substep of each period in the
        recorded slot (``slot``, or the pitch disturbance), zeros when nothing acts."""
        k = self.k
        if not (k and xi.any()):
            return np.zeros(N)
        return xi[self.disturbance_slot if slot is None else slot::k][0]

    def batch(self, scenario: Scenario, cp_sets=None, p_sets=None, threads: int = 2,
              trajectories: bool = False, noise_sets=None, xi_scales=None, kernel: bool = True,
              signals: bool = False):
        """Run ``scenario`` for many control-parameter sets (rows of cp_sets) and/or plant
        parameter sets (rows of p_sets) in one call of :meth:`batch_call` (the vectorised kernel
        when compiled, unless ``kernel`` is False), on ``threads`` threads.

        noise_sets (B x 6 x N) replaces the scenario's measurement noise run by run;
        xi_scales (B) scales its disturbance run by run. Returns a dict of metric arrays (keys as
        in :func:`metrics`, nested keys joined with '.', e.g. 'position.mse'), plus 'objective'
        (sum of squared errors); with trajectories=True also the list of Results; with
        signals=True also 'signals': {"t" (N,), "x", "pitch" (B x N, as integrated: a fallen
        run is not stopped at the ground), "x_ref" (N,)}, without a Result per run.
        """
        return self.start_batch(scenario, cp_sets, p_sets, threads, trajectories, noise_sets,
                                xi_scales, kernel, signals, eager=False)()

    def start_batch(self, scenario: Scenario, cp_sets=None, p_sets=None, threads: int = 2,
                    trajectories: bool = False, noise_sets=None, xi_scales=None,
                    kernel: bool = True, signals: bool = False, eager: bool = True,
                    ranking: bool = False):
        """:meth:`batch` begun (:meth:`start_batch_call`): a function that waits for the runs
        and returns batch's dict. The calling thread may do other work between the two.
        ``ranking``: the dict holds only what tune ranks a run by (:func:`ranking_metrics`:
        objective, fallen, fall_time, and the verdict as the booleans fell and limit_cycle), and
        the function takes ranking_metrics' ``cycles``: the runs whose limit-cycle test is run."""
        t, ref, xi, noise = self.inputs(scenario)
        cp_sets = np.atleast_2d(self.control_parameters() if cp_sets is None else cp_sets)
        p_sets = np.atleast_2d(self.p0 if p_sets is None else p_sets)
        count = max(len(cp_sets), len(p_sets),
                    len(noise_sets) if noise_sets is not None else 1,
                    len(xi_scales) if xi_scales is not None else 1)
        for rows in (cp_sets, p_sets, noise_sets, xi_scales):
            if rows is not None and len(rows) not in (1, count):
                raise TwsbError("the per-run inputs of a batch must have the same number of rows, or one")
        steps = len(t)
        self.require_size(steps, count)
        # Per-run inputs are laid side by side (N columns each), as batch_call takes them.
        noise_in = noise if noise_sets is None else np.hstack(
            [np.asarray(n, float).reshape(6, steps) for n in np.broadcast_to(noise_sets, (count, 6, steps))])
        xis = [xi] * count if xi_scales is None else [xi * s for s in np.broadcast_to(xi_scales, (count,))]
        xi_in = xi if xi_scales is None else np.hstack(xis)
        runs = self.start_batch_call(steps, count, threads, (self.initial_carry(scenario), ref,
                                                             xi_in, noise_in, cp_sets.T, p_sets.T),
                                     kernel, eager)
        return lambda cycles=True: self._batch_out(runs(), scenario, t, ref, xis, count,
                                                   trajectories, signals, ranking, cycles)

    def start_rankings(self, scenarios, cp_sets, threads: int = 2):
        """:meth:`start_batch` with ``ranking`` for each of ``scenarios`` on the gain sets cp_sets,
        their runs through the kernel together where it runs and the horizons are equal: a block's
        lanes take runs of two scenarios where one's do not fill it (Table 1's GA: 5 blocks a
        generation, not 6), each run with its own batch's bits. One function per scenario, as
        start_batch's; one kernel call per scenario, cut at its last run's block, so a
        scenario's figures are made while the next ones run."""
        cp_sets = np.atleast_2d(cp_sets)
        grouped = self._grouped_inputs(tuple(scenarios))
        if grouped is None or self.batch_kernel() is None:
            return [self.start_batch(s, cp_sets, threads=threads, ranking=True) for s in scenarios]
        feeds, groups = grouped
        steps, n, m = len(feeds[0][0]), len(cp_sets), len(scenarios)
        self.require_size(steps, n * m)
        kernel, inputs = self._batch_kernel, groups + [cp_sets.T, np.reshape(self.p0, (-1, 1))]
        scenario_of, row = np.repeat(np.arange(m), n), np.tile(np.arange(n), m)
        cuts = [0] + sorted({min(-(-(k + 1) * n // kernel.lanes) * kernel.lanes, m * n) for k in range(m)})
        calls = [kernel.start(steps, b - a, threads, inputs,
                              picks=[scenario_of[a:b]] * 4 + [row[a:b], None])
                 for a, b in zip(cuts, cuts[1:])]
        done = []       # the ended calls' y, as (ny, runs, steps)

        def out(k, cycles=True):
            while len(done) < len(calls) and cuts[len(done)] < (k + 1) * n:
                done.append(calls[len(done)]().reshape(kernel.out_rows[1], -1, steps))
            pieces = [y[:, max(k * n - a, 0):(k + 1) * n - a]
                      for a, y in zip(cuts, done) if a < (k + 1) * n and a + y.shape[1] > k * n]
            t, ref, xi, _ = feeds[k]
            return self._batch_out(pieces[0] if len(pieces) == 1 else np.concatenate(pieces, axis=1),
                                   scenarios[k], t, ref, [xi] * n, n, False, False, True, cycles)
        return [lambda cycles=True, k=k: out(k, cycles) for k in range(m)]

    def _grouped_inputs(self, scenarios):
        """(each scenario's inputs, [carry0, ref, xi, noise] of all side by side), read-only,
        kept for the last scenarios (the GA's every generation); None for unequal horizons."""
        kept = self.__dict__.setdefault("_grouped", {})
        grouped = kept.get(scenarios)
        if grouped is None:
            feeds = [self.inputs(s) for s in scenarios]
            if len(scenarios) < 2 or len({len(f[0]) for f in feeds}) > 1:
                return None
            carries = np.column_stack([self.initial_carry(s) for s in scenarios])
            grouped = (feeds, [np.asfortranarray(a) for a in [carries] + [
                np.hstack([f[i] for f in feeds]) for i in (1, 2, 3)]])
            for a in [*grouped[1], *(a for f in feeds for a in f)]:
                a.flags.writeable = False
            kept.clear()
            kept[scenarios] = grouped
        return grouped

    def _batch_out(self, Y, scenario, t, ref, xis, count, trajectories, signals, ranking=False,
                   cycles=True):
        steps = len(t)
        floor = limit_cycle_floor(scenario)
        slot = self._recorded(scenario)
        out = self.runs_metrics(t, ref, xis, Y, floor, slot, ranking=ranking, cycles=cycles)
        if trajectories:
            out["results"] = [self.result(t, ref, xis[i], Y[:, i * steps:(i + 1) * steps], floor, slot)
                              for i in range(count)]
        if signals:
            Yr = np.asarray(Y).reshape(6, count, steps)
            out["signals"] = {"t": t, "x": Yr[0], "pitch": Yr[1], "x_ref": ref[0]}
        return out

    def runs_metrics(self, t, ref, xis, Y, floor=LIMIT_CYCLE_FLOOR, slot=None, kind="squared",
                     ranking=False, cycles=True):
        """The metrics :meth:`result` gives, of the len(xis) runs side by side in Y (6 x N*B, as
        :meth:`batch_call` returns them; xis: each run's disturbance input), computed over the
        runs at once (:func:`batch_metrics`, no Result objects), plus 'objective' of ``kind``;
        with ``ranking``, only :func:`ranking_metrics`' (the squared objective; its limit-cycle
        test on the runs ``cycles`` names: True all, False none, or a (B,) bool mask)."""
        c = self.controller
        B, N = len(xis), len(t)
        Yr = np.asarray(Y).reshape(6, B, N)
        # runs that share one disturbance input (no xi_scales) share its transient end
        ends = {}
        for xi in xis:
            if id(xi) not in ends:
                ends[id(xi)] = transient_end(t, ref, self._disturbance(xi, slot, N))
        quiet = np.array([ends[id(xi)] for xi in xis])
        # RUNS_BLOCK runs at a time: every figure is a run's own (row by row, the same bits in
        # any block), and a block's temporaries (0.5 MB each for 10 s runs) stay in the cache
        # and the allocator's reach; a campaign batch's (250 runs: 2 MB each) made the metrics
        # 1.5x slower
        parts = []
        for r in range(0, max(B, 1), self.RUNS_BLOCK):
            rows = slice(r, r + self.RUNS_BLOCK)
            if ranking:
                tested = cycles if np.ndim(cycles) == 0 else np.asarray(cycles, bool)[rows]
                parts.append(ranking_metrics(t, Yr[0, rows], ref[0], Yr[1, rows], c.fall_limit,
                                             quiet[rows], floor, self.ground, self.pitch_trim,
                                             tested))
                continue
            part, (position, angle) = metrics_and_squares(t, Yr[0, rows], ref[0], Yr[1, rows],
                                                          Yr[3, rows], Yr[4, rows], c.period,
                                                          c.fall_limit, quiet[rows], floor,
                                                          self.ground, self.pitch_trim)
            # the squared objective from the mse's sums (objectives' own, made once)
            part["objective"] = (position + angle if kind == "squared" else objectives(
                ref[0], Yr[0, rows], Yr[1, rows], kind, upright_samples(t, part["fall_time"]),
                self.pitch_trim))
            parts.append(part)
        return {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}

    #: runs per block of :meth:`runs_metrics`
    RUNS_BLOCK = 64


def _all_finite(values):
    """1 where every value is finite (|v| < inf is false for NaN and for +-inf), else 0."""
    out = 1
    for v in values:
        out = ca.logic_and(out, ca.fabs(v) < ca.inf)
    return out
