"""The files twsbgen ships beside its code: Jinja templates, example robots and gains, the docs.

In a checkout (or an editable install) they are the top-level folders templates/, examples/ and
docs/ of the source tree; in an installed wheel the build copies them into the package as
twsbgen/_data/<kind>/ (setup.py's build_py), read here with importlib.resources. Every reader of
these files goes through :func:`folder`, so the two layouts behave the same.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

from .errors import TwsbError

__all__ = ["KINDS", "folder", "names", "read_text", "describe", "source_tree", "template_loader"]

KINDS = ("templates", "examples", "docs")
_TREE = Path(__file__).resolve().parents[1]


def source_tree():
    """The twsbgen checkout this module runs from, or None when installed from a wheel."""
    return _TREE if (_TREE / "pyproject.toml").is_file() and (_TREE / "templates").is_dir() else None


def folder(kind):
    """The folder of ``kind`` (templates, examples, docs): a Path in a checkout, else an
    importlib.resources Traversable inside the installed package."""
    if kind not in KINDS:
        raise ValueError(kind)
    tree = source_tree()
    if tree is not None:
        return tree / kind
    return importlib.resources.files("twsbgen") / "_data" / kind


def names(kind, suffixes=None):
    """The file names directly in the folder of ``kind``, sorted (only ``suffixes`` if given)."""
    root = folder(kind)
    if not root.is_dir():
        raise TwsbError(f"twsbgen's {kind} are not installed (no {root})")
    return sorted(entry.name for entry in root.iterdir() if entry.is_file()
                  and (suffixes is None or entry.name.endswith(tuple(suffixes))))


def read_text(kind, name):
    """The text of ``name`` (a '/'-separated path) in the folder of ``kind``."""
    entry = folder(kind)
    for part in name.split("/"):
        entry = entry / part
    return entry.read_text(encoding="utf-8")


def describe(kind, name):
    """One line about a shipped file: a TOML's first comment or a .py's docstring, a doc's title."""
    for line in read_text(kind, name).splitlines():
        text = line.strip().lstrip("#").strip().strip('"').strip()
        if text:
            return text
    return ""


def template_loader():
    """A Jinja loader on the templates folder, wherever it is (a zip included)."""
    import jinja2

    root = folder("templates")
    if isinstance(root, Path):
        return jinja2.FileSystemLoader(str(root))

    def load(name):
        try:
            return read_text("templates", name)
        except (FileNotFoundError, NotADirectoryError):
            return None
    return jinja2.FunctionLoader(load)
