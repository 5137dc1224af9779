"""Output folders written all or nothing (:func:`output_dir`, :func:`write_files`), and the
deterministic headers of generated files."""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

from ..errors import TwsbError

__all__ = ["output_dir", "write_files", "header_lines", "written", "written_line", "MANIFEST"]


MANIFEST = ".twsbgen-output"   # in each output folder: the files the command wrote
_STAGE = ".twsbgen-"            # prefix of the staging and previous-output folders beside it


@contextlib.contextmanager
def output_dir(target, user_files=()):
    """Yield an empty staging folder beside ``target``; on success, make it ``target`` in one
    rename, on error remove it.

    A reader, or a run killed at any moment (SIGKILL included), sees the previous output or the
    new one, never a mix. Files in ``target`` that the previous run did not write (its MANIFEST
    says which it did) are the user's: they are carried into the new folder by hard link. Stale
    staging folders of dead runs are removed, and a previous output left aside by a run killed
    between its two renames is put back, before anything else happens. ``user_files``: names
    the command writes only as a starting point for the user (left out of the MANIFEST, so the
    next run keeps them as the user's).
    """
    target = Path(target)
    if _contains_cwd(target):
        raise TwsbError(f"{target}: the output folder must not be the current folder or contain it")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        _recover(target)
        if target.exists() and not target.is_dir():
            raise TwsbError(f"{target}: exists and is not a folder")
        if not os.access(target.parent, os.W_OK) or (target.exists() and not os.access(target, os.W_OK)):
            raise PermissionError(13, "Permission denied")
        staging = target.parent / f"{_STAGE}{target.name}.new.{os.getpid()}"
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir()
    except OSError as exc:
        raise TwsbError(f"{target}: cannot write output folder: {exc.strerror or exc}") from None
    try:
        yield staging
        _commit(staging, target, set(user_files))
    except OSError as exc:     # disk full, permissions: one line, the old output untouched
        raise TwsbError(f"{target}: cannot write the output: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _contains_cwd(target):
    try:
        cwd, folder = Path.cwd().resolve(), target.resolve()
    except OSError:
        return False
    return cwd == folder or folder in cwd.parents


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _recover(target):
    """Clean up after runs on ``target`` that died: remove their staging folders, and put back
    a previous output that a run set aside and could not replace."""
    for entry in target.parent.glob(f"{_STAGE}{target.name}.*"):
        kind, _, pid = entry.name[len(_STAGE) + len(target.name) + 1:].partition(".")
        if not pid.isdigit() or kind not in ("new", "old"):
            continue
        if int(pid) != os.getpid() and _alive(int(pid)):
            continue                       # a concurrent run's
        if kind == "old" and not target.exists():
            os.rename(entry, target)
        else:
            shutil.rmtree(entry, ignore_errors=True)


def _commit(staging, target, user_files):
    written = sorted(str(p.relative_to(staging)) for p in staging.rglob("*")
                     if p.is_file() and str(p.relative_to(staging)) not in user_files)
    (staging / MANIFEST).write_text("".join(f"{name}\n" for name in written))
    if not target.exists():
        os.rename(staging, target)
        return
    ours = set(written) | {MANIFEST} | {name for name in user_files if (staging / name).exists()}
    previous = target / MANIFEST
    generated = set(previous.read_text().splitlines()) if previous.is_file() else set()
    for path in sorted(target.rglob("*")):
        name = str(path.relative_to(target))
        if path.is_dir() or name in ours or name in generated or name.startswith(_STAGE):
            continue
        dest = staging / name                       # the user's file: keep it
        if dest.exists():
            continue
        dest.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(path, dest)
        except OSError:
            shutil.copy2(path, dest)
    aside = target.parent / f"{_STAGE}{target.name}.old.{os.getpid()}"
    os.rename(target, aside)
    os.rename(staging, target)
    shutil.rmtree(aside, ignore_errors=True)


def written(target):
    """The files the last command wrote into ``target`` (its MANIFEST), sorted."""
    manifest = Path(target) / MANIFEST
    return manifest.read_text().splitlines() if manifest.is_file() else []


def written_line(target, limit=12, on_disk=False):
    """'wrote N files to TARGET: a, b, ...', every file named, each subfolder's file counted
    when there are more than ``limit``. on_disk: every file in TARGET, for a command that
    writes some outside output_dir (robustness: its chunks and campaign.json)."""
    names = (sorted(str(p.relative_to(target)) for p in Path(target).rglob("*")
                    if p.is_file() and p.name != MANIFEST) if on_disk else written(target))
    if len(names) > limit:
        top = {}
        for name in names:
            head, sep, _ = name.partition("/")
            top.setdefault(head + sep, []).append(name)
        shown = [k if len(v) == 1 and not k.endswith("/") else f"{k} ({len(v)} files)"
                 for k, v in top.items()]
    else:
        shown = names
    return f"wrote {len(names)} file{'' if len(names) == 1 else 's'} to {target}: {', '.join(shown)}"


def write_files(files: dict, out, user_files=()):
    """Write {file name: text} into the folder ``out``, all or nothing (:func:`output_dir`;
    ``user_files`` as there)."""
    with output_dir(out, user_files) as tmp:
        for name, text in files.items():
            (tmp / name).write_text(text)


def header_lines(kind, inputs):
    """Lines naming the generator and the inputs' hashes: no timestamp, so output is reproducible."""
    from importlib.metadata import version     # SymPy's, without importing it

    from ..version import __version__
    lines = [f"Generated by twsbgen {__version__} (SymPy {version('sympy')}): {kind}. Do not edit."]
    lines += [f"input {name}: sha256 {digest[:16]}" for name, digest in inputs]
    return lines
