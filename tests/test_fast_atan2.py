"""Issue 28: the firmware's atan2 (twsb_atan2f, templates/c/fast_atan2.c.j2), so the estimator's C
equals its Python reference bit for bit on any machine (libm's atan2f and numpy's float32
arctan2 agreed to an ulp at best). Its error bound (fastatan2.MAX_ULP) holds over pairs of every
magnitude and angle, with the fused and the AVR's split multiply-add; C99's special values; the
Python port computes the C's bits; the qemu build the host's."""

import numpy as np
import pytest

from conftest import EXAMPLES, require_tool
import harness as verify
from twsbgen.codegen import fastatan2
from twsbgen.codegen.render import fast_atan2_reference, fast_atan2_source
from twsbgen.spec import load_controller, load_robot

INF, NAN, PI = np.inf, np.nan, np.pi
# C99 F.9.1.4's special cases (zeros' signs, infinities, NaNs) and extremes; numpy's double
# arctan2 follows C99, so it is the expected value of each
SPECIALS = [(0.0, 1.0), (-0.0, 1.0), (0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0),
            (0.0, -1.0), (-0.0, -1.0), (1.0, 0.0), (1.0, -0.0), (-1.0, 0.0), (-1.0, -0.0),
            (1.0, INF), (-1.0, INF), (1.0, -INF), (-1.0, -INF), (INF, 1.0), (-INF, -1.0),
            (INF, INF), (-INF, INF), (INF, -INF), (-INF, -INF), (1e-45, 3.4e38), (3.4e38, 3.4e38),
            (-3.4e38, -3.0e38), (3.4e38, 1e-45), (1e-45, -1e-45), (NAN, 1.0), (1.0, NAN),
            (NAN, NAN), (INF, NAN)]


@pytest.fixture(scope="module")
def host_atan2(tmp_path_factory):
    require_tool("gcc")
    return verify.fast_atan2_library(tmp_path_factory.mktemp("fast_atan2"))


@pytest.fixture(scope="module")
def host_atan2_avr(tmp_path_factory):
    """The AVR's arithmetic on the host (its multiply-adds split)."""
    require_tool("gcc")
    return verify.fast_atan2_library(tmp_path_factory.mktemp("fast_atan2_avr"),
                                     extra_flags=verify.SPLIT_MADD_FLAGS)


def pairs(count, seed=1):
    """Pairs of every magnitude (e^-87 to e^88) at uniformly random angles, finite."""
    rng = np.random.default_rng(seed)
    angle, size = rng.uniform(-PI, PI, count), np.exp(rng.uniform(-87, 88, count))
    with np.errstate(over="ignore"):
        y, x = (size * np.sin(angle)).astype(np.float32), (size * np.cos(angle)).astype(np.float32)
    keep = np.isfinite(y) & np.isfinite(x)
    return y[keep], x[keep]


def ratios(stride):
    """Every stride-th float32 in [2^-30, 1]."""
    low, high = np.float32(2.0 ** -30).view(np.uint32), np.float32(1.0).view(np.uint32)
    return np.arange(low, high + 1, stride, dtype=np.uint32).view(np.float32)


@pytest.mark.parametrize("build", ["host_atan2", "host_atan2_avr"])
def test_error_bound_holds_at_every_magnitude_and_angle(request, build):
    run = request.getfixturevalue(build)
    y, x = pairs(2_000_000)
    error = verify.ulps(run(y, x), np.arctan2(y.astype(np.float64), x.astype(np.float64)))
    assert error.max() <= fastatan2.MAX_ULP, (y[error.argmax()], x[error.argmax()], error.max())
    assert error.max() > 0.5                                    # an approximation, measured
    t = ratios(97)
    big = np.float32(3e38)
    for yy, xx in ((t, np.float32(1)), (np.float32(1), t), (-t, np.float32(-1)), (t * big, big)):
        error = verify.ulps(run(yy, xx), np.arctan2(np.float64(yy), np.float64(xx)))
        assert error.max() <= fastatan2.MAX_ULP, error.max()


@pytest.mark.slow
def test_error_bound_holds_for_every_ratio(host_atan2, host_atan2_avr):
    """Every float32 ratio in [2^-30, 1], as fastatan2's comment reports (2.47 ulp). In chunks
    of 4 M (251 M ratios: the whole arrays took 2 GB and 48 s, the chunks 10 s), each chunk's
    exact angles and their float32 spacing computed once for both builds."""
    t, one = ratios(1), np.ones(1 << 22, dtype=np.float32)
    builds = (host_atan2, host_atan2_avr)
    worst = [0.0] * len(builds)
    for start in range(0, len(t), 1 << 22):
        chunk = t[start:start + (1 << 22)]
        exact = np.arctan2(np.float64(chunk), 1.0)
        spacing = np.spacing(exact.astype(np.float32)).astype(np.float64)     # verify.ulps's
        for k, run in enumerate(builds):
            error = np.abs(run(chunk, one[:len(chunk)]).astype(np.float64) - exact) / spacing
            worst[k] = max(worst[k], float(error.max()))
    assert max(worst) <= fastatan2.MAX_ULP, worst


@pytest.mark.parametrize("build", ["host_atan2", "host_atan2_avr"])
def test_special_values_are_c99s(request, build):
    y, x = (np.array(c, dtype=np.float32) for c in zip(*SPECIALS))
    want = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    got = request.getfixturevalue(build)(y, x)
    nan = np.isnan(want)
    assert np.all(np.isnan(got[nan]))
    assert np.array_equal(np.signbit(got[~nan]), np.signbit(want[~nan]))   # +-0 and +-pi
    assert verify.ulps(got[~nan], want[~nan]).max() <= fastatan2.MAX_ULP


@pytest.mark.parametrize("split", [False, True])
def test_the_python_port_computes_the_c_bits(host_atan2, host_atan2_avr, split):
    """templates/python/fast_atan2.py.j2 ports twsb_atan2f line by line: the references compute
    the C's bits (with the AVR's split multiply-add too), at the pitches a robot sees as well."""
    port = fast_atan2_reference()
    port.SPLIT_MADD = split
    rng = np.random.default_rng(5)
    pitch = rng.uniform(-0.6, 0.6, 2000)
    gravity = rng.normal(9.81, 0.5, 2000)
    y, x = pairs(3000, seed=7)
    y = np.concatenate([y, (-gravity * np.sin(pitch)).astype(np.float32),
                        np.array([c[0] for c in SPECIALS], dtype=np.float32)])
    x = np.concatenate([x, (gravity * np.cos(pitch)).astype(np.float32),
                        np.array([c[1] for c in SPECIALS], dtype=np.float32)])
    want = (host_atan2_avr if split else host_atan2)(y, x)
    got = np.array([port.twsb_atan2f(a, b) for a, b in zip(y, x)], dtype=np.float32)
    nan = np.isnan(want)
    assert np.array_equal(nan, np.isnan(got))
    assert np.array_equal(got[~nan].view(np.uint32), want[~nan].view(np.uint32))


GRID = np.array([0.0, -0.0, 1e-45, 1e-38, 3e-20, 1e-7, 0.0123, 0.4, 0.41421357, 0.41421358,
                 0.5, 0.99999994, 1.0, 1.0000001, 2.41421356, 3.0, 9.81, 123.456, 1e7, 2.0 ** 126,
                 3.4e38, np.inf, np.nan], dtype=np.float32)
GRID = np.concatenate([GRID, -GRID[2:]])
QEMU_MAIN = """/* twsb_atan2f on the target over a grid of pairs: one row of result bits per y. */
#include <stdio.h>
#include <stdlib.h>
#include "fast_atan2.h"

extern void initialise_monitor_handles(void);

int main(void)
{{
    initialise_monitor_handles();
    static const float grid[] = {{ {grid} }};
    const unsigned count = sizeof grid / sizeof grid[0];
    for (unsigned i = 0; i < count; i++) {{
        for (unsigned j = 0; j < count; j++) {{
            twsb_float_bits_t angle;
            angle.value = twsb_atan2f(grid[i], grid[j]);
            printf("%lu ", (unsigned long)angle.bits);
        }}
        printf("\\n");
    }}
    exit(0);
}}
"""


@pytest.mark.slow
@pytest.mark.qemu
def test_qemu_computes_the_same_bits_as_the_host(host_atan2, tmp_path):
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    require_tool("make")
    spec = load_robot(EXAMPLES / "paper_sim.toml")
    controller = load_controller(EXAMPLES / "anpd_gains.toml")
    header = "#include <math.h>\n#include <stdint.h>\n" + fast_atan2_source()
    grid = ", ".join(verify.c_float_literal(v) for v in GRID)
    _, rows = verify.run_qemu_main(spec, controller, tmp_path / "qemu", QEMU_MAIN.format(grid=grid),
                                   files={"fast_atan2.h": header})
    target = np.array([[int(v) for v in row] for row in rows], dtype=np.uint32)
    y, x = np.meshgrid(GRID, GRID, indexing="ij")
    assert np.array_equal(target, host_atan2(y, x).view(np.uint32))
