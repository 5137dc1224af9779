"""Issue 5 on the target ISA: the stm32f4 board builds with arm-none-eabi-gcc, the controller
object is small, float-only and exports only twsb_ symbols, and the qemu board's firmware run in
qemu-system-arm (netduinoplus2, Cortex-M4F) agrees with the Python reference."""

import shutil
import subprocess
from functools import lru_cache

import numpy as np
import pytest

from conftest import EXAMPLES, ROOT, require_tool
import harness as verify
from twsbgen.codegen.render import generate
from twsbgen.spec import load_controller, load_robot

pytestmark = [pytest.mark.qemu, pytest.mark.slow]   # every test builds with arm-none-eabi-gcc

CPU = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
# Float single-precision libm entry points the controller may call (and memcpy, which gcc uses
# for the params struct copy in init); anything else (a double function, a soft-float helper
# such as __aeabi_dmul) is a stray double.
FLOAT_LIBM = {"sqrtf", "sinf", "cosf", "tanf", "expf", "logf", "powf", "memcpy"}


@lru_cache(maxsize=None)
def generated(robot="paper_sim", **overrides):
    spec = load_robot(EXAMPLES / f"{robot}.toml")
    controller = load_controller(EXAMPLES / "anpd_gains.toml", **overrides)
    return spec, controller, generate(spec, controller)


def arm_object(tmp_path, result):
    gcc = require_tool("arm-none-eabi-gcc")
    folder = verify.write_files(result.controller, tmp_path)
    obj = folder / "twsb_controller.o"
    subprocess.run([gcc, "-std=c99", "-O2", *CPU, "-Wall", "-Wextra", "-Werror",
                    "-Wdouble-promotion", "-Wfloat-conversion", "-ffp-contract=off",
                    "-c", str(folder / "twsb_controller.c"), "-o", str(obj)], check=True)
    return obj


def test_stm32f4_board_builds_the_committed_firmware(tmp_path):
    require_tool("arm-none-eabi-gcc")
    require_tool("make")
    folder = tmp_path / "stm32f4"
    shutil.copytree(ROOT / "generated" / "stm32f4", folder)
    proc = subprocess.run(["make", "-C", str(folder)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    size = subprocess.run([require_tool("arm-none-eabi-size"), str(folder / "twsb_firmware.elf")],
                          check=True, capture_output=True, text=True).stdout.splitlines()[1]
    text, data, bss = map(int, size.split()[:3])
    assert 0 < text + data < 64 * 1024 and bss < 128 * 1024      # fits the STM32F407VG


@pytest.mark.parametrize("key", [{}, {"robot": "reaction_torque"}, {"c2": 1.1}, {"law": "pd"}])
def test_controller_object_is_small_float_only_and_prefixed(tmp_path, key):
    obj = arm_object(tmp_path, generated(**key)[2])
    size = subprocess.run([require_tool("arm-none-eabi-size"), str(obj)], check=True,
                          capture_output=True, text=True).stdout.splitlines()[1].split()
    assert int(size[0]) + int(size[1]) <= 4096                       # flash goal: 4 KiB
    nm = require_tool("arm-none-eabi-nm")
    defined = subprocess.run([nm, "-g", "--defined-only", str(obj)], check=True,
                             capture_output=True, text=True).stdout.split()[2::3]
    assert sorted(defined) == ["twsb_controller_init", "twsb_controller_step",
                               "twsb_default_params"]
    undefined = set(subprocess.run([nm, "-u", str(obj)], check=True, capture_output=True,
                                   text=True).stdout.split()) - {"U"}
    assert undefined <= FLOAT_LIBM, undefined
    disassembly = subprocess.run([require_tool("arm-none-eabi-objdump"), "-d", str(obj)],
                                 check=True, capture_output=True, text=True).stdout
    assert ".f64" not in disassembly and "__aeabi_d" not in disassembly
    if not key:
        assert undefined == {"sqrtf"}            # c1 = 1/2, c2 = 3/2: no powf, no sinf
    assert "powf" not in undefined               # c2 = 1.1: the inline twsb_powf
    if key == {"c2": 1.1}:                       # its fmaf are VFMA instructions, no calls
        assert "vfma.f32" in disassembly and "fmaf" not in undefined


# c2 = 1.1: twsb_powf, which the reference runs line by line (bit for bit); the reaction-torque
# robot: twsb_sinf/cosf, which the reference keeps numpy's for (within ulps)
@pytest.mark.parametrize("key, exact", [({}, True), ({"robot": "reaction_torque"}, False),
                                        ({"c2": 1.1}, True)])
def test_qemu_agrees_with_the_reference(tmp_path, key, exact):
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    require_tool("make")
    spec, controller, result = generated(**key)
    vectors, bad, (torques, status, instructions), (want_t, want_s) = verify.qemu_against_reference(
        spec, controller, result.reference["twsb_controller_ref.py"], tmp_path, 10_000, 2)
    assert len(bad) == 0, f"{len(bad)} disagree; first {vectors[bad[0]]}: {torques[bad[0]]}, " \
                          f"{status[bad[0]]} vs {want_t[bad[0]]}, {want_s[bad[0]]}"
    if exact:   # + - * / sqrt fmaf: the Cortex-M4F FPU rounds exactly as numpy float32
        assert np.array_equal(torques, want_t)
    ran = (status & (verify.STATUS_FALLEN | verify.STATUS_INVALID_INPUT)) == 0
    assert ran.sum() > 8000 and np.all(instructions > 0)
    if not key:
        assert instructions.max() <= 300          # the goal, with anpd_gains.toml
