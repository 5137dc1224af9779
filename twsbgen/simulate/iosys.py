"""The robot and its law as python-control systems: :func:`plant` and :func:`controller`
(``twsbgen.plant``, ``twsbgen.controller``).

The plant is the derived model's x' = f(x, u, xi) (twsbgen.numeric); the controller is one
sample of the law with its Guards, the same CasADi expressions the simulation's period function
is built from (ClosedLoop.guarded_law). With a controller's timing the plant is discrete at its
control period and steps the simulation's RK4 substeps with the commands held, so
``ct.interconnect([plant(model, c), controller(model, c)], ...)`` run by
``ct.input_output_response`` is simulate's closed loop (tests/test_iosys.py, to 1e-6).
simulate reads the disturbance at every RK4 substep, and so does this plant given it as a
function of time; a disturbance input is held over the period. Signals are named, so
interconnect connects them by name: the plant's outputs are the law's six measurements and the
position, the controller's outputs the robot's inputs.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["REFERENCE", "plant", "controller"]

#: the controller's reference inputs: position (m), velocity (m/s), acceleration (m/s^2)
REFERENCE = ("position_ref", "velocity_ref", "acceleration_ref")


def _signal_units(spec):
    """{signal: unit} of the plant's states, inputs and outputs."""
    from ..controllers import MEASUREMENT
    units = {}
    for c in spec.coordinates:
        units[c.name] = c.unit or "rad"
        units[f"{c.name}_dot"] = f"{c.unit or 'rad'}/s"
    for d in spec.inputs + spec.disturbances:
        units[d.name] = d.unit or ""
    units.update(zip(MEASUREMENT, ("rad", "rad", "rad/s", "rad/s", "rad", "rad/s")))
    units["position"] = "m"
    return units


def plant(model, controller=None, disturbance=None, name="plant"):
    """The robot as a python-control NonlinearIOSystem.

    states: x = [q, q'] named after the coordinates and ``<name>_dot`` (the coordinates' units,
    rad and rad/s); inputs: the robot's inputs (its file's units, N m for the paper robot), then
    its disturbances (the generalised forces of [disturbances]); outputs: the law's six
    measurements ``phi_left, phi_right, phi_left_dot, phi_right_dot, pitch, pitch_rate`` (rad,
    rad/s) and ``position`` (m, R times the mean wheel angle). ``sys.units`` maps every signal
    to its unit. ``params``: a robot parameter by name (SI) replaces the file's value.

    Without ``controller``: continuous time, x' = f(x, u, xi). With a ControllerSpec: discrete
    at its control period, each step the simulation's ``substeps`` RK4 steps of
    ``integration_step`` with the inputs held, to close the loop with :func:`controller`;
    ``disturbance`` (a function of time t (s) -> the k disturbances) then replaces the
    disturbance inputs and is read at the middle of each substep, as simulate reads a push
    (``lambda t: loop.pulse(scenario, t)`` for case 2); a disturbance input is held over the
    period instead (case 2's gravity_23deg run then moves by about 2e-3 rad).
    """
    import control as ct

    from ..controllers import MEASUREMENT
    from ..numeric import NumericModel
    spec = model.spec
    nm = NumericModel(model)
    structure = spec.structure
    x, u, p = nm.x, nm.u, nm.p
    il, ir, _ = structure.slots
    measured = [x[i] for i in structure.measurement_indices]
    y = ca.vertcat(*measured, spec.wheel_radius_in([p[i] for i in range(p.numel())])
                   * (x[il] + x[ir]) / 2)
    m, k = len(spec.inputs), len(spec.disturbances)
    substeps = 1 if controller is None else controller.substeps
    xis = ca.SX.sym("xi", k * substeps)         # the disturbance at each substep
    if controller is None:
        step, dt = nm.dynamics(x, u, xis, p), 0
    else:
        step, dt, h = x, controller.period, controller.integration_step
        for s in range(substeps):
            step = nm.rk4(step, u, xis[s * k:(s + 1) * k], p, h)
    f = ca.Function("plant", [x, u, xis, p], [step, y])
    names = [q.name for q in spec.parameters]

    def evaluate(t, state, inputs, params):
        values = [params.get(n, v) for n, v in zip(names, nm.p0)]
        if disturbance is None or controller is None:
            xi_in = np.tile(inputs[m:m + k], substeps)      # held over the period
        else:
            xi_in = np.concatenate([np.atleast_1d(disturbance(t + (s + 0.5) * h))
                                    for s in range(substeps)])
        return f(state, inputs[:m], xi_in, values)

    system = ct.nlsys(lambda t, s, i, params: np.asarray(evaluate(t, s, i, params)[0]).ravel(),
                      lambda t, s, i, params: np.asarray(evaluate(t, s, i, params)[1]).ravel(),
                      states=[c.name for c in spec.coordinates]
                      + [f"{c.name}_dot" for c in spec.coordinates],
                      inputs=[i.name for i in spec.inputs] + [d.name for d in spec.disturbances],
                      outputs=[*MEASUREMENT, "position"],
                      dt=dt, name=name)
    system.units = _signal_units(spec)
    return system


def controller(model, controller, name="controller"):
    """The law of ``controller`` (a ControllerSpec) on ``model`` as a discrete python-control
    NonlinearIOSystem, dt = its control period: the law on each sample and its Guards (a
    non-finite sample or command gives zero torque, a pitch beyond fall_limit cuts the motors
    until a new run, the commands are clamped to torque_limit), as simulate and the firmware
    run it.

    inputs: the six measurements (the names of :func:`plant`'s outputs) and the reference
    REFERENCE (m, m/s, m/s^2); outputs: the robot's inputs (the guarded commands in its inputs'
    unit, named as :func:`plant`'s inputs), ``pitch_ref`` (rad) and ``fallen`` (1 once the
    motors are cut); states: ``fall_latch`` and the law's own (PID's integral). ``sys.units`` maps
    the signals to their units. The law's gains are the file's (``params`` are not read).
    """
    import control as ct

    from ..controllers import MEASUREMENT
    from .loop import ClosedLoop
    loop = ClosedLoop(model, controller)
    spec = model.spec
    ns = loop.law_states
    carry, measured, ref = ca.SX.sym("carry", 1 + ns), ca.SX.sym("measured", 6), ca.SX.sym("ref", 3)
    cp = ca.SX.sym("cp", len(loop.control_names))
    u, pitch_ref, cut, state = loop.guarded_law([measured[i] for i in range(6)], ref, cp,
                                                carry[0], carry[1:] if ns else ca.SX(0, 1))
    f = ca.Function("controller", [carry, measured, ref, cp],
                    [ca.vertcat(cut, state), ca.vertcat(loop._plant_inputs(u), pitch_ref, cut)])
    gains = loop.control_parameters()

    def evaluate(state, inputs):
        return f(state, inputs[:6], inputs[6:9], gains)

    states = ["fall_latch"] + [s.name for s in loop.law.state_symbols]
    system = ct.nlsys(lambda t, s, i, params: np.asarray(evaluate(s, i)[0]).ravel(),
                      lambda t, s, i, params: np.asarray(evaluate(s, i)[1]).ravel(),
                      states=states, inputs=[*MEASUREMENT, *REFERENCE],
                      outputs=[i.name for i in spec.inputs] + ["pitch_ref", "fallen"],
                      dt=controller.period, name=name)
    units = _signal_units(spec)
    system.units = {**{n: units[n] for n in MEASUREMENT},
                    **dict(zip(REFERENCE, ("m", "m/s", "m/s^2"))),
                    **{i.name: units[i.name] for i in spec.inputs},
                    "pitch_ref": "rad", "fallen": "", "fall_latch": ""}
    return system
