"""Issue 14, item 1: the emitted C's twsb_powf. Its error bounds (fastpow.TABLE_BOUND for the
step's exponents, which have tables, fastpow.bound for the general path; stated in the generated
header) hold over a sweep of float32 magnitudes in [1e-6, 1e3] for the laws' exponents on the
host build, and FAR_BOUND beyond the tables' octaves; the qemu build computes the same bits (so
the bounds hold there too); 0, subnormals, infinities, NaN and negatives give what numpy's
power gives; the Python references' port computes the C's bits; and controllers that use it
agree with their reference in QEMU."""

import numpy as np
import pytest
import sympy as sp

from conftest import EXAMPLES, require_tool
import harness as verify
from twsbgen.codegen import fastpow
from twsbgen.codegen.render import generate
from twsbgen.spec import load_controller, load_robot

# c - 1 (ANPD), 1 - c (the experiment's step divides by |e|^0.9 and |e|^0.7) and c (NPD) for
# the paper's c1 0.5, c2 1.1, the experiment's 0.1 and 0.3, and exponents across the range the
# printer serves.
EXPONENTS = ["-9/10", "-7/10", "9/10", "1/10", "3/10", "11/10", "-0.999", "0.01", "0.7", "1.3",
             "1.9", "1.999", "0.123456"]
SPECIALS = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, -1.0, -1e-3, 1e-45, 1e-40, 1.1754942e-38,
                     1.1754944e-38, 3.4e38, 1e30, 1e-30, 1.0, 2.0, 0.5], dtype=np.float32)
STRIDE = 97   # every 97th float32 in [1e-6, 1e3]: 2.6 million magnitudes
# The table path beyond the tables' octaves (x = 2^(32 s) y, the scaling by 2^(32 s a) rounded
# once more), normal results: measured at most 1.68e-7 on every 9973rd float.
FAR_BOUND = 2.0e-7
PATHS = ["table", "general"]


def sweep_values(stride=STRIDE):
    low, high = (np.float32(v).view(np.uint32) for v in fastpow.MAGNITUDES)
    return np.arange(low, high + 1, stride, dtype=np.uint32).view(np.float32)


def printed(exponent):
    return verify.printed_power(exponent)


@pytest.fixture(scope="module")
def host_libraries(tmp_path_factory):
    """path -> the host build: every exponent with its table (as in the step), or none (init's
    powers: the general path)."""
    require_tool("gcc")
    return {path: verify.fast_pow_library(tmp_path_factory.mktemp(f"fast_pow_{path}"), EXPONENTS,
                                          tables=path == "table")
            for path in PATHS}


def exact_power(x, exponent):
    a = float(np.float32(float(sp.Rational(exponent) if "." not in exponent else exponent)))
    with np.errstate(all="ignore"):
        return np.power(x.astype(np.float64), a), a


@pytest.mark.slow
@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("which, exponent", list(enumerate(EXPONENTS)))
def test_error_bound_holds_over_the_magnitudes_on_the_host(host_libraries, path, which, exponent):
    x = sweep_values()
    got = host_libraries[path](which, x)
    want, a = exact_power(x, exponent)
    relative = np.abs(got.astype(np.float64) - want) / want
    stated = fastpow.TABLE_BOUND if path == "table" else fastpow.bound(a)
    assert stated <= fastpow.bound(a)     # the header's per-exponent bound holds on either path
    assert relative.max() <= stated, (a, x[relative.argmax()], relative.max())
    assert relative.max() > 1e-8          # a real approximation, not a libm call
    assert "powf(" not in printed(exponent).replace("twsb_powf(", "")


@pytest.mark.parametrize("which, exponent", list(enumerate(EXPONENTS)))
def test_tables_hold_beyond_their_octaves(host_libraries, which, exponent):
    """Every 9973rd positive normal float outside the tables' octaves: normal results within
    FAR_BOUND, subnormal ones within that and one subnormal step (2^-149), overflow inf."""
    tiny, huge = (int(np.float32(v).view(np.uint32)) for v in (1.1754944e-38, 3.4028235e38))
    bits = np.arange(tiny, huge + 1, 9973, dtype=np.uint32)
    x = bits.view(np.float32)
    low, high = 2.0 ** fastpow.LOW_OCTAVE, 2.0 ** (fastpow.LOW_OCTAVE + fastpow.OCTAVES)
    x = x[(x < low) | (x >= high)]
    got = host_libraries["table"](which, x).astype(np.float64)
    want, a = exact_power(x, exponent)
    normal = (want >= 1.1754944e-38) & (want <= 3.4028235e38)
    relative = np.abs(got[normal] - want[normal]) / want[normal]
    assert relative.max() <= FAR_BOUND, (a, x[normal][relative.argmax()], relative.max())
    small = want < 1.1754944e-38
    assert np.all(np.abs(got[small] - want[small]) <= FAR_BOUND * want[small] + 2.0 ** -149)
    assert np.all(got[want >= 3.4028236e38] == np.inf)     # past the overflow threshold


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("which, exponent", list(enumerate(EXPONENTS)))
def test_special_values_match_numpy_power(host_libraries, path, which, exponent):
    got = host_libraries[path](which, SPECIALS)
    _, a = exact_power(SPECIALS, exponent)
    with np.errstate(all="ignore"):
        want = np.power(SPECIALS, np.float32(a))
    same_class = (np.isnan(got) == np.isnan(want)) & (np.isinf(got) == np.isinf(want))
    assert same_class.all(), list(zip(SPECIALS[~same_class], got[~same_class], want[~same_class]))
    finite = np.isfinite(want)
    assert np.all(np.abs(got[finite] - want[finite]) <= 3e-7 * np.abs(want[finite]) + 1e-45)
    assert np.array_equal(np.signbit(got[finite]), np.signbit(want[finite]))


@pytest.mark.parametrize("path", PATHS)
def test_the_python_reference_computes_the_c_bits(host_libraries, path):
    """The references' twsb_powf (templates/python/fast_pow.py.j2) is the C's line by line: the
    same bits, both paths, on floats across the whole positive range (inside and beyond the
    tables' octaves, subnormals), the magnitude sweep and the special values. A law whose gain
    is unbounded at e = 0 (NPD) turns any last-bit difference into another command."""
    from twsbgen.codegen.render import fast_pow_reference
    printer = verify._power_printer()
    for e in EXPONENTS:
        printer.expression(verify._power(e))
    reference = fast_pow_reference(sorted(printer.powers_used) if path == "table" else ())
    rng = np.random.default_rng(14)
    x = np.concatenate([rng.integers(1, 0x7f800000, 600, dtype=np.uint32).view(np.float32),
                        sweep_values(stride=1_000_003), SPECIALS])
    for which, exponent in enumerate(EXPONENTS):
        _, a = exact_power(x[:1], exponent)
        with np.errstate(all="ignore"):
            want = host_libraries[path](which, x)
            got = np.array([reference.twsb_powf(v, a) for v in x], dtype=np.float32)
        differ = got.view(np.uint32) != want.view(np.uint32)
        differ &= ~(np.isnan(got) & np.isnan(want))
        assert not differ.any(), (exponent, x[differ][:5], got[differ][:5], want[differ][:5])


def test_printer_uses_fast_pow_only_where_it_is_accurate():
    assert printed("1/10") == "twsb_powf(x, 0.1F)"
    assert printed("11/10") == "twsb_powf(x, 1.1F)"
    assert printed("-1/2") == "(1.0F/sqrtf(x))"                   # half integers keep sqrtf
    assert "powf(x, 2.5F)" not in printed("5/2") and "sqrtf" in printed("5/2")
    assert printed("27/10") == "powf(x, 2.7F)"                     # outside (-1, 2]: powf
    assert printed("-3/2").count("sqrtf") == 1


QEMU_MAIN = """/* Sweep twsb_powf on the target: a hash of every result's bits, and the specials. */
#include <stdio.h>
#include <stdlib.h>
#include "sweep.c"

extern void initialise_monitor_handles(void);

int main(void)
{{
    initialise_monitor_handles();   /* the board's Reset_Handler skips rdimon's crt0 */
    static const float specials[] = {{ {specials} }};
    for (int which = 0; which < {count}; which++) {{
        uint64_t hash = 1469598103934665603ull;  /* FNV-1a over the result bits */
        for (uint32_t bits = {low}u; bits <= {high}u; bits += {stride}u) {{
            twsb_float_bits_t in, out;
            in.bits = bits;
            out.value = twsb_test_power(which, in.value);
            hash = (hash ^ out.bits) * 1099511628211ull;
        }}
        printf("%d %llu", which, (unsigned long long)hash);
        for (unsigned i = 0; i < sizeof specials / sizeof specials[0]; i++) {{
            twsb_float_bits_t out;
            out.value = twsb_test_power(which, specials[i]);
            printf(" %lu", (unsigned long)out.bits);
        }}
        printf("\\n");
    }}
    exit(0);   /* the startup code idles after main returns; exit ends QEMU */
}}
"""


@pytest.mark.slow
@pytest.mark.qemu
@pytest.mark.parametrize("path", PATHS)
def test_qemu_computes_the_same_bits_as_the_host(host_libraries, tmp_path, path):
    """The host's sweep source built for the target with the boards' flags: the same result
    bits for every exponent over magnitudes of every octave (beyond the tables' octaves too)
    and the specials."""
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    require_tool("make")
    spec = load_robot(EXAMPLES / "paper_sim.toml")
    controller = load_controller(EXAMPLES / "paper_ga_gains.toml")
    stride = 160009       # about 13,300 magnitudes per exponent, every octave of the floats
    low, high = 1, 0x7f7fffff
    specials = ", ".join(verify.c_float_literal(v) for v in SPECIALS)
    folder, rows = verify.run_qemu_main(
        spec, controller, tmp_path / "qemu",
        QEMU_MAIN.format(specials=specials, count=len(EXPONENTS), low=low, high=high,
                         stride=stride),
        {"sweep.c": verify.fast_pow_source_for(EXPONENTS, path == "table")})
    assert "TWSB_POWF_INLINE float twsb_powf(" in (folder / "twsb_controller.c").read_text()
    assert "twsb_pow_table_0 TWSB_TABLE = {" in (folder / "twsb_controller.c").read_text()  # c2 - 1 = 0.1
    assert len(rows) == len(EXPONENTS)
    x = np.arange(low, high + 1, stride, dtype=np.uint32).view(np.float32)
    for which, row in enumerate(rows):
        assert int(row[0]) == which
        assert int(row[1]) == verify.fnv_hash(host_libraries[path](which, x)), EXPONENTS[which]
        target = np.array([int(v) for v in row[2:]], dtype=np.uint32).view(np.float32)
        host = host_libraries[path](which, SPECIALS)
        assert np.array_equal(target.view(np.uint32), host.view(np.uint32)), EXPONENTS[which]


@pytest.mark.slow
@pytest.mark.qemu
@pytest.mark.parametrize("robot, gains", [("paper_sim", "paper_ga_gains"),
                                          ("experiment", "experiment_gains")])
def test_controllers_with_fast_pow_agree_with_the_reference_in_qemu(tmp_path, robot, gains):
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    require_tool("make")
    spec = load_robot(EXAMPLES / f"{robot}.toml")
    controller = load_controller(EXAMPLES / f"{gains}.toml")
    result = generate(spec, controller)
    assert "twsb_powf(" in result.controller["twsb_controller.c"]
    assert "powf(" not in result.controller["twsb_controller.c"].replace("twsb_powf(", "")
    vectors, bad, (torques, status, _), (want_t, want_s) = verify.qemu_against_reference(
        spec, controller, result.reference["twsb_controller_ref.py"], tmp_path, 3000, 5)
    assert len(bad) == 0, f"{len(bad)} disagree; first {vectors[bad[0]]}"
    assert np.array_equal(status, want_s)
