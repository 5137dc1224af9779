"""Rewrite generated/: the committed firmware and Python reference of the paper robot.

\b
    python -m twsbgen.regenerate            # or: make regenerate
    python -m twsbgen.regenerate --out DIR  # somewhere else (the freshness test does this)

generated/stm32f4/ is `twsbgen emit-c examples/paper_sim.toml --controller
examples/anpd_gains.toml --board stm32f4`, generated/python/ the matching `emit-py`. Files of
those two folders that generation no longer produces are removed (build products of `make`,
*.o *.elf *.map, are left alone).
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "examples" / "paper_sim.toml"
CONTROLLER = ROOT / "examples" / "anpd_gains.toml"
GENERATED = ROOT / "generated"
# generated/ is printed by this SymPy (constraints.txt pins it): another version may print the
# same law differently, so regenerating with it is refused.
SYMPY_PIN = "1.14.0"
# What `make` leaves in generated/stm32f4: not generated files, never compared or removed.
BUILD_PRODUCTS = (".o", ".elf", ".map", ".su", ".so")


def generated_files():
    """{relative path: text} of everything under generated/."""
    from . import boards
    from .codegen.render import board_files, generate
    from .spec import load_controller, load_robot

    spec, controller = load_robot(ROBOT), load_controller(CONTROLLER)
    result = generate(spec, controller)
    files = {f"stm32f4/{name}": text for name, text in result.controller.items()}
    files.update({f"stm32f4/{name}": text
                  for name, text in board_files(spec, controller, boards.get("stm32f4")).items()})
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


@click.command(help=__doc__, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=GENERATED,
              help="Target folder (default: generated/).")
def main(out):
    import sympy

    from .errors import TwsbError
    if sympy.__version__ != SYMPY_PIN:
        click.echo(f"twsbgen.regenerate: error: generated/ is printed with SymPy {SYMPY_PIN} (the "
                   f"version constraints.txt pins; make regenerate installs it); this is {sympy.__version__}", err=True)
        sys.exit(2)
    try:
        written = regenerate(out)
    except TwsbError as exc:
        click.echo(f"twsbgen.regenerate: error: {exc}", err=True)
        sys.exit(2)
    for path in written:
        click.echo(f"wrote {path}")


if __name__ == "__main__":
    main(prog_name="python -m twsbgen.regenerate")
