"""Output folders written all or nothing (:func:`output_dir`, :func:`write_files`), and the
deterministic headers of generated files."""

from __future__ import annotations

import contextlib
import ctypes
import errno
import functools
import os
import shutil
from pathlib import Path

from ..errors import TwsbError

__all__ = ["output_dir", "write_files", "header_lines", "written", "written_line", "MANIFEST",
           "exchange"]


MANIFEST = ".twsbgen-output"   # in each output folder: the files the command wrote
_STAGE = ".twsbgen-"            # prefix of the staging and previous-output folders beside it


@contextlib.contextmanager
def output_dir(target, user_files=()):
    """Yield an empty staging folder beside ``target``; on success, make it ``target`` in one
    step, on error remove it.

    A reader, or a run killed at any moment (SIGKILL included), sees the previous output or the
    new one, never a mix, and never no folder: an existing ``target`` is swapped with the
    staging folder by one atomic exchange (:func:`exchange`, renameat2 RENAME_EXCHANGE), then
    the old one is removed. Where the system has no exchange, two renames (target aside, staging
    in): a run killed between them leaves no ``target``, and the next run puts the old one back
    before anything else happens. What in ``target`` the previous run did not write (its MANIFEST
    says what it did) is the user's and is carried into the new folder: files by hard link,
    symbolic links as links, empty folders (:func:`_carry_users`). Stale staging folders of dead
    runs are removed first. ``user_files``: names the command writes only as a starting point
    for the user (left out of the MANIFEST, so the next run keeps them as the user's). A
    ``target`` that is a symbolic link to a folder stays one: the folder it points to is written.
    """
    target = Path(target)
    if target.is_symlink() and target.is_dir():
        target = target.resolve()       # the user's link stays: the output is its folder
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
    _carry_users(target, staging, ours | generated)
    if exchange(staging, target):   # one step: target is the old folder, then the new one
        shutil.rmtree(staging, ignore_errors=True)     # the old one, now under staging's name
        return
    # The fallback (no renameat2, or a file system without RENAME_EXCHANGE): two renames, between
    # which target is missing; the next run on it puts the old one back (_recover).
    aside = target.parent / f"{_STAGE}{target.name}.old.{os.getpid()}"
    os.rename(target, aside)
    os.rename(staging, target)
    shutil.rmtree(aside, ignore_errors=True)


def _carry_users(target, staging, ours):
    """Carry into ``staging`` what in ``target`` the command did not write (``ours``: the names
    this run and the last one wrote): the user's files by hard link (a copy where links fail),
    their symbolic links as links (never followed: a link to a folder inside is the user's, its
    folder too), their empty folders. A folder that held only the last run's files is not kept."""
    ours_folders = {str(parent) for name in ours for parent in Path(name).parents}
    for root, folders, files in os.walk(target):
        here = Path(root)
        for name in folders + files:
            path = here / name
            rel = str(path.relative_to(target))
            dest = staging / rel
            if rel in ours or rel.startswith(_STAGE) or os.path.lexists(dest):
                continue
            if path.is_symlink():
                dest.parent.mkdir(parents=True, exist_ok=True)
                os.symlink(os.readlink(path), dest)
            elif path.is_dir():
                if rel not in ours_folders and not any(path.iterdir()):
                    dest.mkdir(parents=True)
                    shutil.copystat(path, dest)
            else:
                dest.parent.mkdir(parents=True, exist_ok=True)
                try:
                    os.link(path, dest, follow_symlinks=False)
                except OSError:
                    shutil.copy2(path, dest)


RENAME_EXCHANGE = 2   # <linux/fs.h>: renameat2 swaps the two names atomically
_AT_FDCWD = -100


@functools.lru_cache(maxsize=None)
def _renameat2():
    """libc's renameat2 (glibc 2.28+ on Linux), or None where the system has none."""
    try:
        function = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                         ctypes.c_uint]
    function.restype = ctypes.c_int
    return function


def exchange(a, b) -> bool:
    """Swap the names of the existing folders ``a`` and ``b`` in one step (renameat2 with
    RENAME_EXCHANGE): True when done; False, nothing changed, where the system or the file
    system cannot (then the caller falls back to two renames). OSError on other failures."""
    function = _renameat2()
    if function is None:
        return False
    if function(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(b))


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
