"""Rewrite generated/: the committed firmware and Python reference of the paper robot.

    python -m twsbgen.regenerate            # or: make regenerate
    python -m twsbgen.regenerate --out DIR  # somewhere else (the freshness test does this)

generated/stm32f4/ is `twsbgen emit-c examples/paper_sim.toml --controller
examples/anpd_gains.toml --board stm32f4`, generated/python/ the matching `emit-py`. Files of
those two folders that generation no longer produces are removed (build products of `make`,
*.o *.elf *.map, are left alone).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "examples" / "paper_sim.toml"
CONTROLLER = ROOT / "examples" / "anpd_gains.toml"
GENERATED = ROOT / "generated"
# generated/ is printed by this SymPy (pyproject.toml pins it): another version may print the
# same law differently, so regenerating with it is refused.
SYMPY_PIN = "1.14.0"
# What `make` leaves in generated/stm32f4: not generated files, never compared or removed.
BUILD_PRODUCTS = (".o", ".elf", ".map", ".su", ".so")


def generated_files():
    """{relative path: text} of everything under generated/."""
    from .codegen.render import generate, board_files
    from .codegen.boards import board
    from .spec import load_controller, load_robot

    spec, controller = load_robot(ROBOT), load_controller(CONTROLLER)
    result = generate(spec, controller)
    files = {f"stm32f4/{name}": text for name, text in result.controller.items()}
    files.update({f"stm32f4/{name}": text
                  for name, text in board_files(spec, controller, board("stm32f4")).items()})
    files.update({f"python/{name}": text for name, text in result.reference.items()})
    return files


def is_build_product(path):
    return Path(path).suffix in BUILD_PRODUCTS


def regenerate(out=GENERATED):
    """Write generated_files() under ``out`` (all or nothing per folder); returns the paths."""
    from .reports.folders import output_dir

    out = Path(out)
    files = generated_files()
    written = []
    for folder in sorted({name.split("/")[0] for name in files}):
        mine = {name.split("/", 1)[1]: text for name, text in files.items()
                if name.startswith(folder + "/")}
        with output_dir(out / folder) as tmp:
            for name, text in mine.items():
                (tmp / name).write_text(text)
        for stale in sorted((out / folder).iterdir()):
            if stale.is_file() and stale.name not in mine and not is_build_product(stale):
                stale.unlink()
        written += [out / folder / name for name in sorted(mine)]
    return written


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m twsbgen.regenerate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=GENERATED, help="target folder (generated/)")
    args = parser.parse_args(argv)
    import sympy

    from .errors import TwsbError
    if sympy.__version__ != SYMPY_PIN:
        print(f"twsbgen.regenerate: error: generated/ is printed with SymPy {SYMPY_PIN} (the "
              f"version pyproject.toml pins); this is {sympy.__version__}", file=sys.stderr)
        return 2
    try:
        written = regenerate(args.out)
    except TwsbError as exc:
        print(f"twsbgen.regenerate: error: {exc}", file=sys.stderr)
        return 2
    for path in written:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
