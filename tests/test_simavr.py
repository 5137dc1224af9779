"""Issue 29's first step: the controller on the ATmega328P (the Arduino Uno's AVR, 16 MHz) in
simavr, checked as tests/test_codegen_target.py checks it on QEMU's Cortex-M4F.

avr-gcc has no FPU to use: avr-libc's soft float computes + - * / and sqrt, rounded once as
numpy's float32 (docs/firmware.md, "Run the simavr check"), and the board's twsb_fmaf_avr.c is
the fmaf that avr-libc lacks. So with anpd_gains.toml and with the fast power (c2 = 1.1, whose
twsb_powf the reference runs line by line) the AVR gives the reference's torques bit for bit;
with sin and cos (the reaction-torque robot) it gives the host build's bits, which are within
the tolerance of the reference's. The firmware fits the
chip's flash and SRAM, and the board's fmaf rounds as the C library's does.
"""

import subprocess

import numpy as np
import pytest

import harness as verify
from conftest import require_file, require_tool
from test_codegen_target import generated
from twsbgen import boards
from twsbgen.codegen.render import generate_c

# Debian's paths (gcc-avr, avr-libc, libsimavr-dev); the Makefile's SIMAVR_INCLUDE.
AVR_LIBC_HEADER = "/usr/lib/avr/include/avr/io.h"
SIMAVR_HEADER = "/usr/include/simavr/sim_avr.h"
FLASH, SRAM = 32 * 1024, 2 * 1024                # ATmega328P, bytes
BOOTLOADER = 512                                 # the Uno's optiboot, at the top of the flash
F_CPU_HZ = 16_000_000


def require_avr():
    for tool in ("avr-gcc", "avr-size", "avr-nm", "make", "cc"):
        require_tool(tool)
    require_file(AVR_LIBC_HEADER, "avr-libc")
    require_file(SIMAVR_HEADER, "libsimavr-dev")


def bits(torques):
    return np.asarray(torques).astype(np.float32).view(np.uint32)


# c2 = 1.1: twsb_powf, which the reference runs line by line (bit for bit); the reaction-torque
# robot: twsb_sinf/cosf, which the reference keeps numpy's for (within ulps)
@pytest.mark.parametrize("key, exact", [({}, True), ({"robot": "reaction_torque"}, False),
                                        ({"c2": 1.1}, True)])
@pytest.mark.avr
@pytest.mark.slow
def test_simavr_agrees_with_the_reference(tmp_path, key, exact):
    require_avr()
    spec, controller, result = generated(**key)
    vectors, bad, (torques, status, cycles), (want_t, want_s) = verify.simavr_against_reference(
        spec, controller, result.reference["twsb_controller_ref.py"], tmp_path, 10_000, 2)
    assert len(bad) == 0, f"{len(bad)} disagree; first {vectors[bad[0]]}: {torques[bad[0]]}, " \
                          f"{status[bad[0]]} vs {want_t[bad[0]]}, {want_s[bad[0]]}"
    if exact:   # + - * / sqrt fmaf (and twsb_powf's own), each rounded once: the reference's bits
        assert np.array_equal(bits(torques), bits(want_t))
    else:       # twsb_sinf/cosf differ from numpy's by ulps: the host C's bits
        host = verify.HostController(tmp_path / "simavr", result.program.parameter_names,
                                     extra_flags=verify.SPLIT_MADD_FLAGS)
        host_t, host_s = host.run(vectors)
        assert np.array_equal(bits(torques), bits(host_t)) and np.array_equal(status, host_s)
    ran = (status & (verify.STATUS_FALLEN | verify.STATUS_INVALID_INPUT)) == 0
    assert ran.sum() > 8000 and np.all(cycles > 0)
    if not key:     # measured 11,556 at most with the heading loop (9,621 without it; 12,524
        # without it when every multiply-add was an exact fmaf)
        assert cycles.max() <= 13_000


# Not slow: a build and the edge vectors take about a second, the fast tier's AVR run.
@pytest.mark.parametrize("key", [{}, {"c2": 1.1}])
@pytest.mark.avr
def test_firmware_fits_the_atmega328p(tmp_path, key):
    """Flash (text + data) below the bootloader; SRAM: data (const tables and params too: the
    AVR copies them to RAM) + bss + the stack's peak over the edge vectors, as the runner saw it."""
    require_avr()
    spec, controller, result = generated(**key)
    folder = verify.write_files(generate_c(spec, controller, boards.get("simavr")), tmp_path)
    verify.build_simavr(folder)
    size = subprocess.run(["avr-size", str(folder / "twsb_simavr.elf")], check=True,
                          capture_output=True, text=True).stdout.splitlines()[1]
    text, data, bss = map(int, size.split()[:3])
    reference = verify.load_reference(result.reference["twsb_controller_ref.py"])
    verify.write_vectors(folder / "vectors.txt", verify.edge_vectors(reference.DEFAULT_PARAMS))
    proc = verify.run_command(["make", "-s", "-C", str(folder), "run", f"VECTORS_DIR={folder}"])
    stack = int(proc.stderr.split("stack peak ")[1].split()[0])
    assert text + data <= FLASH - BOOTLOADER
    assert data + bss + stack <= SRAM, (data, bss, stack)
    undefined = subprocess.run(["avr-nm", "-u", str(folder / "twsb_controller.o")], check=True,
                               capture_output=True, text=True).stdout.split()
    # Beside avr-libc's soft-float helpers (__addsf3, __mulsf3, ...): no powf, sinf or cosf,
    # and fmaf only for twsb_powf (the printer's multiply-adds are products and sums here)
    assert {name for name in undefined if name != "U" and not name.startswith("__")} == \
        ({"sqrtf", "fmaf"} if key else {"sqrtf"})


def test_the_boards_fmaf_rounds_once_as_the_c_library(tmp_path):
    """twsb_fmaf_avr.c, built on the host under another name, against glibc's fmaf (correctly
    rounded) on random triples of every kind: any bits, moderate and huge exponents,
    subnormals, products that z cancels, ties of the product that a tiny z decides."""
    gcc = require_tool("gcc")
    spec, controller, _ = generated()
    (tmp_path / "twsb_fmaf_avr.c").write_text(
        generate_c(spec, controller, boards.get("simavr"))["twsb_fmaf_avr.c"])
    (tmp_path / "sweep.c").write_text(FMAF_SWEEP)
    verify.run_command([gcc, *verify.HOST_CFLAGS, "-DTWSB_FMAF_NAME=twsb_avr_fmaf",
                        str(tmp_path / "sweep.c"), str(tmp_path / "twsb_fmaf_avr.c"), "-lm",
                        "-o", str(tmp_path / "sweep")])
    out = verify.run_command([str(tmp_path / "sweep"), "3000000"]).stdout
    assert out.startswith("0 of 3000000 differ"), out


FMAF_SWEEP = r"""
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

float twsb_avr_fmaf(float x, float y, float z);

static uint64_t state = 88172645463325252u;   /* xorshift64, fixed seed */

static uint32_t next(void)
{
    state ^= state << 13;
    state ^= state >> 7;
    state ^= state << 17;
    return (uint32_t)(state >> 11);
}

static float from_bits(uint32_t b)
{
    float f;
    memcpy(&f, &b, sizeof f);
    return f;
}

static uint32_t to_bits(float f)
{
    uint32_t b;
    memcpy(&b, &f, sizeof b);
    return b;
}

static float any(void)
{
    uint32_t b = next();
    switch (next() % 5u) {
    case 0: return from_bits(b);                                            /* any bits */
    case 1: return from_bits((b & 0x807FFFFFu) | ((110u + next() % 40u) << 23));  /* moderate */
    case 2: return from_bits(b & 0x807FFFFFu);                              /* subnormal */
    case 3: return from_bits((b & 0x807FFFFFu) | ((next() % 30u) << 23));   /* tiny */
    default: return from_bits((b & 0x807FFFFFu) | ((200u + next() % 55u) << 23)); /* huge */
    }
}

int main(int argc, char **argv)
{
    long count = (argc > 1) ? atol(argv[1]) : 1000000L, bad = 0;
    for (long i = 0; i < count; i++) {
        float x = any(), y = any(), z;
        switch (next() % 4u) {
        case 0:   /* two 13-bit odd integers: many products are ties at 24 bits */
            x = ldexpf((float)(2u * (next() % 4096u) + 4097u), (int)(next() % 200u) - 120);
            y = ldexpf((float)(2u * (next() % 4096u) + 4097u), (int)(next() % 200u) - 140);
            z = ldexpf((next() & 1u) ? 1.0f : -1.0f,
                       ilogbf(x) + ilogbf(y) - 26 - (int)(next() % 60u));
            break;
        case 1:   /* z cancels most of x*y */
            z = -(x * y) * (1.0f + (float)(next() % 1000u) * 1e-7f);
            break;
        case 2: { /* z next to -x*y, a few ulps away */
            volatile float p = x * y;
            z = from_bits(to_bits(p) ^ 0x80000000u ^ (next() & 3u));
            break;
        }
        default:
            z = any();
            break;
        }
        float want = fmaf(x, y, z), got = twsb_avr_fmaf(x, y, z);
        if (to_bits(want) != to_bits(got) && !(isnan(want) && isnan(got))) {
            if (bad++ < 5) {
                printf("fmaf(%a, %a, %a) = %a, got %a\n", (double)x, (double)y, (double)z,
                       (double)want, (double)got);
            }
        }
    }
    printf("%ld of %ld differ\n", bad, count);
    return 0;
}
"""
