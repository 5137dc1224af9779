"""The board family: what every --board value is, and what the rest of twsbgen may ask of one.

A :class:`Board` is a family of boards (stm32f4, qemu, simavr, host, ...): its name and one-line
summary (the CLI's --board help), the templates it renders beside the controller, the template
context it computes, the board file it reads (its *description*: what a board TOML file loads into,
one type per family) and its cross-checks against the robot and controller, a build hint, and
the hooks SIL and PIL use (``pil``). codegen.render renders whatever a Board lists; twsbgen.sil and
pil.py ask the family of a description (``description.family``) instead of naming one.
Importing this module costs nothing (no SymPy, CasADi or Jinja): the registry imports every
family at the CLI's --help, so a family imports its heavy parts inside its methods.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import TwsbError

__all__ = ["Board", "PilRecipe"]


@dataclass(frozen=True)
class PilRecipe:
    """How processor-in-the-loop runs a family's emitted folder: ``make <target>`` builds
    ``elf``, which ``emulator`` (a command line, the ELF appended after -kernel) boots;
    ``tools``: the programs that takes, ``install``: how to get them (for the error).
    ``argv``: instead, the whole command line, each word a format string of ``elf`` and
    ``folder`` (absolute paths: the ELF, the built folder), e.g. a host runner the target
    built: ("{folder}/runner", "{elf}"). Either way it runs in the folder of the pipes.
    ``pwm_top``: the emulator reads the motors' PWM from the pins and appends each motor's
    signed compare count (of pwm_top) to the record line; None: it does not.
    ``refuses``: (fault kind, why) pairs: the --fault kinds (twsbgen.sil) its board cannot
    act out, e.g. a NaN on a bus that carries integers."""
    target: str
    elf: str
    emulator: tuple
    tools: tuple
    install: str
    argv: tuple | None = None
    pwm_top: int | None = None
    refuses: tuple = ()

    def command(self, folder, elf) -> list:
        """The emulator's command line for the built ``folder`` and its ``elf``."""
        if self.argv is None:
            return [*self.emulator, "-kernel", str(elf)]
        return [word.format(elf=str(elf), folder=str(folder)) for word in self.argv]


class Board:
    """A board family. Subclass it, set the class attributes, override what differs, and
    register an instance (twsbgen.boards.register); docs/architecture.md's "How to add a board".

    templates, user_files, python_templates: (template, output file name) pairs; a template is
    a path under ``template_folder`` (None: the shipped templates/board/). user_files are the
    user's to edit, written only where missing; python_templates render with the Python
    target's escaping (references of board-layer C)."""

    name: str = ""
    summary: str = ""
    build_hint: str = "make"
    templates: tuple = ()
    user_files: tuple = ()
    python_templates: tuple = ()
    template_folder: Path | None = None
    pil: PilRecipe | None = None        # None: the family has no processor-in-the-loop run

    def load(self, path):
        """The family's description of the board file ``path``; SpecError naming file and key.
        A family without board files refuses one (it would be ignored otherwise)."""
        raise TwsbError(f"{path}: --board {self.name} reads no board file (drop --board-file)")

    def default_description(self):
        """The description used when no board file is given (None: the family has none)."""
        return None

    def description(self, path=None):
        """load(path), or the default description without a path."""
        return self.default_description() if path is None else self.load(path)

    def check(self, description, controller, spec):
        """Cross-checks of ``description`` with the controller and robot (SpecError); context()
        makes them too, so a command that renders nothing (pil) calls this one."""

    def context(self, spec, controller, description) -> dict:
        """The template variables of this family for ``controller`` on ``spec`` (and the
        ``description`` from description()); checks them against each other first."""
        return {}

    def pwm_top(self, description) -> int | None:
        """The motor PWM period's counts (a duty is applied in steps of 1/top; twsbgen.sil's
        motor model), None where the family does not say (taken as continuous)."""
        return None

    def inputs(self, description) -> list:
        """(file name, digest) of the board's own input files, for the generated headers."""
        return []

    def warnings(self, description) -> list:
        """Lines for stderr about a legal but likely wrong ``description`` (emit-c and pil
        print them; nothing fails): e.g. stm32f4's pins on the Discovery's LEDs."""
        return list(getattr(description, "warnings", ()) or ())

    def __repr__(self):
        return f"<board {self.name}>"
