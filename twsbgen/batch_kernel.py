"""A structure-of-arrays batch kernel: whole closed-loop runs, W runs at a time, in C that runs
W runs per SIMD instruction, printed from the same symbolic period function the CasADi path uses.

:func:`kernel_source` walks the algorithm of the SX period function (CasADi's instruction API:
one operation per instruction on a work vector) and prints C in which every work variable is a
GCC vector of W doubles, one lane per run (W = 8 with AVX-512, 4 with AVX2, 2 with SSE2), and
every operation one vector operation; the loop over the control periods is inside C, so a block
of W runs is one call. The operations are CasADi's, in its order, with no reassociation or
contraction (-ffp-contract=off, no -ffast-math), and the guards keep their isfinite tests.

**The same bits on every machine.** Every operation is an IEEE one (+ - * / sqrt, comparisons,
bit masks), which rounds the same in every lane of every width and instruction set, except
sin, cos, tan, exp, log and pow, which libm and libmvec compute with code chosen for the
processor (glibc's FMA and AVX-512 variants round differently in the last bit, and a chaotic run
multiplies that into another GA path). The default kernel therefore computes them with its own
vector functions (:data:`VECTOR_MATH`: fdlibm's polynomials in plain vector arithmetic, errors
below 1 ulp, pow within 2 (|b ln a| + 1) ulp), so a run's bits depend on neither the lane width, nor
the ISA, nor the thread count (tests/test_batch_kernel.py forces each width and ISA this machine
runs and compares bytes). One more difference from CasADi's compiled C: a divisor shared by
several divisions is inverted once, x * (1 / d) within 1.5 ulp of x / d (a vector division costs
16 multiplications' time; with casadi.solve's mass-matrix solve, 7 divisions by the determinant
per RK4 stage, this took 16 % off the kernel's CPU time). A run then differs from the single-run
path by about 1e-15 relative (more where a run is chaotic: a limit cycle on the torque clamp).
With ``host_target(vector_math=False)`` (libm lane by lane, every division) every lane computes
the same bits as CasADi's scalar C on this machine. Lanes never mix, so a run's result does not
depend on its block or on the number of threads.

:class:`BatchKernel` compiles the source once (numeric.compile_shared: the disk cache, keyed by
the source, the compiler and its flags), loads it with ctypes, and runs the blocks on a thread
pool, each thread taking the next block from a shared counter in C (ctypes releases the GIL
during the call).
"""

from __future__ import annotations

import ctypes
import math
import os
import platform
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .errors import TwsbError

__all__ = ["exp", "log", "KERNEL_FLAGS", "VECTOR_MATH", "Target", "host_target", "runnable_isas", "kernel_source", "BatchKernel", "build",
           "UnsupportedOperation"]

#: -O2 is enough: the work variables are GCC vector types, so the SIMD code is written, not
#: found by the loop vectoriser (which took 10-15 s per kernel at -O3); -fno-math-errno lets sqrt
#: be one instruction (errno only: the values are IEEE's either way); -ffp-contract=off keeps
#: a * b + c two roundings, as in CasADi's C.
KERNEL_FLAGS = ("-O2", "-fno-math-errno", "-ffp-contract=off", "-fPIC", "-shared")


class UnsupportedOperation(Exception):
    """The period function uses an operation the kernel printer does not know (the caller then
    keeps CasADi's path)."""


# Each operation on whole vectors of lanes, with CasADi's C semantics (casadi_math): a, b are the
# operands. Comparisons give all-ones lane masks, turned into 1.0 / 0.0 by TRUTH; a mask keeps
# or clears a value's bits exactly (fabs, if_else_zero).
_VECTOR = {
    ca.OP_ASSIGN: "{a}", ca.OP_ADD: "{a} + {b}", ca.OP_SUB: "{a} - {b}",
    ca.OP_MUL: "{a} * {b}", ca.OP_DIV: "{a} / {b}", ca.OP_NEG: "-{a}",
    ca.OP_SQ: "{a} * {a}", ca.OP_TWICE: "TWO * {a}", ca.OP_INV: "ONE / {a}",
    ca.OP_FABS: "(v_t)((m_t){a} & ABS)",
    ca.OP_LT: "TRUTH({a} < {b})", ca.OP_LE: "TRUTH({a} <= {b})",
    ca.OP_EQ: "TRUTH({a} == {b})", ca.OP_NE: "TRUTH({a} != {b})",
    ca.OP_NOT: "TRUTH({a} == ZERO)",
    ca.OP_AND: "TRUTH(({a} != ZERO) & ({b} != ZERO))",
    ca.OP_OR: "TRUTH(({a} != ZERO) | ({b} != ZERO))",
    ca.OP_IF_ELSE_ZERO: "(v_t)((m_t){b} & ({a} != ZERO))",
    ca.OP_FMIN: "vfmin({a}, {b})", ca.OP_FMAX: "vfmax({a}, {b})",
}
# ... and lane by lane, through libm (a, b: one lane of the operands).
_LANEWISE = {
    ca.OP_SQRT: "sqrt({a})", ca.OP_SIN: "sin({a})", ca.OP_COS: "cos({a})",
    ca.OP_TAN: "tan({a})", ca.OP_EXP: "exp({a})", ca.OP_LOG: "log({a})",
    ca.OP_POW: "pow({a}, {b})", ca.OP_CONSTPOW: "pow({a}, {b})",
    ca.OP_SIGN: "({a} < 0 ? -1. : {a} > 0 ? 1. : {a})",
}
# ... and with VECTOR_MATH's functions, W at once and the same bits on every machine
_OWN_MATH = {ca.OP_TAN: "vtan({a})",
             ca.OP_EXP: "vexp({a})", ca.OP_LOG: "vlog({a})", ca.OP_POW: "vpow({a}, {b})",
             ca.OP_CONSTPOW: "vpow({a}, {b})"}
_BINARY = {ca.OP_ADD, ca.OP_SUB, ca.OP_MUL, ca.OP_DIV, ca.OP_POW, ca.OP_CONSTPOW, ca.OP_FMIN,
           ca.OP_FMAX, ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE, ca.OP_AND, ca.OP_OR,
           ca.OP_IF_ELSE_ZERO}
_NAMES = {v: k for k, v in vars(ca).items() if k.startswith("OP_")}

#: The vector functions of the default kernel (C, printed after the kernel's v_t, m_t, SPLAT, ZERO,
#: ONE and TWO).
VECTOR_MATH = r"""/* twsbgen's vector math (batch_kernel.VECTOR_MATH): sin, cos, tan, exp, log and pow of W lanes
 * from IEEE + - * / and bit operations alone, in a fixed order (-ffp-contract=off, no
 * -ffast-math), so each lane gets the same bits for any lane width, instruction set (SSE2,
 * AVX2, AVX-512) and thread count. fdlibm's polynomials (errors below 1 ulp; pow within
 * 2 (|b ln a| + 1) ulp). sin and cos of |x| >= 2^31 are NaN (a run's guards then stop it): past
 * there the 4-part reduction is not exact, and no body turns 3e8 times. */
typedef unsigned long u_t __attribute__((vector_size(8 * W)));
#define BITS(x) ((u_t)(x))
#define REAL(u) ((v_t)(u))
#define SELECT(mask, a, b) REAL((BITS(a) & (u_t)(mask)) | (BITS(b) & ~(u_t)(mask)))
#define MAGIC SPLAT(0x1.8p52)          /* x + MAGIC rounds x to an integer, kept in the low bits */
#define SIGN (BITS(SPLAT(-0.)))

static inline v_t vabs(v_t x) { return (v_t)((m_t)x & ABS); }

/* sin and cos of |r| <= pi/4 (fdlibm's __kernel_sin and __kernel_cos, without the tail) */
static inline v_t ksin(v_t x)
{
    v_t z = x * x, v = z * x;
    v_t r = SPLAT(8.33333333332248946124e-03) + z * (SPLAT(-1.98412698298579493134e-04)
            + z * (SPLAT(2.75573137070700676789e-06) + z * (SPLAT(-2.50507602534068634195e-08)
            + z * SPLAT(1.58969099521155010221e-10))));
    return x + v * (SPLAT(-1.66666666666666324348e-01) + z * r);
}

static inline v_t kcos(v_t x)
{
    v_t z = x * x, w = z * z;
    v_t r = z * (SPLAT(4.16666666666666019037e-02) + z * (SPLAT(-1.38888888888741095749e-03)
            + z * SPLAT(2.48015872894767294178e-05)))
            + w * w * (SPLAT(-2.75573143513906633035e-07) + z * (SPLAT(2.08757232129817482790e-09)
            + z * SPLAT(-1.13596475577881948265e-11)));
    v_t hz = SPLAT(0.5) * z;
    w = ONE - hz;
    return w + (((ONE - w) - hz) + z * r);
}

/* sin(x) and cos(x): x = k pi/2 + r, k rounded by MAGIC (its low bits are k's), r in four steps
 * whose products are exact for |k| < 2^31 (22-bit parts of pi/2); the printer shares one call
 * between the sin and the cos of the same value */
static inline void vsincos(v_t x, v_t *sin_x, v_t *cos_x)
{
    x = SELECT(vabs(x) >= SPLAT(0x1p31), SPLAT(NAN), x);
    v_t t = x * SPLAT(0.63661977236758138243) + MAGIC, k = t - MAGIC;
    v_t r = (((x - k * SPLAT(0x1.921fbp+0)) - k * SPLAT(0x1.5110bp-22))
             - k * SPLAT(0x1.184698p-44)) - k * SPLAT(0x1.3198a2e037073p-69);
    u_t q = BITS(t), odd = -(q & 1);
    v_t s = ksin(r), c = kcos(r);
    *sin_x = REAL((BITS(SELECT(odd, c, s))) ^ ((q & 2) << 62));
    *cos_x = REAL((BITS(SELECT(odd, s, c))) ^ (((q + 1) & 2) << 62));
}

static inline v_t vtan(v_t x)
{
    v_t s, c;
    vsincos(x, &s, &c);
    return s / c;
}

/* 2^k for whole-number doubles k (|k| < 2^51), as two factors so that 2^-1075..2^1023 are in
 * range; a factor outside the normals saturates in the caller's clamp */
static inline v_t vexp2i(v_t k, v_t y)
{
    m_t n = (m_t)((BITS(k + MAGIC) & 0xfffffffffffffUL) - (1UL << 51));
    m_t n1 = n >> 1, n2 = n - n1;
    return y * REAL((u_t)(n1 + 1023) << 52) * REAL((u_t)(n2 + 1023) << 52);
}

/* fdlibm's e_exp: x = k ln2 + r, ln2's high part has 32 bits (k ln2_hi exact for |k| < 2^11) */
static inline v_t vexp(v_t x)
{
    v_t xc = SELECT(x > SPLAT(709.8), SPLAT(709.8), x);
    xc = SELECT(xc < SPLAT(-745.2), SPLAT(-745.2), xc);
    v_t k = (xc * SPLAT(1.44269504088896338700e+00) + MAGIC) - MAGIC;
    v_t hi = xc - k * SPLAT(6.93147180369123816490e-01), lo = k * SPLAT(1.90821492927058770002e-10);
    v_t r = hi - lo, z = r * r;
    v_t c = r - z * (SPLAT(1.66666666666666019037e-01) + z * (SPLAT(-2.77777777770155933842e-03)
            + z * (SPLAT(6.61375632143793436117e-05) + z * (SPLAT(-1.65339022054652515390e-06)
            + z * SPLAT(4.13813679705723846039e-08)))));
    v_t y = vexp2i(k, ONE - ((lo - (r * c) / (TWO - c)) - hi));
    y = SELECT(x > SPLAT(7.09782712893383973096e+02), SPLAT(INFINITY), y);
    return SELECT(x < SPLAT(-7.45133219101941108420e+02), ZERO, y);
}

/* fdlibm's e_log: x = 2^k m, m in [sqrt(1/2), sqrt(2)), log(m) = log(1 + f) from s = f/(2 + f) */
static inline v_t vlog(v_t x)
{
    m_t tiny = (x < SPLAT(0x1p-1022)) & (x > ZERO);
    v_t xs = SELECT(tiny, x * SPLAT(0x1p54), x);
    u_t u = BITS(xs);
    v_t m = REAL((u & 0xfffffffffffffUL) | 0x3ff0000000000000UL);
    m_t half = m > SPLAT(0x1.6a09e667f3bcdp+0);
    m = SELECT(half, m * SPLAT(0.5), m);
    m_t n = (m_t)((u >> 52) & 0x7ff) - 1023 - (tiny & 54) - half;    /* half is -1 where set */
    v_t k = REAL(BITS(MAGIC) + (u_t)n) - MAGIC;
    v_t f = m - ONE, hfsq = SPLAT(0.5) * f * f, s = f / (TWO + f), z = s * s, w = z * z;
    v_t t1 = w * (SPLAT(3.999999999940941908e-01) + w * (SPLAT(2.222219843214978396e-01)
             + w * SPLAT(1.531383769920937332e-01)));
    v_t t2 = z * (SPLAT(6.666666666666735130e-01) + w * (SPLAT(2.857142874366239149e-01)
             + w * (SPLAT(1.818357216161805012e-01) + w * SPLAT(1.479819860511658591e-01))));
    v_t y = k * SPLAT(6.93147180369123816490e-01) - ((hfsq - (s * (hfsq + t2 + t1)
            + k * SPLAT(1.90821492927058770002e-10))) - f);
    y = SELECT(x == ZERO, SPLAT(-INFINITY), y);
    y = SELECT(x < ZERO, SPLAT(NAN), y);
    return SELECT((x == SPLAT(INFINITY)) | (x != x), x, y);
}

/* C99's pow: exp(b log|a|), the sign of (-1)^b for a whole-number b, NaN for a < 0 and any other
 * finite b; 1 for b = 0, a = 1 and (a, |b|) = (-1, inf) */
static inline v_t vpow(v_t a, v_t b)
{
    v_t y = vexp(b * vlog(vabs(a))), bb = vabs(b), hb = SPLAT(0.5) * bb;
    m_t whole = (bb >= SPLAT(0x1p52)) | (((bb + SPLAT(0x1p52)) - SPLAT(0x1p52)) == bb);
    m_t odd = whole & (hb < SPLAT(0x1p52)) & (((hb + SPLAT(0x1p52)) - SPLAT(0x1p52)) != hb);
    y = REAL(BITS(y) ^ (BITS(a) & SIGN & (u_t)odd));
    y = SELECT((a < ZERO) & (a != SPLAT(-INFINITY)) & ~whole, SPLAT(NAN), y);
    return SELECT((b == ZERO) | (a == ONE) | ((a == -ONE) & (bb == SPLAT(INFINITY))), ONE, y);
}
"""


@dataclass(frozen=True)
class Target:
    """How the kernel is vectorised: lanes (doubles per vector), the compiler flags that enable
    the instructions, and whether sin, cos, exp, log and pow are :data:`VECTOR_MATH`'s (the same
    bits on every machine) or libm's lane by lane (CasADi's bits on this machine)."""
    lanes: int
    flags: tuple = ()
    vector_math: bool = True


#: Instruction sets by name: the flags that enable them and their natural lane width.
ISAS = {"sse2": ((), 2), "avx2": (("-mavx2",), 4), "avx512": (("-mavx512f",), 8)}


def compile_shared(*args, **kwargs):
    """numeric.compile_shared, imported when a kernel is first built: numeric imports SymPy, which
    a simulate answered from the cache must not load (scenario's pulse imports this module)."""
    from .numeric import compile_shared as compile
    return compile(*args, **kwargs)


_SMALLEST_NORMAL, _SQRT2 = float.fromhex("0x1p-1022"), float.fromhex("0x1.6a09e667f3bcdp+0")
_MAGIC = float.fromhex("0x1.8p52")   # VECTOR_MATH's MAGIC: x + MAGIC rounds x to an integer in the low bits


def exp(x) -> np.ndarray:
    """VECTOR_MATH's vexp in numpy float64, operation for operation (fdlibm's e_exp: + - * /
    and bit operations, each an IEEE-rounded ufunc, none fused), so the same bits as the kernel
    and on every machine. numpy's np.exp is not: on an AVX-512 CPU it dispatches to SIMD code
    whose last bit differs from glibc's, which AVX2 CPUs use (case 2's pulse took it)."""
    x = np.asarray(x, dtype=float)
    xc = np.where(x > 709.8, 709.8, x)
    xc = np.where(xc < -745.2, -745.2, xc)
    k = (xc * 1.44269504088896338700e+00 + _MAGIC) - _MAGIC
    hi, lo = xc - k * 6.93147180369123816490e-01, k * 1.90821492927058770002e-10
    r = hi - lo
    z = r * r
    c = r - z * (1.66666666666666019037e-01 + z * (-2.77777777770155933842e-03
                 + z * (6.61375632143793436117e-05 + z * (-1.65339022054652515390e-06
                 + z * 4.13813679705723846039e-08))))
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    n = (np.ascontiguousarray(k + _MAGIC).view(np.int64) & 0xfffffffffffff) - (1 << 51)
    n1 = n >> 1
    n2 = n - n1
    with np.errstate(over="ignore", invalid="ignore"):   # as the C: inf past the top, NaN in NaN
        y = y * ((n1 + 1023) << 52).view(float) * ((n2 + 1023) << 52).view(float)
    y = np.where(x > 7.09782712893383973096e+02, np.inf, y)
    return np.where(x < -7.45133219101941108420e+02, 0.0, y)


def log(x) -> np.ndarray:
    """VECTOR_MATH's vlog in numpy float64, operation for operation (fdlibm's e_log, as exp
    above), so the same bits as the kernel and on every machine, where np.log may take SIMD
    code whose last bit differs (the verdicts' limit-cycle fit takes it)."""
    x = np.asarray(x, dtype=float)
    tiny = (x < _SMALLEST_NORMAL) & (x > 0.0)
    with np.errstate(over="ignore", invalid="ignore"):   # the lanes where() throws away
        u = np.ascontiguousarray(np.where(tiny, x * 2.0 ** 54, x)).view(np.uint64)
    m = ((u & np.uint64(0xfffffffffffff)) | np.uint64(0x3ff0000000000000)).view(float)
    half = m > _SQRT2
    m = np.where(half, m * 0.5, m)
    k = (((u >> np.uint64(52)) & np.uint64(0x7ff)).astype(np.int64) - 1023
         - np.where(tiny, 54, 0) + half).astype(float)         # a whole number: exact
    f = m - 1.0
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (3.999999999940941908e-01 + w * (2.222219843214978396e-01
              + w * 1.531383769920937332e-01))
    t2 = z * (6.666666666666735130e-01 + w * (2.857142874366239149e-01
              + w * (1.818357216161805012e-01 + w * 1.479819860511658591e-01)))
    y = k * 6.93147180369123816490e-01 - ((hfsq - (s * (hfsq + t2 + t1)
                                                   + k * 1.90821492927058770002e-10)) - f)
    y = np.where(x == 0.0, -np.inf, y)
    y = np.where(x < 0.0, np.nan, y)
    return np.where((x == np.inf) | (x != x), x, y)


def host_target(vector_math: bool = True) -> Target:
    """The widest vectors this processor runs: AVX-512 (8 lanes), AVX2 (4), else SSE2 (2).
    The width changes the speed only, never a bit of the results (with vector_math=True).

    The environment variable TWSBGEN_KERNEL=ISA[:LANES] (ISA one of sse2, avx2, avx512; LANES a
    power of two from 1 to 16) chooses another, for checking that claim on one machine."""
    forced = os.environ.get("TWSBGEN_KERNEL", "").strip()
    if forced:
        isa, _, lanes = forced.partition(":")
        if isa not in ISAS or not (lanes == "" or lanes in ("1", "2", "4", "8", "16")):
            raise TwsbError(f"TWSBGEN_KERNEL={forced!r}: expected ISA[:LANES], ISA one of "
                            f"{', '.join(ISAS)}, LANES 1, 2, 4, 8 or 16")
        flags, natural = ISAS[isa]
        return Target(int(lanes) if lanes else natural, flags, vector_math)
    flags, lanes = ISAS[runnable_isas()[-1]]
    return Target(lanes, flags, vector_math)


def runnable_isas() -> list:
    """The instruction sets of ISAS this processor runs, narrowest first: SSE2, and AVX2 and
    AVX-512 where x86-64 Linux's /proc/cpuinfo lists them."""
    cpu = ""
    if platform.machine() in ("x86_64", "AMD64") and platform.system() == "Linux":
        try:
            cpu = Path("/proc/cpuinfo").read_text()
        except OSError:
            pass
    return ["sse2"] + [isa for isa, flag in (("avx2", " avx2"), ("avx512", " avx512f"))
                       if flag in cpu]


def _literal(value: float) -> str:
    """A C double literal of exactly ``value`` (hexadecimal: no decimal rounding)."""
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    return float(value).hex()


def _dense_columns(function: ca.Function):
    """Rows of each input and output; refuses matrices and sparse vectors."""
    def rows(sparsity):
        if sparsity.size2() != 1 or not sparsity.is_dense():
            raise UnsupportedOperation("the kernel takes dense column vectors only")
        return sparsity.size1()
    return ([rows(function.sparsity_in(i)) for i in range(function.n_in())],
            [rows(function.sparsity_out(i)) for i in range(function.n_out())])


def _shared_divisors(instructions) -> set:
    """The instructions (numbers) whose value divides two or more times, e.g. the determinant
    of the mass matrix in each RK4 stage's solve; instructions: (op, args, outs) in order."""
    defined, uses = {}, {}
    for k, (op, args, outs) in enumerate(instructions):
        if op == ca.OP_DIV:
            d = defined[args[1]]      # the instruction that last wrote the divisor's variable
            uses[d] = uses.get(d, 0) + 1
        if op != ca.OP_OUTPUT:
            defined[outs[0]] = k
    return {d for d, n in uses.items() if n > 1}


def _fixed_only(instructions, fixed_inputs) -> set:
    """The instructions (numbers) whose value depends on the inputs ``fixed_inputs`` (the same
    for every period of a run) and constants only."""
    defined, fixed = {}, set()
    for k, (op, args, outs) in enumerate(instructions):
        if op == ca.OP_OUTPUT:
            continue
        if (op == ca.OP_CONST or (op == ca.OP_INPUT and args[0] in fixed_inputs)
                or (op not in (ca.OP_INPUT, ca.OP_CONST)
                    and all(defined[v] in fixed for v in args[:2 if op in _BINARY else 1]))):
            fixed.add(k)
        defined[outs[0]] = k
    return fixed


def kernel_source(period: ca.Function, target: Target, per_step=(1, 2, 3)) -> str:
    """C for whole runs of ``period`` (an SX Function (carry, *inputs) -> (carry_next, y)),
    ``target.lanes`` runs per block.

    Input 0 is the carry (from the run's initial carry, then carry_next), the inputs numbered in
    ``per_step`` change every period, the others are the same for all periods of a run. The
    exported function::

        void twsb_batch_run(long runs, long steps, long *next_block, long blocks,
                            const double *const *in, const long *const *run_offset,
                            const long *step_stride, double *y)

    runs blocks of lanes runs, taking the next block number from ``*next_block`` (atomically:
    every thread of a call shares the counter, so a call from each thread runs all ``blocks``
    blocks between them with no return to Python in between); entry r of input i in period k of
    run n is in[i][run_offset[i][n] + k * step_stride[i] + r] (runs with one offset share it: a
    block whose lanes all share a per-period input loads each entry once); output 1's
    entry r is y[(r * runs + n) * steps + k] (ny rows of runs x steps, run after run). A block's
    lanes past the last run repeat the last run and are not written.
    """
    if not period.is_a("SXFunction"):
        raise UnsupportedOperation("the kernel is printed from an SX function")
    in_rows, out_rows = _dense_columns(period)
    if len(out_rows) != 2 or in_rows[0] != out_rows[0]:
        raise UnsupportedOperation("the period function must map (carry, ...) to (carry_next, y)")
    vector = dict(_VECTOR)
    if target.vector_math:
        vector.update(_OWN_MATH)
    instructions = [(period.instruction_id(k), period.instruction_input(k),
                     period.instruction_output(k)) for k in range(period.n_instructions())]
    shared = _shared_divisors(instructions) if target.vector_math else set()
    fixed = _fixed_only(instructions, [i for i in range(1, len(in_rows)) if i not in per_step])
    # The instructions computed from the fixed inputs alone (parameter products, a pow and a
    # sqrt of gains) run once per block, in setup(), into h[]; the period reads them there.
    # Constants and input loads stay in the period too (as cheap as reading h).
    hoisted = {k: n for n, k in enumerate(k for k in sorted(fixed)
                                          if instructions[k][0] not in (ca.OP_CONST, ca.OP_INPUT))}
    setup, body = [], []
    for lines, part in ((setup, "setup"), (body, "period")):
        defined, inverted, angles = {}, set(), set()

        def var(v):
            """The C expression of work variable v as read here."""
            d = defined[v]
            return f"h[{hoisted[d]}]" if part == "period" and d in hoisted else f"w[{v}]"
        for k, (op, args, outs) in enumerate(instructions):
            if part == "setup" and k not in fixed:
                continue
            if part == "period" and k in hoisted:
                defined[outs[0]] = k
                continue
            divisor = defined[args[1]] if op == ca.OP_DIV else None
            angle = defined[args[0]] if op in (ca.OP_SIN, ca.OP_COS) else None   # its writer
            a, b = (var(args[0]) if op not in (ca.OP_INPUT, ca.OP_CONST) else None,
                    var(args[1]) if op in _BINARY else "")
            if op != ca.OP_OUTPUT:
                defined[outs[0]] = k
            if divisor in shared:
                if divisor not in inverted:
                    inverted.add(divisor)
                    lines.append(f"v_t inv{divisor} = ONE / {b};")
                lines.append(f"w[{outs[0]}] = {a} * inv{divisor};")
            elif op in (ca.OP_SIN, ca.OP_COS) and target.vector_math:
                # the sin and the cos of one value (every pitch angle's) from one reduction
                if angle not in angles:
                    angles.add(angle)
                    lines.append(f"v_t sin{angle}, cos{angle};")
                    lines.append(f"vsincos({a}, &sin{angle}, &cos{angle});")
                lines.append(f"w[{outs[0]}] = {'sin' if op == ca.OP_SIN else 'cos'}{angle};")
            elif op == ca.OP_INPUT:
                lines.append(f"w[{outs[0]}] = a{args[0]}[{args[1]}];")
            elif op == ca.OP_OUTPUT:
                lines.append(f"r{outs[0]}[{outs[1]}] = {a};")
            elif op == ca.OP_CONST:
                lines.append(f"w[{outs[0]}] = SPLAT({_literal(period.instruction_constant(k))});")
            elif op in vector:
                lines.append(f"w[{outs[0]}] = {vector[op].format(a=a, b=b)};")
            elif op in _LANEWISE:
                lane = _LANEWISE[op].format(a=f"{a}[j]", b=f"{b}[j]" if b else "")
                lines.append(f"for (j = 0; j < W; j++) w[{outs[0]}][j] = {lane};")
            else:
                raise UnsupportedOperation(f"no kernel printing for CasADi's {_NAMES.get(op, op)}")
            if part == "setup" and k in hoisted:
                lines.append(f"h[{hoisted[k]}] = w[{outs[0]}];")
    W = target.lanes
    n_in, ny, nc = len(in_rows), out_rows[1], in_rows[0]
    params = ", ".join([f"v_t *restrict a{i}" for i in range(n_in)]
                       + ["v_t *restrict r0", "v_t *restrict r1", "const v_t *restrict h"])
    fixed_arrays = [i for i in range(1, n_in) if i not in per_step]
    setup_params = ", ".join([f"const v_t *restrict a{i}" for i in fixed_arrays]
                             + ["v_t *restrict h"])
    n_h = max(len(hoisted), 1)
    # a per-period input that every run shares (the scenario's reference, its disturbance
    # unless scaled run by run) is one broadcast per entry, not W scalar copies
    loads = "\n".join(
        f"            if (shared[{i}]) for (r = 0; r < {in_rows[i]}; r++) "
        f"a{i}[r] = SPLAT(in[{i}][base[{i}][0] + k * step_stride[{i}] + r]);\n"
        f"            else for (r = 0; r < {in_rows[i]}; r++) for (j = 0; j < W; j++) "
        f"a{i}[r][j] = in[{i}][base[{i}][j] + k * step_stride[{i}] + r];"
        for i in range(1, n_in) if i in per_step)
    fixed = "\n".join(
        f"        for (r = 0; r < {in_rows[i]}; r++) for (j = 0; j < W; j++) "
        f"a{i}[r][j] = in[{i}][base[{i}][j] + r];"
        for i in range(1, n_in) if i not in per_step)
    arrays = "\n".join(f"        v_t a{i}[{max(in_rows[i], 1)}];" for i in range(1, n_in))
    names = ", ".join(["carry"] + [f"a{i}" for i in range(1, n_in)] + ["next", "out", "h"])
    setup_names = ", ".join([f"a{i}" for i in fixed_arrays] + ["h"])
    splat = ", ".join(["(c)"] * W)
    vector_math = VECTOR_MATH if target.vector_math else ""
    return f"""/* Whole closed-loop runs, {W} at a time: printed by twsbgen.batch_kernel from the
 * period function's {period.n_instructions()} CasADi instructions ({period.sz_w()} work variables). */
#include <math.h>
#include <string.h>

#define W {W}
typedef double v_t __attribute__((vector_size({8 * W})));   /* one double per run */
typedef long m_t __attribute__((vector_size({8 * W})));     /* a lane mask */
#define SPLAT(c) ((v_t){{{splat}}})
#define ZERO SPLAT(0.)
#define ONE SPLAT(1.)
#define TWO SPLAT(2.)
#define ABS (~(m_t)SPLAT(-0.))     /* every bit but the sign */
#define TRUTH(mask) ((v_t)((m_t)ONE & (mask)))

{vector_math}
/* fmin and fmax on W lanes at once where every libm agrees (a < b picks one; equal operands
 * have the same bits), libm's lane by lane where a lane has a NaN or +0 against -0 */
#define MINMAX(name, libm, pick) \
static inline v_t name(v_t a, v_t b) \
{{ \
    m_t odd = (a != a) | (b != b) | ((a == b) & (a == ZERO)), keep = pick; \
    long any = 0; \
    int j; \
    for (j = 0; j < W; j++) any |= odd[j]; \
    if (any) {{ \
        v_t r; \
        for (j = 0; j < W; j++) r[j] = libm(a[j], b[j]); \
        return r; \
    }} \
    return (v_t)(((m_t)a & keep) | ((m_t)b & ~keep)); \
}}
MINMAX(vfmin, fmin, a < b)
MINMAX(vfmax, fmax, a > b)

/* the {len(hoisted)} instructions that depend on the fixed inputs only, once per block */
static void setup({setup_params})
{{
    v_t w[{period.sz_w()}];
    int j;
    (void)j; (void)w;
{chr(10).join("    " + line for line in setup)}
}}

static void period({params})
{{
    v_t w[{period.sz_w()}];
    int j;
    (void)j;
{chr(10).join("    " + line for line in body)}
}}

void twsb_batch_run(long runs, long steps, long *next_block, long blocks,
                    const double *const *in, const long *const *run_offset,
                    const long *step_stride, double *y)
{{
    long b, k, r, base[{n_in}][W];
    int i, j, shared[{n_in}];
    while ((b = __atomic_fetch_add(next_block, 1, __ATOMIC_RELAXED)) < blocks) {{
        v_t carry[{nc}], next[{nc}], out[{ny}], h[{n_h}];
{arrays}
        for (i = 0; i < {n_in}; i++) {{
            shared[i] = 1;
            for (j = 0; j < W; j++) {{
                base[i][j] = run_offset[i][b * W + j < runs ? b * W + j : runs - 1];
                shared[i] &= base[i][j] == base[i][0];
            }}
        }}
        for (r = 0; r < {nc}; r++) for (j = 0; j < W; j++) carry[r][j] = in[0][base[0][j] + r];
{fixed}
        setup({setup_names});
        for (k = 0; k < steps; k++) {{
{loads}
            period({names});
            memcpy(carry, next, sizeof carry);
            for (j = 0; j < W && b * W + j < runs; j++)
                for (r = 0; r < {ny}; r++) y[(r * runs + b * W + j) * steps + k] = out[r][j];
        }}
    }}
}}
"""


class BatchKernel:
    """The compiled kernel of one period function, called on numpy arrays.

    Parameters
    ----------
    period : casadi.Function
        The SX period function (carry, ref, xi, noise, cp, p) -> (carry_next, y) of
        ClosedLoop.period_graph; ref, xi, noise change every period.
    target : Target
        Lanes, instruction set and vector math (default: :func:`host_target`).
    """

    def __init__(self, period: ca.Function, target: Target | None = None, per_step=(1, 2, 3)):
        self.target = host_target() if target is None else target
        self.lanes = self.target.lanes
        self.per_step = tuple(per_step)
        self.in_rows, self.out_rows = _dense_columns(period)
        self.source = _cached_source(period, self.target, self.per_step)
        self._library = _load(self.source, KERNEL_FLAGS + self.target.flags, ("-lm",))
        self._run = self._library.twsb_batch_run
        self._run.restype = None
        self._run.argtypes = ([ctypes.c_long, ctypes.c_long, ctypes.c_void_p, ctypes.c_long]
                              + [ctypes.c_void_p] * 4)
        self._pools = {}
        self._lock = threading.Lock()

    def __call__(self, steps: int, count: int, threads: int, inputs) -> np.ndarray:
        """y (ny x steps*count, run after run) of ``count`` runs of ``steps`` periods on
        ``threads`` threads. inputs: one 2-D array per input of the period function, each either
        one run's columns (1, or ``steps`` for the per-period inputs: shared by every run) or
        ``count`` runs side by side, as ClosedLoop.batch_call takes them."""
        return self.start(steps, count, threads, inputs, eager=False)()

    def start(self, steps: int, count: int, threads: int, inputs, eager: bool = True,
              picks=None):
        """:meth:`__call__` begun: ``threads - 1`` helper threads take blocks now (``eager``;
        else only as many as the calling thread leaves over), and the function returned takes
        the blocks left in the calling thread, waits for the helpers and returns y. Between the
        two the calling thread is free for other work (tune's margins, another case's metrics)
        while the helpers run; which thread runs a block changes no bit.

        ``picks``: per input, None or (count,) ints: run n reads the picks[i][n]-th group of
        one run's columns of input i (runs of several scenarios in one call, no copy per run)."""
        n_in = len(self.in_rows)
        picks = [None] * n_in if picks is None else list(picks)
        arrays, offsets, step_stride = [], [], np.zeros(n_in, np.int64)
        for i, (a, rows, pick) in enumerate(zip(inputs, self.in_rows, picks)):
            a = np.asfortranarray(np.asarray(a, float).reshape(rows, -1, order="F"))
            columns = steps if i in self.per_step else 1
            if pick is not None:
                pick = np.asarray(pick, np.int64)
                if pick.shape != (count,) or pick.min() < 0 or (pick.max() + 1) * columns > a.shape[1]:
                    raise TwsbError(f"batch input {i}: its picks name column groups it does not have")
                offset = pick * (rows * columns)
            elif a.shape[1] in (columns, columns * count):    # shared, or one group a run
                offset = np.arange(count, dtype=np.int64) * (rows * columns * (a.shape[1] > columns))
            else:
                raise TwsbError(f"batch input {i} has {a.shape[1]} columns; expected {columns} "
                                f"or {columns * count}")
            step_stride[i] = rows if i in self.per_step else 0
            arrays.append(a if a.size else np.zeros((1, 1)))
            offsets.append(np.ascontiguousarray(offset))
        pointers = (ctypes.c_void_p * n_in)(*[a.ctypes.data for a in arrays])
        run_offset = (ctypes.c_void_p * n_in)(*[o.ctypes.data for o in offsets])
        y = np.empty((self.out_rows[1], count * steps))
        blocks = -(-count // self.lanes)
        # Each thread takes blocks from one counter until none is left, inside C: a thread that
        # falls behind (a shared machine) takes fewer, and no thread waits for the GIL between
        # blocks (which thread runs a block changes no bit).
        next_block = np.zeros(1, np.int64)

        def work(arrays=arrays, offsets=offsets):   # (holds the inputs while a helper runs)
            self._run(count, steps, next_block.ctypes.data, blocks, ctypes.addressof(pointers),
                      ctypes.addressof(run_offset), step_stride.ctypes.data, y.ctypes.data)
        # The calling thread works too when it waits: on a loaded machine a helper may wake
        # late, and the call then costs what one thread costs instead of waiting for it.
        wanted = min(threads - 1, blocks) if eager else min(threads, blocks) - 1
        helpers = [self._pool(threads - 1).submit(work) for _ in range(wanted)]

        def finish():
            work()
            for helper in helpers:
                helper.result()
            return y
        return finish

    def _pool(self, threads):
        """A pool of ``threads`` helper threads, kept for later calls (a forked child makes its own:
        threads do not survive fork)."""
        key = (os.getpid(), threads)
        with self._lock:
            if key not in self._pools:
                self._pools[key] = ThreadPoolExecutor(threads, thread_name_prefix="twsb-batch")
            return self._pools[key]


def _cached_source(period, target, per_step) -> str:
    """:func:`kernel_source`, from the disk cache (kind "kernels") when the same period function
    (its CasADi serialisation), target and printer (this file) printed it before: printing
    walks every instruction in Python (about 25 ms a period function, four per campaign)."""
    from . import cache
    from .version import __version__
    return cache.remember("kernels", (__version__, period.serialize(), repr(target),
                                      repr(tuple(per_step)), *cache.sources(__name__)),
                          lambda: kernel_source(period, target, per_step))


_LIBRARIES = {}


def _load(source, flags, libraries):
    """The kernel library of ``source``: loaded once per process, compiled once per cache."""
    key = (source, flags, libraries)
    if key not in _LIBRARIES:
        payload = compile_shared(source, "twsb_batch", flags, libraries)
        with tempfile.TemporaryDirectory(prefix="twsbgen-kernel-") as folder:
            path = Path(folder) / "twsb_batch.so"
            path.write_bytes(payload)
            _LIBRARIES[key] = ctypes.CDLL(str(path))   # mapped now: the file may go
    return _LIBRARIES[key]


def build(period: ca.Function) -> BatchKernel | None:
    """The kernel of ``period`` for this machine, or None when there is none to have: no C
    compiler, an operation the printer does not know (a bad TWSBGEN_KERNEL is an error)."""
    target = host_target()
    try:
        return BatchKernel(period, target)
    except (TwsbError, UnsupportedOperation, RuntimeError):
        return None
