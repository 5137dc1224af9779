"""Issue 26 item 1's matrix, every row (tests/test_balance.py runs the paper robot's and the
experiment robot's pulse): PIL and SIL, 30 s, the stm32f4 default board, for each committed gain
file of the paper robot and both of the experiment robot (its printed experiment_gains.toml
and the tuned tuned_experiment.toml). Prints a markdown table: the verdict, the pitch's peak to
peak over the last 3 s, the largest |x_ref - x| there, the largest pitch, PIL - SIL. Needs
arm-none-eabi-gcc, make and qemu-system-arm; the experiment robot's 1 ms rows take about
45 s each.

Run: python benchmarks/balance_matrix.py [--robot paper_sim|experiment]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from harness import BALANCE_GAINS as GAINS, BALANCE_PP, BALANCE_ROWS, balance_row  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", choices=sorted(GAINS), action="append")
    args = parser.parse_args()
    print("| robot, gains | row | PIL (= SIL) | pitch p-p, last 3 s | max abs(x_ref - x), last 3 s "
          "| largest pitch | PIL - SIL | s |")
    print("|---|---|---|---|---|---|---|---|")
    # a gain file's rows share one firmware build (run_pil's work folder)
    with tempfile.TemporaryDirectory(prefix="twsb_balance_") as builds:
        bad = sum(not _row(robot, gains, row, Path(builds) / f"{robot}-{gains}")
                  for robot in args.robot or GAINS for gains in GAINS[robot] for row in BALANCE_ROWS)
    print(f"\n{bad} row(s) outside the criterion (fall, safe state or p-p > {BALANCE_PP} rad)")


def _row(robot, gains, row, work):
    """Prints one row of the table; True when it meets the criterion."""
    t0 = time.perf_counter()
    run, figures = balance_row(robot, gains, row, work=work)
    f = figures["pil"]
    same = figures["pil"] == figures["sil"] and run.max_command_difference == 0.0
    print(f"| {robot}, {gains}.toml | {row} | {f['verdict']} | {f['pp']:.4f} rad "
          f"| {f['position'] * 1000:.1f} mm | {f['largest_pitch']:.3f} rad "
          f"| {'0 (to the bit)' if same else 'DIFFERS'} "
          f"| {time.perf_counter() - t0:.0f} |", flush=True)
    return not f["fallen"] and f["safe"] == 0 and f["pp"] <= BALANCE_PP


if __name__ == "__main__":
    main()
