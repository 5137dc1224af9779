"""Firmware figures (issue 5): size, instructions per step under QEMU, derive-to-C time.

    python benchmarks/codegen_bench.py [--vectors 10000] [--keep DIR]

Compares the generated controller (examples/paper_sim.toml + examples/anpd_gains.toml, and the
same with the paper's c2 = 1.1, which needs powf) with benchmarks/anpd_libm.c, the same law
written by hand with powf/libm, compiled with the same flags (the qemu board's: -O2, Cortex-M4F
hard float, -ffp-contract=off) and run in the same QEMU harness on the same vectors.

Prints:
- flash (text + data) and RAM of the controller object (arm-none-eabi-size), the size of
  twsb_controller_t (caller-owned state) and the stack of twsb_controller_step (-fstack-usage);
- instructions per twsb_controller_step, min / median / max over the vectors on which the law
  ran (QEMU TIM2 under -icount shift=0: exact counts), and over all vectors;
- wall time from the robot file to the C text (load + derive + build_law + print), against
  derive alone in the same process.
Goals: <= 300 instructions per step and <= 4 KiB flash with anpd_gains.toml.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))   # the codegen harness lives with the tests

import harness as verify  # noqa: E402
from twsbgen import boards  # noqa: E402
from twsbgen.codegen.render import generate, generate_c  # noqa: E402
from twsbgen.spec import load_controller, load_robot  # noqa: E402

ROBOT = ROOT / "examples" / "paper_sim.toml"
GAINS = ROOT / "examples" / "anpd_gains.toml"
BASELINE = ROOT / "benchmarks" / "anpd_libm.c"
CPU = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
# The qemu board's CFLAGS (templates/board/qemu/Makefile.j2).
ARM_CFLAGS = ["-std=c99", "-O2", *CPU, "-Wall", "-Wextra", "-Werror", "-Wdouble-promotion",
              "-fno-schedule-insns", "-ffp-contract=off", "-ffunction-sections", "-fdata-sections"]
RENAMED = """/* The generated controller with its init/step renamed: only twsb_default_params is used. */
#define twsb_controller_init twsb_generated_controller_init
#define twsb_controller_step twsb_generated_controller_step
#include "twsb_controller.c"
"""


def run(command, cwd=None):
    return subprocess.run(command, cwd=cwd, check=True, capture_output=True, text=True).stdout


def object_size(source, folder, name):
    """(text, data, bss) of ``source`` compiled for the Cortex-M4F; and step stack bytes."""
    obj = folder / f"{name}.o"
    run(["arm-none-eabi-gcc", *ARM_CFLAGS, "-fstack-usage", f"-I{folder}", "-c", str(source),
         "-o", str(obj)])
    text, data, bss = run(["arm-none-eabi-size", str(obj)]).splitlines()[1].split()[:3]
    stack = None
    for line in obj.with_suffix(".su").read_text().splitlines():
        if ":twsb_controller_step" in line:
            stack = int(line.split()[1])
    return int(text), int(data), int(bss), stack


def state_size(folder):
    """sizeof(twsb_controller_t) on the Cortex-M4F, read from a probe object's symbol size."""
    probe = folder / "probe.c"
    probe.write_text('#include "twsb_controller.h"\nchar twsb_probe[sizeof(twsb_controller_t)];\n')
    run(["arm-none-eabi-gcc", *ARM_CFLAGS, f"-I{folder}", "-c", str(probe), "-o",
         str(folder / "probe.o")])
    for line in run(["arm-none-eabi-nm", "-S", str(folder / "probe.o")]).splitlines():
        if line.endswith("twsb_probe"):
            return int(line.split()[1], 16)
    raise RuntimeError("probe symbol not found")


def qemu_folder(spec, controller, folder, baseline=False):
    files = generate_c(spec, controller, boards.get("qemu"))
    verify.write_files(files, folder)
    if baseline:
        shutil.copy(BASELINE, folder / "anpd_libm.c")
        (folder / "twsb_generated.c").write_text(RENAMED)
    return folder


def count(folder, vectors, baseline=False):
    """QEMU run: torques, status, instructions."""
    extra = ["OBJS=twsb_generated.o anpd_libm.o main_qemu.o startup_stm32f407.o"] if baseline else []
    run(["make", "-s", "-C", str(folder), *extra])
    work = folder / "run"
    work.mkdir(exist_ok=True)
    verify.write_vectors(work / "vectors.txt", vectors)
    out = run(["make", "-s", "-C", str(folder), *extra, "run", f"VECTORS_DIR={work}"])
    rows = [line.split() for line in out.splitlines() if line.strip()]
    torques = np.array([[float(r[0]), float(r[1])] for r in rows]).astype(np.float32).astype(float)
    return torques, np.array([int(r[2]) for r in rows]), np.array([int(r[3]) for r in rows])


def stats(values):
    return f"{values.min():5d} / {int(np.median(values)):5d} / {values.max():5d}"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vectors", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--keep", type=Path, default=None, help="keep the build folders here")
    args = parser.parse_args()
    for tool in ("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm", "make"):
        if shutil.which(tool) is None:
            sys.exit(f"{tool} is not installed (see .ci/run)")

    # Derive-to-C wall time: first in this process, so SymPy's cache starts cold for both.
    from twsbgen.controllers import build_law
    from twsbgen.model import derive
    start = time.perf_counter()
    spec = load_robot(ROBOT)
    model = derive(spec)
    derived = time.perf_counter()
    controller = load_controller(GAINS)
    law = build_law(model, controller)
    generated = generate(spec, controller, law)
    done = time.perf_counter()
    t_derive, t_total = derived - start, done - start

    paper = controller.replace(c2=1.1)
    reference = verify.load_reference(generated.reference["twsb_controller_ref.py"])
    params = dict(reference.DEFAULT_PARAMS)
    vectors = verify.random_vectors(args.vectors, args.seed, params)
    want_t, want_s = verify.run_reference(reference, vectors)
    paper_ref = verify.load_reference(generate(spec, paper).reference["twsb_controller_ref.py"])
    paper_t, paper_s = verify.run_reference(paper_ref, vectors)

    base = Path(tempfile.mkdtemp(prefix="twsb-bench-")) if args.keep is None else args.keep
    base.mkdir(parents=True, exist_ok=True)
    runs = {}
    for key, control, baseline, check in (
            ("generated", controller, False, (want_t, want_s)),
            ("libm", controller, True, (want_t, want_s)),
            ("generated c2=1.1", paper, False, (paper_t, paper_s)),
            ("libm c2=1.1", paper, True, (paper_t, paper_s))):
        folder = qemu_folder(spec, control, base / key.replace(" ", "_").replace("=", ""), baseline)
        source = folder / ("anpd_libm.c" if baseline else "twsb_controller.c")
        size = object_size(source, folder, "controller")
        torques, status, instructions = count(folder, vectors, baseline)
        bad = verify.agree(torques, status, *check)
        ran = (status & (verify.STATUS_FALLEN | verify.STATUS_INVALID_INPUT)) == 0
        runs[key] = dict(size=size, instructions=instructions, ran=ran, bad=len(bad),
                         state=state_size(folder))

    print(f"codegen_bench: {ROBOT.name} + {GAINS.name}, {args.vectors} random vectors (seed "
          f"{args.seed}), QEMU netduinoplus2 (Cortex-M4F), arm-none-eabi-gcc -O2")
    print()
    print("controller object (arm-none-eabi-size; flash = text + data, libm calls not included)")
    print(f"  {'':18s} {'text':>6s} {'data':>5s} {'bss':>4s} {'flash':>6s} {'state':>6s} {'stack':>6s}")
    for key, r in runs.items():
        text, data, bss, stack = r["size"]
        print(f"  {key:18s} {text:6d} {data:5d} {bss:4d} {text + data:6d} {r['state']:6d} {stack:6d}")
    g, b = runs["generated"], runs["libm"]
    flash = g["size"][0] + g["size"][1]
    print(f"  flash ratio generated / libm: {flash / (b['size'][0] + b['size'][1]):.2f}; "
          f"goal <= 4096 bytes: {'met' if flash <= 4096 else 'NOT met'} ({flash})")
    print("  state = sizeof(twsb_controller_t), bytes of caller-owned RAM; "
          "stack = bytes of twsb_controller_step's frame")
    print()
    print("instructions per twsb_controller_step: min / median / max")
    print(f"  {'':18s} {'law ran':>19s}   {'all vectors':>19s}   disagreements with the reference")
    for key, r in runs.items():
        ins = r["instructions"]
        print(f"  {key:18s} {stats(ins[r['ran']])}   {stats(ins)}   {r['bad']}")
    def median(key):
        return float(np.median(runs[key]["instructions"][runs[key]["ran"]]))
    print(f"  median ratio generated / libm: {median('generated') / median('libm'):.2f}; "
          f"with c2 = 1.1: {median('generated c2=1.1') / median('libm c2=1.1'):.2f}; "
          f"c2 = 1.1 / c2 = 1.5 (generated): {median('generated c2=1.1') / median('generated'):.2f}")
    worst = g["instructions"].max()
    print(f"  goal <= 300 per step: {'met' if worst <= 300 else 'NOT met'} (max {worst})")
    print()
    print("derive-to-C wall time (load, derive, build_law, CSE, print C and Python)")
    print(f"  total {t_total:.2f} s, of which derive {t_derive:.2f} s; "
          f"total / derive = {t_total / t_derive:.2f}")
    if args.keep is None:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
