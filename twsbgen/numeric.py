"""CasADi evaluators built from a derived Model.

State x = [q, q'] (2n), input u (m), disturbance xi (k), parameters p (in the order of the
robot description's parameters, SI). The functions are:

- ``dynamics(x, u, xi, p) -> x'``: forward dynamics, q'' = M^-1 (Q + B_xi xi - C q' - G);
- ``rk4(x, u, xi, p, dt) -> x+``: one fixed-step classical Runge-Kutta step of ``dynamics``;
- ``jacobians(x, u, xi, p) -> (A, B)``: d x'/dx and d x'/du, for linearisation;
- ``energy(x, p) -> T + V``;
- :meth:`NumericModel.batch` maps a function over many columns (``Function.map``, threaded).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import tempfile
import threading
from functools import cached_property
from pathlib import Path

import casadi as ca
import numpy as np
import sympy as sp

from .errors import TwsbError

from . import cache
from .model import Model

_UNARY = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
    sp.Abs: ca.fabs, sp.sign: ca.sign,
}


def to_casadi(expr, env):
    """Translate a SymPy expression into CasADi, with ``env`` mapping each Symbol to an SX/MX."""
    if isinstance(expr, sp.Symbol):
        return env[expr]
    if expr.is_Number:
        return float(expr)
    if expr is sp.pi:
        return float(np.pi)
    if isinstance(expr, sp.Add):
        out = 0
        for a in expr.args:
            out = out + to_casadi(a, env)
        return out
    if isinstance(expr, sp.Mul):
        out = 1
        for a in expr.args:
            out = out * to_casadi(a, env)
        return out
    if isinstance(expr, sp.Pow):
        base, exponent = expr.args
        b = to_casadi(base, env)
        if exponent.is_Integer:
            return ca.constpow(b, int(exponent))
        if exponent == sp.Rational(1, 2):
            return ca.sqrt(b)
        return b ** to_casadi(exponent, env)
    if expr.func in _UNARY:
        return _UNARY[expr.func](to_casadi(expr.args[0], env))
    if isinstance(expr, sp.Piecewise):
        out = None
        for value, cond in reversed(expr.args):
            v = to_casadi(value, env)
            out = v if out is None else ca.if_else(to_casadi(cond, env), v, out)
        return out
    if isinstance(expr, (sp.StrictGreaterThan, sp.GreaterThan, sp.StrictLessThan, sp.LessThan)):
        a, b = (to_casadi(x, env) for x in expr.args)
        return {sp.StrictGreaterThan: a > b, sp.GreaterThan: a >= b,
                sp.StrictLessThan: a < b, sp.LessThan: a <= b}[type(expr)]
    if expr is sp.true:
        return 1
    if isinstance(expr, sp.Min):
        return _fold(ca.fmin, expr.args, env)
    if isinstance(expr, sp.Max):
        return _fold(ca.fmax, expr.args, env)
    raise NotImplementedError(f"no CasADi translation for {expr.func.__name__}: {expr}")


def _fold(op, args, env):
    out = to_casadi(args[0], env)
    for a in args[1:]:
        out = op(out, to_casadi(a, env))
    return out


def mass_solve(M, b):
    """x with M x = b for a symmetric M (a mass matrix; its upper triangle is read). For n <= 3
    by the adjugate: the cofactors, one division, then products. On paper_sim's dynamics that
    is 111 instructions where casadi.solve's elimination gives 148 (its period function 2,516
    where it was 2,756), and 10 % less CPU per loop in the batch kernel, which solves 40 times
    a control period; its error is casadi.solve's (median 3e-17 times the condition number). An
    LDL^T with n divisions was 5 % slower than casadi.solve. Larger n: casadi.solve."""
    n = M.shape[0]
    m = M
    if n == 1:
        return b / m[0, 0]
    if n == 2:
        inverse = 1 / (m[0, 0] * m[1, 1] - m[0, 1] * m[0, 1])
        return ca.vertcat((m[1, 1] * b[0] - m[0, 1] * b[1]) * inverse,
                          (m[0, 0] * b[1] - m[0, 1] * b[0]) * inverse)
    if n != 3:
        return ca.solve(M, b)
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[1, 2]
    c01 = m[0, 2] * m[1, 2] - m[0, 1] * m[2, 2]
    c02 = m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]
    c11 = m[0, 0] * m[2, 2] - m[0, 2] * m[0, 2]
    c12 = m[0, 1] * m[0, 2] - m[0, 0] * m[1, 2]
    c22 = m[0, 0] * m[1, 1] - m[0, 1] * m[0, 1]
    inverse = 1 / (m[0, 0] * c00 + m[0, 1] * c01 + m[0, 2] * c02)
    return ca.vertcat((c00 * b[0] + c01 * b[1] + c02 * b[2]) * inverse,
                      (c01 * b[0] + c11 * b[1] + c12 * b[2]) * inverse,
                      (c02 * b[0] + c12 * b[1] + c22 * b[2]) * inverse)


def casadi_matrix(mat, env):
    rows, cols = mat.shape
    return ca.vertcat(*[ca.horzcat(*[to_casadi(mat[i, j], env) for j in range(cols)])
                        for i in range(rows)]) if rows and cols else ca.SX(rows, cols)


class NumericModel:
    """Fast numeric functions of a Model (CasADi SX graphs, optionally JIT-compiled to C).

    Parameters
    ----------
    model : Model
    compile : bool
        JIT-compile the batch functions with the system C compiler. Single calls stay interpreted:
        compiling pays off only when a function is called many times or over many columns.
    """

    def __init__(self, model: Model, compile: bool = False):
        self.model = model
        spec = model.spec
        self.n, self.m, self.k = len(spec.q), len(spec.u), len(spec.xi)
        self.compile = compile
        self.parameter_names = [p.name for p in spec.parameters]
        self.p0 = np.array([p.value for p in spec.parameters])
        self.x = ca.SX.sym("x", 2 * self.n)
        self.u = ca.SX.sym("u", self.m)
        self.xi = ca.SX.sym("xi", self.k)
        self.p = ca.SX.sym("p", len(self.p0))
        env = {}
        for i, s in enumerate(spec.q + spec.qd):
            env[s] = self.x[i]
        for i, s in enumerate(spec.u):
            env[s] = self.u[i]
        for i, s in enumerate(spec.xi):
            env[s] = self.xi[i]
        for i, s in enumerate(spec.p):
            env[s] = self.p[i]
        self.env = env
        M = casadi_matrix(model.mass_matrix, env)
        rhs = (casadi_matrix(model.generalized_forces, env)
               + casadi_matrix(model.disturbance_forces, env)
               - casadi_matrix(model.coriolis_matrix, env) @ self.x[self.n:]
               - casadi_matrix(model.gravity_vector, env))
        qdd = mass_solve(M, rhs)
        self.xdot = ca.vertcat(self.x[self.n:], qdd)
        self.dynamics = ca.Function("dynamics", [self.x, self.u, self.xi, self.p], [self.xdot],
                                    ["x", "u", "xi", "p"], ["xdot"])
        self.mass = ca.Function("mass_matrix", [self.x, self.p], [M])
        kinetic = to_casadi(sp.expand(spec.kinetic), env)
        potential = to_casadi(sp.expand(spec.potential), env)
        self.energy = ca.Function("energy", [self.x, self.p], [kinetic + potential])

    @cached_property
    def rk4(self):
        """One RK4 step of length dt with u, xi held constant: (x, u, xi, p, dt) -> x+."""
        dt = ca.SX.sym("dt")
        f = self.dynamics
        x, u, xi, p = self.x, self.u, self.xi, self.p
        k1 = f(x, u, xi, p)
        k2 = f(x + dt / 2 * k1, u, xi, p)
        k3 = f(x + dt / 2 * k2, u, xi, p)
        k4 = f(x + dt * k3, u, xi, p)
        return ca.Function("rk4", [x, u, xi, p, dt], [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)],
                           ["x", "u", "xi", "p", "dt"], ["x_next"])

    @cached_property
    def jacobians(self):
        """(x, u, xi, p) -> (A = d x'/dx, B = d x'/du)."""
        return ca.Function("jacobians", [self.x, self.u, self.xi, self.p],
                           [ca.jacobian(self.xdot, self.x), ca.jacobian(self.xdot, self.u)],
                           ["x", "u", "xi", "p"], ["A", "B"])

    def batch(self, function: ca.Function, count: int, threads: int = 2) -> ca.Function:
        """``function`` mapped over ``count`` columns of each input, on ``threads`` threads.

        Inputs that are the same for every column may be passed as a single column.
        With compile=True the whole map (its loop included) is compiled with the system C
        compiler and runs serially: that beats CasADi's threaded map of an interpreted function.
        """
        if self.compile:
            return jit(function.map(count))
        return function.map(count, "thread", threads) if threads > 1 else function.map(count)

    def forward_dynamics(self, x, u=None, xi=None, p=None):
        """x' for one state (numpy, shape (2n,)) or many (shape (N, 2n)); returns the same shape."""
        x = np.asarray(x, dtype=float)
        cache = self.__dict__.setdefault("_forward_batches", {})
        if x.ndim == 1:     # one state, once a period in SIL: through a buffer, a sixth of a
            if 1 not in cache:      # call's time with numpy arguments, the same bits
                cache[1] = BufferedFunction(self.dynamics)
            return cache[1](x, *(np.zeros(size) if a is None else _sized(a, size) for a, size in (
                (u, self.m), (xi, self.k), (self.p0 if p is None else p, len(self.p0)))))[0].ravel()
        X = np.atleast_2d(x)
        N = X.shape[0]
        U = np.zeros((N, self.m)) if u is None else np.broadcast_to(np.asarray(u, float), (N, self.m))
        XI = np.zeros((N, self.k)) if xi is None else np.broadcast_to(np.asarray(xi, float), (N, self.k))
        P = self.p0 if p is None else np.asarray(p, float)
        P = np.broadcast_to(P, (N, len(self.p0)))
        if N not in cache:
            cache[N] = BufferedFunction(self.batch(self.dynamics, N))
        return cache[N](X.T, U.T, XI.T, P.T)[0].T


def _sized(a, size):
    """``a`` as ``size`` doubles (a scalar broadcast, as forward_dynamics' batches take it)."""
    a = np.asarray(a, float)
    return a if a.size == size else np.broadcast_to(a, (size,))


class BufferedFunction:
    """A CasADi Function called on numpy arrays through a FunctionBuffer.

    Calling a Function with numpy arguments converts each to a CasADi DM and back, which for
    large batches costs as much as the evaluation; a buffer reads and writes the numpy memory
    directly. One buffer per calling thread. Returns the outputs as dense numpy arrays.
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self._buffers = {}
        self._dense = all(function.nnz_out(i) == function.numel_out(i)
                          for i in range(function.n_out()))
        self._shapes = [(function.size1_out(i), function.size2_out(i))
                        for i in range(function.n_out())]

    def __call__(self, *inputs):
        f = self.function
        if not self._dense:  # sparse outputs: let CasADi densify them
            return [np.asarray(o) for o in f.call([np.asarray(a, float) for a in inputs])]
        thread = threading.get_ident()
        if thread not in self._buffers:
            buffer, trigger = f.buffer()
            outs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
            for i, out in enumerate(outs):
                buffer.set_res(i, memoryview(out))
            self._buffers[thread] = (buffer, trigger, outs)
        buffer, trigger, outs = self._buffers[thread]
        keep = [np.ascontiguousarray(np.asarray(a, float).ravel(order="F")) for a in inputs]
        for i, a in enumerate(keep):
            buffer.set_arg(i, memoryview(a))
        trigger()
        return [out.reshape(shape, order="F").copy() for out, shape in zip(outs, self._shapes)]


_JIT_CACHE = {}
COMPILER_FLAGS = ("-O2", "-fPIC", "-shared")


def jit(function: ca.Function) -> ca.Function:
    """``function`` compiled to C by the system compiler at -O2 and loaded back.

    Cached per process by the function's serialised form, and on disk (twsbgen.cache) by that
    form, the versions, the compiler's version and its flags: a later run loads the shared
    library instead of compiling again, after the cache checked the entry's hash (the bytes
    loaded are the bytes checked: they are copied into a private folder first); an entry that
    does not load as this function's library is compiled again. CasADi's C is generated and
    compiled in a private temporary folder, removed whatever happens (nothing is left in the
    working directory).
    """
    serial = function.serialize()
    if serial in _JIT_CACHE:
        return _JIT_CACHE[serial]
    compiler = os.environ.get("CC", "gcc")
    name = cache.key("function", serial, cache.compiler_version(compiler), *COMPILER_FLAGS)
    with tempfile.TemporaryDirectory(prefix="twsbgen-jit-") as folder:
        library = Path(folder) / f"{function.name()}.so"
        payload, compiled = cache.read("functions", name), None
        if payload is not None:
            library.write_bytes(payload)
            try:    # dlopen maps the library now: the file may go with the folder
                compiled = ca.external(function.name(), str(library))
            except RuntimeError:    # not this function's library: compile it
                library.unlink()
        if compiled is None:
            _compile(function, Path(folder), library, compiler)
            cache.write("functions", name, library.read_bytes())
            compiled = ca.external(function.name(), str(library))
    _JIT_CACHE[serial] = compiled
    return compiled


def _compile(function, folder, library, compiler):
    generator = ca.CodeGenerator(f"{function.name()}.c", {"with_header": False})
    generator.add(function)
    generator.generate(str(folder) + os.sep)
    # In a child process of its own group, which Python waits for: CasADi's "shell" JIT runs the
    # compiler through system(), which ignores SIGINT in the caller, so neither Ctrl-C nor a
    # SIGINT to this process alone could stop a long compile. Here KeyboardInterrupt arrives at
    # once, and the whole compiler (driver, cc1, as) is killed before it propagates.
    try:
        child = subprocess.Popen([compiler, *COMPILER_FLAGS, str(folder / f"{function.name()}.c"),
                                  "-lm", "-o", str(library)], stdin=subprocess.DEVNULL,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 start_new_session=True)
    except FileNotFoundError:
        raise TwsbError(f"the C compiler '{compiler}' is not installed; the compiled simulation "
                        "needs it") from None
    try:
        _, errors = child.communicate()
    except BaseException:                   # KeyboardInterrupt: stop the compiler too
        with contextlib.suppress(ProcessLookupError, PermissionError):   # it may have ended
            os.killpg(child.pid, signal.SIGKILL)
        child.wait()
        raise
    if child.returncode != 0:
        raise RuntimeError(f"{compiler} could not compile CasADi's C for {function.name()}:\n"
                           f"{errors[-2000:]}")


def compile_shared(source: str, name: str, flags, libraries=("-lm",)) -> bytes:
    """The shared library compiled from C ``source`` with ``flags`` by the system compiler
    ($CC, else gcc), as bytes; cached on disk (twsbgen.cache) by the source, the compiler's
    version and the flags (the caller loads the bytes, checked by the cache, from a private
    folder of its own). The compiler runs as :func:`_compile` runs it: in its own process group, killed
    on an interrupt. TwsbError when there is no compiler, RuntimeError when it fails."""
    compiler = os.environ.get("CC", "gcc")
    entry = cache.key("shared", source, cache.compiler_version(compiler), *flags, *libraries)
    payload = cache.read("functions", entry)
    if payload is not None:
        return payload
    with tempfile.TemporaryDirectory(prefix="twsbgen-cc-") as folder:
        c_file, library = Path(folder) / f"{name}.c", Path(folder) / f"{name}.so"
        c_file.write_text(source)
        try:
            child = subprocess.Popen([compiler, *flags, str(c_file), *libraries, "-o", str(library)],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, start_new_session=True)
        except FileNotFoundError:
            raise TwsbError(f"the C compiler '{compiler}' is not installed") from None
        try:
            _, errors = child.communicate()
        except BaseException:               # KeyboardInterrupt: stop the compiler too
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(child.pid, signal.SIGKILL)
            child.wait()
            raise
        if child.returncode != 0:
            raise RuntimeError(f"{compiler} could not compile {name}:\n{errors[-2000:]}")
        payload = library.read_bytes()
    cache.write("functions", entry, payload)
    return payload
