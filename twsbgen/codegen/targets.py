"""Code-generation targets: what differs between the languages the controller is printed in.

SymForce's backends are the model: each target is a small config (its printer, how it names
the program's inputs, parameters and derived values, its templates, its literal syntax, how it
writes a comment and how it escapes free text), so that twsbgen.codegen.render stays target-
agnostic. Adding a language means a :class:`Target` and its templates, registered with
:func:`register` (the shipped ones, C and Python, are here; docs/architecture.md, "How to add a
target language"; tests/test_recipes.py follows that recipe with a target of its own).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .. import text
from ..errors import TwsbError
from .printers import ControllerCPrinter, ControllerPythonPrinter, c_float_literal

__all__ = ["Target", "TARGETS", "C", "PYTHON", "register", "unregister", "get", "MAKE_COMMENT", "c_comment_block",
           "python_comment_block", "make_comment_block"]


def c_comment_block(lines):
    return "/*\n" + "".join(f" * {text.c_comment(line)}\n" for line in lines) + " */"


def python_comment_block(lines):
    return "".join(f"# {text.python_comment(line)}\n" for line in lines).rstrip("\n")


def make_comment_block(lines):
    out = []
    for line in lines:
        escaped = text.python_comment(line)
        # A Makefile comment ending in a backslash would continue onto the next line.
        out.append(f"# {escaped}." if escaped.endswith("\\") else f"# {escaped}")
    return "\n".join(out)


def python_text(value):
    """Free text inside the reference's comments and docstring: one printable ASCII line
    with no quote that could end the docstring."""
    return text.python_comment(value).replace('"', "'")


@dataclass(frozen=True)
class Target:
    """name: "c" or "python"; printer: the Float32 printer class; names: how inputs,
    parameters and derived values are read (a format with the symbol name);
    templates: (template under templates/, output file name); literal: number -> literal text;
    comment: header lines -> a comment block; escape: free text -> text that is only text there;
    finite: a format that tests one value for finiteness; conjunction: the logical "and";
    template_folder: where its templates are (None: the templates/ of the twsbgen tree).
    """
    name: str
    printer: type
    names: dict
    templates: tuple
    literal: Callable
    comment: Callable
    escape: Callable
    finite: str
    conjunction: str
    template_folder: Path | None = None


C = Target(
    name="c", printer=ControllerCPrinter,
    names={"measurement": "m->{}", "reference": "r->{}", "parameter": "p->{}", "derived": "c->{}"},
    templates=(("c/twsb_controller.h.j2", "twsb_controller.h"),
               ("c/twsb_controller.c.j2", "twsb_controller.c")),
    literal=c_float_literal, comment=c_comment_block, escape=text.c_comment,
    finite="isfinite({})", conjunction=" &&")

PYTHON = Target(
    name="python", printer=ControllerPythonPrinter,
    names={"measurement": 'm["{}"]', "reference": 'r["{}"]', "parameter": 'p["{}"]',
           "derived": 'd["{}"]'},
    templates=(("python/twsb_controller_ref.py.j2", "twsb_controller_ref.py"),),
    literal=lambda value: repr(float(value)), comment=python_comment_block, escape=python_text,
    finite="np.isfinite({})", conjunction=" and")

# Board files are C sources and Makefiles: C's escaping, and Make's comment syntax.
MAKE_COMMENT = make_comment_block

TARGETS = {t.name: t for t in (C, PYTHON)}


def register(target: Target) -> Target:
    """Add ``target`` to TARGETS (render.generate_target prints it); a name taken is refused."""
    if target.name in TARGETS:
        raise TwsbError(f"a target named '{target.name}' is already registered")
    TARGETS[target.name] = target
    return target


def unregister(name: str) -> None:
    """Remove a registered target (the shipped c and python stay)."""
    if name in (C.name, PYTHON.name):
        raise TwsbError(f"the shipped target '{name}' cannot be removed")
    TARGETS.pop(name, None)


def get(name: str) -> Target:
    """The registered target ``name``; TwsbError naming the registered ones otherwise."""
    if name not in TARGETS:
        raise TwsbError(f"unknown target '{name}' (registered: {', '.join(TARGETS)})")
    return TARGETS[name]
