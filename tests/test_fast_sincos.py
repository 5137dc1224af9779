"""Issue 14, item 1: the emitted C's twsb_sinf / twsb_cosf (one twsb_sincosf for both). Their
error bound (fastsincos.MAX_ULP, stated in the generated header) holds over a sweep of float32
arguments of every magnitude on the host build, both reductions included; the qemu build
computes the same bits; NaN and infinities give NaN as sinf does; a law with sin and cos of one
argument makes one call; and the experiment's controller agrees with its reference in QEMU."""

import subprocess

import numpy as np
import pytest

from conftest import EXAMPLES, require_tool
import harness as verify
from twsbgen.codegen import fastsincos
from twsbgen import boards
from twsbgen.codegen.render import generate, generate_c
from twsbgen.spec import load_controller, load_robot

STRIDE = 1009     # every 1009th float32 >= 0 and its negative: 4.2 million arguments
SPECIALS = np.array([0.0, -0.0, 1e-45, -1e-45, 1e-30, 0.78539816, 0.78539819, 2.0 ** 17,
                     np.nextafter(np.float32(2.0 ** 17), np.float32(0)), 3.4028235e38,
                     -3.4028235e38, 1e10, 1e20, 1e30, -1e30, 355.0, 103993.0, 1.5707964,
                     3.1415927, -3.1415927, np.inf, -np.inf, np.nan], dtype=np.float32)


def sweep_values(stride=STRIDE):
    top = int(np.finfo(np.float32).max.view(np.uint32))
    x = np.arange(0, top + 1, stride, dtype=np.uint32).view(np.float32)
    return np.concatenate([x, -x])


@pytest.fixture(scope="module")
def host_sincos(tmp_path_factory):
    require_tool("gcc")
    return verify.fast_sincos_library(tmp_path_factory.mktemp("fast_sincos"))


@pytest.fixture(scope="module")
def host_sincos_avr(tmp_path_factory):
    """The AVR's arithmetic on the host (its polynomials' multiply-adds split)."""
    require_tool("gcc")
    return verify.fast_sincos_library(tmp_path_factory.mktemp("fast_sincos_avr"),
                                      extra_flags=verify.SPLIT_MADD_FLAGS)


BOUNDS = {"host_sincos": (fastsincos.SMALL_ULP, fastsincos.MAX_ULP),
          "host_sincos_avr": (fastsincos.AVR_SMALL_ULP, fastsincos.AVR_MAX_ULP)}


@pytest.mark.slow
@pytest.mark.parametrize("build", sorted(BOUNDS))
def test_error_bound_holds_for_every_magnitude_on_the_host(request, build):
    small_ulp, max_ulp = BOUNDS[build]
    x = sweep_values()
    sin_x, cos_x = request.getfixturevalue(build)(x)
    large = np.abs(x) >= fastsincos.SMALL
    for got, exact in ((sin_x, np.sin(x.astype(np.float64))), (cos_x, np.cos(x.astype(np.float64)))):
        error = verify.ulps(got, exact)
        assert error.max() <= max_ulp, (x[error.argmax()], error.max())
        assert error[~large].max() <= small_ulp, error[~large].max()
        assert error[large].max() > 0.5 and error[~large].max() > 0.5   # an approximation


def test_the_avrs_polynomials_round_twice_and_its_reduction_once(host_sincos, host_sincos_avr):
    """The AVR build differs from the fused one only in the polynomials: the same bits below
    2^-12 (no polynomial), different ones somewhere in [-pi/4, pi/4], and the specials alike."""
    x = np.linspace(-0.785, 0.785, 20001, dtype=np.float32)
    fused, split = host_sincos(x), host_sincos_avr(x)
    assert not np.array_equal(fused[0], split[0]) and not np.array_equal(fused[1], split[1])
    tiny = np.float32([1e-5, -3e-6, 0.0, -0.0])
    for a, b in zip(host_sincos(tiny), host_sincos_avr(tiny)):
        assert np.array_equal(a.view(np.uint32), b.view(np.uint32))
    finite = np.isfinite(SPECIALS)
    for got, f in zip(host_sincos_avr(SPECIALS), (np.sin, np.cos)):
        assert np.all(np.isnan(got[~finite]))
        assert verify.ulps(got[finite], f(SPECIALS[finite].astype(np.float64))).max() <= \
            fastsincos.AVR_MAX_ULP


def test_special_arguments(host_sincos):
    sin_x, cos_x = host_sincos(SPECIALS)
    finite = np.isfinite(SPECIALS)
    assert np.all(np.isnan(sin_x[~finite])) and np.all(np.isnan(cos_x[~finite]))
    exact_sin, exact_cos = np.sin(SPECIALS[finite].astype(np.float64)), np.cos(
        SPECIALS[finite].astype(np.float64))
    assert verify.ulps(sin_x[finite], exact_sin).max() <= fastsincos.MAX_ULP
    assert verify.ulps(cos_x[finite], exact_cos).max() <= fastsincos.MAX_ULP
    # sin keeps the sign of a zero and is x itself for tiny x; cos is 1 there
    assert np.array_equal(sin_x[:4].view(np.uint32), SPECIALS[:4].view(np.uint32))
    assert np.all(cos_x[:5] == 1.0)


QEMU_MAIN = """/* Sweep twsb_sinf / twsb_cosf on the target: hashes of the result bits, and the specials. */
#include <stdio.h>
#include <stdlib.h>
#define twsb_controller_init twsb_sweep_unused_init
#define twsb_controller_step twsb_sweep_unused_step
#define twsb_default_params twsb_sweep_unused_params
#include "twsb_controller.c"

extern void initialise_monitor_handles(void);

static uint64_t fnv(uint64_t hash, float value)
{{
    twsb_float_bits_t v;
    v.value = value;
    return (hash ^ v.bits) * 1099511628211ull;
}}

int main(void)
{{
    initialise_monitor_handles();
    static const float specials[] = {{ {specials} }};
    uint64_t hash_sin = 1469598103934665603ull;
    uint64_t hash_cos = 1469598103934665603ull;
    for (uint32_t bits = 0u; bits <= {top}u; bits += {stride}u) {{
        twsb_float_bits_t in;
        in.bits = bits;
        hash_sin = fnv(hash_sin, twsb_sinf(in.value));
        hash_cos = fnv(hash_cos, twsb_cosf(in.value));
        in.bits |= 0x80000000u;
        hash_sin = fnv(hash_sin, twsb_sinf(in.value));
        hash_cos = fnv(hash_cos, twsb_cosf(in.value));
    }}
    printf("%llu %llu\\n", (unsigned long long)hash_sin, (unsigned long long)hash_cos);
    for (unsigned i = 0; i < sizeof specials / sizeof specials[0]; i++) {{
        twsb_float_bits_t s, c;
        s.value = twsb_sinf(specials[i]);
        c.value = twsb_cosf(specials[i]);
        printf("%lu %lu\\n", (unsigned long)s.bits, (unsigned long)c.bits);
    }}
    exit(0);
}}
"""


@pytest.mark.slow
@pytest.mark.qemu
def test_qemu_computes_the_same_bits_as_the_host(host_sincos, tmp_path):
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    require_tool("make")
    spec = load_robot(EXAMPLES / "experiment.toml")
    controller = load_controller(EXAMPLES / "experiment_gains.toml")
    stride = 400009       # about 10,700 arguments and their negatives, every octave
    top = int(np.finfo(np.float32).max.view(np.uint32))
    specials = ", ".join(verify.c_float_literal(v) for v in SPECIALS)
    folder, rows = verify.run_qemu_main(spec, controller, tmp_path / "qemu", QEMU_MAIN.format(
        specials=specials, top=top, stride=stride))
    assert "TWSB_SINCOS_CONST uint64_t twsb_sincosf(" in (folder / "twsb_controller.c").read_text()
    assert len(rows) == 1 + len(SPECIALS)
    positive = np.arange(0, top + 1, stride, dtype=np.uint32).view(np.float32)
    x = np.column_stack([positive, -positive]).ravel()      # the target's order
    sin_x, cos_x = host_sincos(x)
    assert [int(v) for v in rows[0]] == [verify.fnv_hash(sin_x), verify.fnv_hash(cos_x)]
    target = np.array([[int(v) for v in row] for row in rows[1:]], dtype=np.uint32)
    host = np.column_stack([a.view(np.uint32) for a in host_sincos(SPECIALS)])
    assert np.array_equal(target, host)


@pytest.mark.slow
@pytest.mark.qemu
def test_sin_and_cos_of_one_argument_make_one_call_and_no_libm_call(tmp_path):
    require_tool("arm-none-eabi-gcc")
    spec = load_robot(EXAMPLES / "experiment.toml")
    controller = load_controller(EXAMPLES / "experiment_gains.toml")
    code = generate(spec, controller).controller["twsb_controller.c"]
    assert "twsb_sinf(m->pitch)" in code and "twsb_cosf(m->pitch)" in code
    assert "sinf(" not in code.replace("twsb_sinf(", "")
    folder = verify.write_files(generate_c(spec, controller, boards.get("qemu")), tmp_path)
    obj = tmp_path / "controller.o"
    subprocess.run(["arm-none-eabi-gcc", "-std=c99", "-O2", "-mcpu=cortex-m4", "-mthumb",
                    "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-fno-schedule-insns",
                    "-ffp-contract=off", "-ffunction-sections", f"-I{folder}", "-c",
                    str(folder / "twsb_controller.c"), "-o", str(obj)], check=True)
    relocations = subprocess.run(["arm-none-eabi-objdump", "-dr", str(obj)], check=True,
                                 capture_output=True, text=True).stdout
    step = relocations.split("<twsb_controller_step>:")[1].split("\n\n")[0]
    assert step.count("R_ARM_THM_CALL\ttwsb_sincosf") == 1
    undefined = subprocess.run(["arm-none-eabi-nm", "-u", str(obj)], check=True,
                               capture_output=True, text=True).stdout.split()
    assert not {"sinf", "cosf", "__aeabi_l2f", "__aeabi_lmul"} & set(undefined)


@pytest.mark.slow
@pytest.mark.qemu
def test_experiment_agrees_with_its_reference_in_qemu(tmp_path):
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    require_tool("make")
    spec = load_robot(EXAMPLES / "experiment.toml")
    controller = load_controller(EXAMPLES / "experiment_gains.toml")
    result = generate(spec, controller)
    vectors, bad, (torques, status, _), (want_t, want_s) = verify.qemu_against_reference(
        spec, controller, result.reference["twsb_controller_ref.py"], tmp_path, 3000, 7)
    assert len(bad) == 0, f"{len(bad)} disagree; first {vectors[bad[0]]}"
    assert np.array_equal(status, want_s)


# the Python port runs a float at a time: a sample of every magnitude, the specials, and the
# pitches a balancing robot sees (|x| < 0.3 rad: where numpy's float32 sin differed)
PORT_STRIDE = 2_000_003


@pytest.mark.parametrize("split", [False, True])
def test_the_python_references_sin_and_cos_are_the_c_bits(host_sincos, host_sincos_avr, split):
    """templates/python/fast_sincos.py.j2 ports twsb_sincosf line by line: the controller's
    reference computes the C's bits (numpy's float32 sin and cos did not: a last bit here and
    there, and another SIMD variant on another CPU), with the AVR's split multiply-add too."""
    from twsbgen.codegen.render import fast_sincos_reference
    port = fast_sincos_reference()
    port.SPLIT_MADD = split
    rng = np.random.default_rng(3)
    x = np.concatenate([sweep_values(PORT_STRIDE), SPECIALS,
                        rng.uniform(-0.3, 0.3, 3000).astype(np.float32)]).astype(np.float32)
    sin_c, cos_c = (host_sincos_avr if split else host_sincos)(x)
    pairs = [port.twsb_sincosf(v) for v in x]
    sin_p = np.array([s for s, _ in pairs], dtype=np.float32)
    cos_p = np.array([c for _, c in pairs], dtype=np.float32)
    finite = np.isfinite(x)
    assert np.all(np.isnan(sin_p[~finite])) and np.all(np.isnan(cos_p[~finite]))
    assert np.array_equal(sin_p[finite].view(np.uint32), sin_c[finite].view(np.uint32))
    assert np.array_equal(cos_p[finite].view(np.uint32), cos_c[finite].view(np.uint32))


def test_the_experiments_controller_is_its_reference_to_the_bit_on_the_host(tmp_path):
    """A law with sin and cos (experiment.toml's compensation): host C and Python reference,
    bit for bit on random vectors (with numpy's sin 39 of 2110 differed in the last bits)."""
    require_tool("gcc")
    spec = load_robot(EXAMPLES / "experiment.toml")
    controller = load_controller(EXAMPLES / "experiment_gains.toml")
    result = generate(spec, controller)
    assert "twsb_sinf" in result.reference["twsb_controller_ref.py"]
    assert "np.sin" not in result.reference["twsb_controller_ref.py"]
    (ta, sa), (tb, sb) = verify.host_against_reference(result, tmp_path, 2000, 5)
    assert np.array_equal(np.asarray(ta), np.asarray(tb), equal_nan=True)
    assert np.array_equal(sa, sb)
