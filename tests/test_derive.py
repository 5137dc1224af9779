"""Issue 2: the derived model, its CasADi evaluators and `twsbgen derive`."""

import json
import subprocess

import numpy as np
import pytest
import sympy as sp
from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols

from conftest import EXAMPLES, ROOT
from twsbgen.model import lagrange_residual
from twsbgen.numeric import NumericModel
from twsbgen.reports.derive import compare_with_reference


def _independent(spec):
    """M and the forcing of sympy.physics.mechanics' LagrangesMethod from the same energies."""
    t = sp.Symbol("t")
    qf = [dynamicsymbols(s.name) for s in spec.q]
    subs = {}
    for s, f in zip(spec.q, qf):
        subs[s] = f
    for s, f in zip(spec.qd, qf):
        subs[s] = f.diff(t)
    L = (spec.kinetic - spec.potential).xreplace(subs)
    lm = LagrangesMethod(L, qf)
    lm.form_lagranges_equations()
    back = {f.diff(t): s for f, s in zip(qf, spec.qd)}
    back.update({f: s for f, s in zip(qf, spec.q)})
    return lm.mass_matrix.xreplace(back), lm.forcing.xreplace(back)


def test_matches_lagranges_method_at_random_states(paper_model):
    spec = paper_model.spec
    M_ind, forcing = _independent(spec)
    rng = np.random.default_rng(1)
    values = {spec.symbols[p.name]: p.value for p in spec.parameters}
    for _ in range(20):
        point = dict(values)
        point.update(zip(spec.q + spec.qd, rng.uniform(-2, 2, 6)))
        M1 = np.array(paper_model.mass_matrix.subs(point), dtype=float)
        M2 = np.array(M_ind.subs(point), dtype=float)
        np.testing.assert_allclose(M1, M2, rtol=1e-12, atol=1e-15)
        # LagrangesMethod: M q'' = forcing, so forcing = -(C q' + G).
        h1 = np.array(paper_model.bias().subs(point), dtype=float).ravel()
        h2 = -np.array(forcing.subs(point), dtype=float).ravel()
        np.testing.assert_allclose(h1, h2, rtol=1e-12, atol=1e-15)
    assert lagrange_residual(paper_model) == sp.zeros(3, 1)


def test_mass_matrix_is_eq19_but_for_errata_3(paper_model):
    diffs = compare_with_reference(paper_model)
    assert [(k, w) for k, w, *_ in diffs] == [("mass_matrix", "3,3")]
    _, _, printed, derived, note = diffs[0]
    s = paper_model.spec.symbols
    assert sp.simplify(derived - sp.Rational(7, 3) * s["Mc"] * s["h"] ** 2) == 0
    assert "ERRATA 3" in note


def test_reaction_torque_on_pitch_row(reaction_model, paper_model):
    assert list(reaction_model.input_matrix.row(2)) == [-1, -1]
    assert list(paper_model.input_matrix.row(2)) == [0, 0]
    assert reaction_model.mass_matrix == paper_model.mass_matrix


def test_structural_checks_hold(model_of):
    for name in ("paper_sim", "reaction_torque", "experiment"):
        model = model_of(name)
        assert all(c.holds for c in model.checks), [c for c in model.checks if not c.holds]
        assert {c.name for c in model.checks} >= {"mass matrix symmetric", "M' - 2C skew-symmetric",
                                                  "mass matrix positive definite"}


def test_casadi_dynamics_equal_sympy(model_of):
    rng = np.random.default_rng(2)
    for name in ("paper_sim", "experiment"):
        model = model_of(name)
        spec = model.spec
        nm = NumericModel(model)
        qdd = model.mass_matrix.LUsolve(model.generalized_forces + model.disturbance_forces
                                        - model.bias())
        f = sp.lambdify(spec.q + spec.qd + spec.u + spec.xi + spec.p, list(qdd), "mpmath")
        X = rng.uniform(-1.5, 1.5, (50, 6))
        U = rng.uniform(-1, 1, (50, 2))
        XI = rng.uniform(-1, 1, (50, 1))
        batched = nm.forward_dynamics(X, U, XI)
        for i in range(50):
            exact = np.array([float(v) for v in f(*X[i], *U[i], *XI[i], *nm.p0)])
            single = nm.forward_dynamics(X[i], U[i], XI[i])
            scale = np.maximum(np.abs(exact), 1e-300)
            assert np.all(np.abs(single[3:] - exact) <= 1e-12 * np.maximum(scale, np.abs(exact).max()))
            np.testing.assert_array_equal(single, batched[i])
            np.testing.assert_array_equal(single[:3], X[i, 3:])


@pytest.mark.slow
def test_mass_solve_solves_symmetric_positive_definite_systems_of_any_size():
    """numeric.mass_solve (the adjugate for n <= 3, casadi.solve beyond) against the exact
    solution (mpmath, 40 digits) on mass matrices whose entries span six decades: within
    1e-14 times the condition number, or at worst 4 times casadi.solve's error."""
    import casadi as ca
    import mpmath

    from twsbgen.numeric import mass_solve
    rng = np.random.default_rng(7)
    mpmath.mp.dps = 40
    for n in (1, 2, 3, 4, 5):
        for _ in range(200):
            a = rng.normal(size=(n, n)) * 10 ** rng.uniform(-3, 3, size=n)
            m = a @ a.T + 10 ** rng.uniform(-6, 0) * np.trace(a @ a.T) * np.eye(n)
            b = rng.normal(size=n)
            x = np.array(ca.evalf(mass_solve(ca.DM(m), ca.DM(b)))).ravel()
            before = np.array(ca.evalf(ca.solve(ca.DM(m), ca.DM(b)))).ravel()
            exact = np.array(mpmath.lu_solve(mpmath.matrix(m.tolist()), mpmath.matrix(b.tolist())),
                             dtype=float).ravel()
            error, error_before = (np.max(np.abs(v - exact)) / np.max(np.abs(exact))
                                   for v in (x, before))
            assert error <= max(1e-14 * np.linalg.cond(m), 4 * error_before)


def test_rk4_conserves_energy(paper_model):
    nm = NumericModel(paper_model)
    x = np.array([0, 0, 0.3, 0, 0, 0.0])
    e0 = float(nm.energy(x, nm.p0))
    step = nm.rk4.mapaccum(2000)
    xs = np.asarray(step(x, np.zeros(2), np.zeros(1), nm.p0, 0.001))
    energies = np.array([float(nm.energy(xs[:, i], nm.p0)) for i in range(0, 2000, 50)])
    assert np.max(np.abs(energies - e0)) / abs(e0) < 1e-6
    assert abs(xs[2, -1] - 0.3) > 0.1  # it did move: upright is unstable


def test_derive_cli_writes_model(tmp_path, run_cli):
    status, out, err = run_cli("derive", EXAMPLES / "paper_sim.toml", "--out", tmp_path)
    assert status == 0, err
    data = json.loads((tmp_path / "model.json").read_text())
    for key in ("name", "coordinates", "velocities", "inputs", "disturbances", "parameters",
                "mass_matrix", "coriolis_matrix", "gravity_vector", "input_matrix",
                "generalized_forces", "disturbance_matrix"):
        assert key in data
    names = data["coordinates"] + data["velocities"] + data["inputs"] + data["disturbances"] \
        + list(data["parameters"])
    local = {n: sp.Symbol(n) for n in names}
    M = sp.Matrix([[sp.sympify(e, locals=local) for e in row] for row in data["mass_matrix"]])
    assert M[2, 2] == sp.Rational(7, 3) * local["Mc"] * local["h"] ** 2
    assert data["disturbance_matrix"] == [["0"], ["0"], ["1"]]  # rows, even with one column
    md = (tmp_path / "model.md").read_text()
    assert "ERRATA 3" in md and "skew-symmetric" in md and "\\cos" in md


def test_derive_is_deterministic(tmp_path, run_cli):
    for sub in ("a", "b"):
        assert run_cli("derive", EXAMPLES / "reaction_torque.toml", "--out", tmp_path / sub)[0] == 0
    for name in ("model.json", "model.md"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_help_is_fast_and_lazy():
    code = ("import sys, twsbgen.cli as c; "
            "assert 'sympy' not in sys.modules and 'casadi' not in sys.modules")
    subprocess.run([__import__("sys").executable, "-c", code], check=True, cwd=ROOT)


def test_positive_definiteness_is_proved_symbolically(paper_model):
    check = paper_model.check("mass matrix positive definite")
    assert check.holds and check.method.startswith("symbolic")


def test_indefinite_mass_matrix_is_refused(tmp_path):
    """T = a/2 phi' ^2 + b/2 alpha'^2 + k cos(alpha) phi' alpha' with k^2 > a b: M is indefinite
    near alpha = 0 (det = ab - k^2 cos^2 < 0), so the check must fail, not pass by sampling luck,
    and derive refuses the model (issue 27, item 6: it is not physical)."""
    from twsbgen.errors import SpecError
    from twsbgen.model import derive
    from twsbgen.spec import load_robot
    robot = tmp_path / "indefinite.toml"
    robot.write_text("""
name = "indefinite"
[parameters]
a = { value = 1.0, unit = "kg m^2" }
b = { value = 1.0, unit = "kg m^2" }
k = { value = 2.0, unit = "kg m^2" }
g = { value = 9.81, unit = "m/s^2" }
[coordinates]
phi = { unit = "rad" }
alpha = { unit = "rad" }
[inputs]
u = { unit = "N m" }
[energy]
kinetic = "a*phi_dot**2/2 + b*alpha_dot**2/2 + k*cos(alpha)*phi_dot*alpha_dot"
potential = "g*cos(alpha)"
[generalized_forces]
inputs = ["u", "0"]
""")
    with pytest.raises(SpecError, match=r"not positive definite \(smallest eigenvalue -[0-9.]+; "
                       "numeric") as caught:
        derive(load_robot(robot))
    assert caught.value.key == "energy.kinetic"
