"""The committed tuned gains, reproduced at full budget (issue 28): the README's design-set tune
commands run again, and their gains.toml compared byte for byte with examples/tuned_*.toml.

Each command is Table 1's GA (200 generations x 20, seed 0) on examples/design.toml's set,
normalised (docs/tuning.md, "Result for the paper robot"), and for the experiment robot on
examples/design_experiment.toml's (docs/board.md, "Estimator"); tests/test_tune.py runs the same at a
reduced budget under every kernel, OpenBLAS core and thread count this machine has. Prints each
file's verdict and wall time; exits 1 when a file differs.

Run: python benchmarks/reproduce_bench.py [--kernel ISA[:LANES]] [--law pd ...]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
# committed file: (law, starting gains file, robot, design set, --normalise)
PAPER = ("paper_sim.toml", "design.toml", True)
COMMITTED = {"tuned_pd.toml": ("pd", "paper_ga_gains.toml", *PAPER),
             "tuned_npd.toml": ("npd", "paper_ga_gains.toml", *PAPER),
             "tuned_anpd.toml": ("anpd", "paper_ga_gains.toml", *PAPER),
             "tuned_gains.toml": ("anpd", "paper_ga_gains.toml", *PAPER),
             "tuned_gains_c2_1p5.toml": ("anpd", "anpd_gains.toml", *PAPER),
             "tuned_experiment.toml": ("anpd", "experiment_gains.toml", "experiment.toml",
                                       "design_experiment.toml", False)}


def command(law, start, robot, design, normalise, out):
    return [sys.executable, "-m", "twsbgen", "tune", str(EXAMPLES / robot),
            "--controller", str(EXAMPLES / start), "--law", law, "--robust",
            str(EXAMPLES / design), "--robust-samples", "8",
            *(["--normalise"] if normalise else []), "--out", str(out)]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kernel", help="TWSBGEN_KERNEL for the runs (e.g. sse2:2)")
    parser.add_argument("--law", action="append", help="only the files of these laws")
    args = parser.parse_args()
    env = dict(os.environ, **({"TWSBGEN_KERNEL": args.kernel} if args.kernel else {}))
    runs, failed = {}, []
    with tempfile.TemporaryDirectory() as tmp:
        for name, key in COMMITTED.items():
            if args.law and key[0] not in args.law:
                continue
            if key not in runs:         # tuned_gains.toml is tuned_anpd.toml's copy
                out = Path(tmp) / "-".join(map(str, key))
                t0 = time.perf_counter()
                done = subprocess.run(command(*key, out), env=env, capture_output=True,
                                      text=True)
                if done.returncode:
                    sys.exit(f"{' '.join(command(*key, out))} failed:\n{done.stderr}")
                runs[key] = ((out / "gains.toml").read_bytes(), time.perf_counter() - t0)
            text, seconds = runs[key]
            same = text == (EXAMPLES / name).read_bytes()
            failed += [] if same else [name]
            print(f"{name:26s} {'reproduced byte for byte' if same else 'DIFFERS':26s} "
                  f"tune {seconds:6.1f} s")
    if failed:
        sys.exit(f"not reproduced: {', '.join(failed)}")


if __name__ == "__main__":
    main()
