"""Issue 28 item 2: the generated C gives the same bits under the flags users' tools use.

Every optimisation level (-O0 -Os -O2 -O3), both contraction settings (-ffp-contract=fast, GNU
C's default and STM32CubeIDE's; off, ISO C's) and both language modes (-std=gnu11, c99), with
arm-none-eabi-gcc run in QEMU (the Cortex-M4F's VFMA) and with the host gcc (plain and, where
the CPU has FMA, -march=native), against the Python reference bit for bit: the printer writes
each product that a sum adds as an explicit twsb_fmaf, which the reference's fmaf rounds the
same once, so no a*b + c is left for a compiler to contract (docs/firmware.md, "Compiler
flags"). Before that, -O2 with contraction moved examples/paper_ga_gains.toml's torques by up
to 1.8e-4 (1 + |u|) in QEMU and anpd_gains.toml's by an ulp.

One generation and one reference run per robot and gains file (a module fixture), the builds
of a compiler in two threads; a law whose reference keeps numpy's sin and cos (the reaction-
torque robot: twsb_sincosf) is compared with its own -std=c99 -O2 -ffp-contract=off build bit
for bit, and that build with the reference to the harness's tolerance.
"""

import ctypes
import itertools
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numpy as np
import pytest

from conftest import EXAMPLES, require_tool
import harness as verify
from harness import Measurement as _Measurement, Sensors as _Sensors
from twsbgen import boards, sil
from twsbgen.codegen.render import generate, generate_c
from twsbgen.spec import load_controller, load_robot

LEVELS = ("-O0", "-Os", "-O2", "-O3")
CONTRACTIONS = ("-ffp-contract=fast", "-ffp-contract=off")
STANDARDS = ("-std=gnu11", "-std=c99")
WARNINGS = ("-Wall", "-Wextra", "-Werror", "-Wdouble-promotion")
BASELINE = ("-std=c99", "-O2", "-ffp-contract=off")
# (robot, gains): the paper robot with the SI gains (sqrtf only) and with the paper's GA gains
# (c2 = 1.1: twsb_powf's table path and, in init, its general path); the reaction-torque robot
# (twsb_sincosf in the step).
CASES = {"anpd": ("paper_sim", "anpd_gains"), "paper_ga": ("paper_sim", "paper_ga_gains"),
         "reaction": ("reaction_torque", "anpd_gains")}
EXACT = {"anpd": True, "paper_ga": True, "reaction": False}   # + - * / sqrt fmaf only
COUNT = 3000


def matrix():
    return [(std, level, contract) for std, level, contract
            in itertools.product(STANDARDS, LEVELS, CONTRACTIONS)]


@lru_cache(maxsize=None)
def case(key):
    """(spec, controller, generated, vectors, reference torques, reference status)."""
    robot, gains = CASES[key]
    spec = load_robot(EXAMPLES / f"{robot}.toml")
    controller = load_controller(EXAMPLES / f"{gains}.toml")
    result = generate(spec, controller)
    reference = verify.load_reference(result.reference["twsb_controller_ref.py"])
    params = dict(reference.DEFAULT_PARAMS)
    vectors = np.vstack([verify.edge_vectors(params), verify.random_vectors(COUNT, 7, params)])
    return (spec, controller, result, vectors) + verify.run_reference(reference, vectors)


def host_fma():
    """-march=native if it gives the host gcc FMA instructions (__FMA__), else None."""
    proc = subprocess.run(["gcc", "-march=native", "-dM", "-E", "-x", "c", "/dev/null"],
                          capture_output=True, text=True)
    return "-march=native" if proc.returncode == 0 and "__FMA__" in proc.stdout else None


def check(key, results):
    """results: {flags: (torques, status)}; every one the reference's bits (EXACT) or the
    baseline build's, that one within the harness's tolerance of the reference. Reports every
    combination that differs, with its largest difference."""
    *_, vectors, want_t, want_s = case(key)
    base_t, base_s = results[BASELINE]
    assert len(verify.agree(base_t, base_s, want_t, want_s)) == 0
    expect = (want_t, want_s) if EXACT[key] else (base_t, base_s)
    bad = {}
    for flags, (torques, status) in results.items():
        if not (np.array_equal(torques, expect[0]) and np.array_equal(status, expect[1])):
            diff = np.abs(torques - expect[0]) / (1 + np.abs(expect[0]))
            bad[" ".join(flags)] = (float(np.nanmax(diff)), int((torques != expect[0]).any(1).sum()))
    assert not bad, f"{key}: not the same bits (max relative difference, vectors): {bad}"


def host_results(key, tmp_path, variants):
    require_tool("gcc")
    spec, controller, result, vectors, *_ = case(key)
    folder = verify.write_files(result.controller, tmp_path / key)
    names = result.program.parameter_names

    def run(item):
        i, flags = item
        host = verify.HostController(folder, names, flags=[*flags, "-fPIC", *WARNINGS],
                                     name=f"libtwsb_{i}.so")
        return flags, host.run(vectors)
    with ThreadPoolExecutor(2) as pool:
        return dict(pool.map(run, enumerate(variants)))


def host_variants(isa):
    return [BASELINE] + [flags + isa for flags in matrix()]


# The fast tier: the one combination that contracted before, host gcc with FMA instructions.
def test_host_gcc_with_fma_contraction_gives_the_reference_bits(tmp_path):
    isa = host_fma()
    if isa is None:
        pytest.skip("the host CPU has no FMA instructions (gcc -march=native defines no __FMA__)")
    flags = ("-std=gnu11", "-O2", "-ffp-contract=fast", isa)
    check("paper_ga", host_results("paper_ga", tmp_path, [BASELINE, flags]))


@pytest.mark.slow
@pytest.mark.parametrize("key", sorted(CASES))
def test_host_gcc_flag_matrix_gives_the_same_bits(tmp_path, key):
    variants = host_variants(())
    isa = host_fma()
    if isa is not None:
        variants += [flags + (isa,) for flags in matrix()]
    check(key, host_results(key, tmp_path, variants))


@pytest.mark.slow
@pytest.mark.qemu
@pytest.mark.parametrize("key", sorted(CASES))
def test_arm_none_eabi_gcc_flag_matrix_in_qemu_gives_the_same_bits(tmp_path, key):
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    spec, controller, _, vectors, *_ = case(key)
    folder = verify.write_files(generate_c(spec, controller, boards.get("qemu")), tmp_path / "qemu")
    verify.build_qemu(folder)
    variants = [BASELINE] + matrix()

    def run(item):
        i, flags = item
        elf = verify.qemu_variant(folder, [*flags, *WARNINGS], f"v{i}")
        torques, status, _ = verify.run_qemu_elf(elf, vectors, folder / f"v{i}")
        return flags, (torques, status)
    with ThreadPoolExecutor(2) as pool:
        results = dict(pool.map(run, enumerate(variants)))
    check(key, results)
    # the fusions are VFMA instructions at every level: -O0 too calls no library fmaf (newlib's
    # rounds twice, in soft-float double arithmetic)
    o0 = folder / f"v{variants.index(('-std=gnu11', '-O0', '-ffp-contract=fast'))}"
    undefined = subprocess.run([require_tool("arm-none-eabi-nm"), "-u", str(o0 / "twsb_controller.o")],
                               check=True, capture_output=True, text=True).stdout.split()
    assert "fmaf" not in undefined, undefined
    shutil.rmtree(folder, ignore_errors=True)


@pytest.mark.slow
def test_host_gcc_flag_matrix_gives_the_estimator_and_trajectory_the_same_bits(tmp_path):
    """The stm32f4 board's printed estimator and trajectory: every combination the bits of the
    -std=c99 -O2 -ffp-contract=off build and the Python references' (the estimator's, whose
    atan2 is twsb_atan2f ported; the trajectory SIL's float32 one)."""
    require_tool("gcc")
    spec, controller = load_robot(EXAMPLES / "paper_sim.toml"), load_controller(EXAMPLES / "anpd_gains.toml")
    f4 = boards.get("stm32f4")
    board = f4.default_description()
    files = {**generate_c(spec, controller, f4), **generate(spec, controller).reference}
    folder = verify.write_files(files, tmp_path / "fw")
    firmware = sil.FirmwareReference(files, board, controller)
    times = np.arange(0, 12, 0.01, dtype=np.float32)
    want_reference = np.array([[float(v) for v in firmware.reference(t).values()] for t in times])
    rng = np.random.default_rng(3)
    steps = 500
    pitch = 0.3 * np.sin(np.arange(steps) / 50)
    sensors = np.column_stack([-9.81 * np.sin(pitch) + rng.normal(0, 0.3, steps),
                               9.81 * np.cos(pitch) + rng.normal(0, 0.3, steps),
                               rng.normal(0, 0.5, steps), 0.01 * np.arange(steps),
                               -0.01 * np.arange(steps)]).astype(np.float32)
    isa = host_fma()
    variants = host_variants(()) + ([flags + (isa,) for flags in matrix()] if isa else [])

    def run(item):
        i, flags = item
        lib_path = folder / f"libboard_{i}.so"
        verify.run_command(["gcc", *flags, "-fPIC", "-shared", *WARNINGS, "-I", str(folder),
                            str(folder / "twsb_estimator.c"), str(folder / "twsb_trajectory.c"),
                            "-lm", "-o", str(lib_path)])
        lib = ctypes.CDLL(str(lib_path))
        params = ctypes.c_char_p.in_dll(lib, "twsb_estimator_default_params")   # address only
        state, out = ctypes.create_string_buffer(256), _Measurement()
        estimates = np.zeros((steps, 6), dtype=np.float32)
        for k, row in enumerate(sensors):
            s = _Sensors(*map(float, row))
            if k == 0:
                lib.twsb_estimator_start(state, ctypes.byref(s),
                                         ctypes.cast(ctypes.addressof(params), ctypes.c_void_p))
            lib.twsb_estimator_step(state, ctypes.byref(s), ctypes.byref(out))
            estimates[k] = [getattr(out, n) for n, _ in _Measurement._fields_]
        sample = (ctypes.c_float * 3)()
        reference = np.zeros((len(times), 3))
        for k, t in enumerate(times):
            lib.twsb_trajectory_sample(ctypes.c_float(t), sample)
            reference[k] = list(sample)
        return flags, (estimates, reference)
    with ThreadPoolExecutor(2) as pool:
        results = dict(pool.map(run, enumerate(variants)))
    base_estimates = results[BASELINE][0]
    estimator = verify.load_reference(files["twsb_estimator_ref.py"]).Estimator()
    names = [n for n, _ in _Measurement._fields_]
    want_estimates = np.zeros_like(base_estimates)
    for k, row in enumerate(sensors):
        sample = dict(zip(("accel_forward", "accel_up", "gyro_pitch", "phi_left", "phi_right"), row))
        if k == 0:
            estimator.start(sample)
        out = estimator.step(sample)
        want_estimates[k] = [out[n] for n in names]
    assert np.array_equal(base_estimates.view(np.uint32), want_estimates.view(np.uint32))
    bad = [" ".join(flags) for flags, (estimates, reference) in results.items()
           if not (np.array_equal(estimates, base_estimates)
                   and np.array_equal(reference, want_reference))]
    assert not bad, f"not the same bits: {bad}"
    assert "twsb_fmaf(" in files["twsb_trajectory.c"] and "twsb_fmaf(" in files["twsb_estimator.c"]
