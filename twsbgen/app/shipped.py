"""The use case of `twsbgen examples copy`, and the lookup of a shipped example or doc page.

This module owns :func:`copy_examples` (shipped example files copied into a folder of the
user's) and :func:`shipped_name` (a name given on the command line to the shipped file it
means), which `twsbgen examples` and `twsbgen docs` (:mod:`twsbgen.commands.shipped`) use. The
shipped files themselves are :mod:`twsbgen.resources`'.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["EXAMPLE_SUFFIXES", "shipped_name", "copy_examples"]

EXAMPLE_SUFFIXES = (".toml", ".py")


def shipped_name(kind: str, name: str, suffixes) -> str:
    """The shipped file of ``kind`` ("examples" or "docs") that ``name`` means (itself, or with
    one of ``suffixes``); TwsbError listing the available ones when there is none."""
    from ..errors import TwsbError
    from ..resources import names

    available = names(kind, suffixes)
    for candidate in (name, *(name + s for s in suffixes)):
        if candidate in available:
            return candidate
    shown = ", ".join(Path(n).stem if kind == "docs" else n for n in available)
    raise TwsbError(f"no {kind[:-1] if kind == 'examples' else 'doc'} named '{name}' "
                    f"(available: {shown})")


def copy_examples(names, folder, force: bool = False) -> list:
    """Copy the shipped examples ``names`` (with or without .toml / .py; "all" for every one)
    into ``folder`` (made if missing); a file already there is refused unless ``force``.
    Returns the names copied. TwsbError (one line) on an unknown name or a folder that cannot
    be written."""
    from ..errors import TwsbError
    from ..resources import names as shipped, read_text

    chosen = (shipped("examples", EXAMPLE_SUFFIXES) if "all" in names
              else [shipped_name("examples", n, EXAMPLE_SUFFIXES) for n in names])
    chosen = list(dict.fromkeys(chosen))
    folder = Path(folder)
    existing = [n for n in chosen if (folder / n).exists()]
    if existing and not force:
        raise TwsbError(f"{folder / existing[0]}: exists (give --force to overwrite)")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for name in chosen:
            (folder / name).write_text(read_text("examples", name))
    except OSError as exc:
        raise TwsbError(f"{folder}: cannot write the examples: {exc.strerror or exc}") from None
    return chosen
