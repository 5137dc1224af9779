"""Instructions per emitted C controller step on the Cortex-M4F (issue 14 item 1).

    python benchmarks/step_bench.py [--vectors 3000] [--seed 2] [--before DIR] [--keep DIR]

For each of three controllers (paper_sim + paper_ga_gains, experiment + experiment_gains,
paper_sim + anpd_gains) it emits the qemu board, runs the edge vectors plus ``--vectors`` random
ones (seed ``--seed``) under QEMU netduinoplus2 with -icount shift=0 (TIM2: exact counts) and
prints min / median / max instructions per twsb_controller_step over the vectors on which the law
ran and over all, with the disagreements against the Python reference (1e-5 (1 + |u|), status),
and the flash of the controller object (text + data: code, twsb_powf's tables, literals).
``--before DIR``: DIR/<name>/ holds the same controllers emitted by an earlier tree
(`twsbgen emit-c ROBOT --controller GAINS --board qemu --out DIR/<name>`); they are run on the
same vectors in the same process and the medians and maxima are printed as after / before.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import harness as verify  # noqa: E402
from twsbgen import boards  # noqa: E402
from twsbgen.codegen.render import generate, generate_c  # noqa: E402
from twsbgen.spec import load_controller, load_robot  # noqa: E402

EXAMPLES = ROOT / "examples"
CONTROLLERS = {   # name -> (robot, gains, goal: (median, max) or None)
    "paper_ga": ("paper_sim.toml", "paper_ga_gains.toml", (200, 250)),
    "experiment": ("experiment.toml", "experiment_gains.toml", (None, 300)),
    "anpd_gains": ("paper_sim.toml", "anpd_gains.toml", None),
}


def flash(obj):
    """text + data of an object file (arm-none-eabi-size)."""
    row = subprocess.run(["arm-none-eabi-size", str(obj)], check=True, capture_output=True,
                         text=True).stdout.splitlines()[1].split()
    return int(row[0]) + int(row[1])


def stats(values):
    return f"{values.min():4d} / {int(np.median(values)):4d} / {values.max():4d}"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vectors", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--before", type=Path, default=None)
    parser.add_argument("--keep", type=Path, default=None, help="keep the build folders here")
    args = parser.parse_args(argv)
    for tool in ("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm", "make"):
        verify.tool(tool)
    base = Path(tempfile.mkdtemp(prefix="twsb-step-")) if args.keep is None else args.keep
    print(f"step_bench: {args.vectors} random vectors (seed {args.seed}) + the edge vectors, "
          "QEMU netduinoplus2 -icount shift=0 (TIM2), arm-none-eabi-gcc -O2")
    print("instructions per twsb_controller_step: min / median / max; "
          "worst |C - reference| / (1 + |u|); disagreements")
    try:
        for name, (robot, gains, goal) in CONTROLLERS.items():
            spec = load_robot(EXAMPLES / robot)
            controller = load_controller(EXAMPLES / gains)
            reference = verify.load_reference(generate(spec, controller).reference[
                "twsb_controller_ref.py"])
            params = dict(reference.DEFAULT_PARAMS)
            vectors = np.vstack([verify.edge_vectors(params),
                                 verify.random_vectors(args.vectors, args.seed, params)])
            want_t, want_s = verify.run_reference(reference, vectors)
            folders = {"after": verify.write_files(generate_c(spec, controller, boards.get("qemu")),
                                                   base / name)}
            if args.before is not None:
                folders["before"] = args.before / name
            medians = {}
            print(f"\n{name}: {robot} + {gains}")
            for key, folder in folders.items():
                torques, status, instructions = verify.run_qemu(folder, vectors,
                                                                base / f"{name}-{key}-run")
                ran = (status & (verify.STATUS_FALLEN | verify.STATUS_INVALID_INPUT
                                 | verify.STATUS_INVALID_PARAMS)) == 0
                both = np.isfinite(torques).all(axis=1) & np.isfinite(want_t).all(axis=1)
                error = np.max(np.abs(torques - want_t)[both] / (1 + np.abs(want_t[both])))
                bad = len(verify.agree(torques, status, want_t, want_s))
                law = instructions[ran]
                medians[key] = (float(np.median(law)), int(law.max()))
                print(f"  {key:6s} law ran ({ran.sum()}): {stats(law)}   all ({len(ran)}): "
                      f"{stats(instructions)}   error {error:.2e}   disagreements {bad}   "
                      f"flash {flash(folder / 'twsb_controller.o')} bytes")
            if "before" in medians:
                (ma, xa), (mb, xb) = medians["after"], medians["before"]
                print(f"  after / before: median {ma / mb:.3f}, max {xa / xb:.3f}")
            if goal is not None:
                median, most = medians["after"]
                met = (goal[0] is None or median <= goal[0]) and most <= goal[1]
                wanted = ("" if goal[0] is None else f"median <= {goal[0]}, ") + f"max <= {goal[1]}"
                print(f"  goal {wanted}: {'met' if met else 'NOT met'}")
    finally:
        if args.keep is None:
            shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
