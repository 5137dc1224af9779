"""How long twsbgen takes to refuse each over-budget robot file of tests/test_budgets.py, against
deriving the honest robot it was made from (examples/paper_sim.toml), in this process.

The tests bound the work of a refusal (Python calls, not a wall time); this prints the seconds.
Run: python benchmarks/budget_bench.py
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
os.environ["TWSBGEN_NO_CACHE"] = "1"     # every derivation from scratch

from sympy.core.cache import clear_cache  # noqa: E402

from test_budgets import EXAMPLES, ROBOT_CASES  # noqa: E402
from twsbgen.errors import TwsbError  # noqa: E402
from twsbgen.model import derive  # noqa: E402
from twsbgen.spec import load_robot  # noqa: E402


def seconds(path):
    """(wall s, the one-line refusal or None) of load + derive of ``path``, SymPy's cache cold."""
    clear_cache()
    start = time.perf_counter()
    try:
        derive(load_robot(path))
        refusal = None
    except TwsbError as exc:
        refusal = str(exc)
    return time.perf_counter() - start, refusal


def main():
    honest, _ = seconds(EXAMPLES / "paper_sim.toml")
    print(f"derive examples/paper_sim.toml (no disk cache): {honest:.2f} s "
          f"(load average {os.getloadavg()[0]:.2f})")
    print(f"  {'over-budget file':24s} {'refused in s':>12s} {'/ derive':>9s}")
    folder = Path(tempfile.mkdtemp(prefix="twsbgen-budget-"))
    for name, (text, _, _) in sorted(ROBOT_CASES.items()):
        path = folder / f"{name}.toml"
        path.write_text(text)
        t, refusal = seconds(path)
        print(f"  {name:24s} {t:12.3f} {t / honest:9.3f}" + ("" if refusal else "   NOT REFUSED"))


if __name__ == "__main__":
    main()
