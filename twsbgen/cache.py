"""On-disk caches: derived models, compiled C libraries, closed-loop images and drawn plots, so a
command does not redo work an earlier run already did. A cache only saves time: whatever it
holds, or fails to hold, a command gives the same result, at worst more slowly.

Entries live in the user cache directory (platformdirs' ``user_cache_dir("twsbgen")``, or
``$TWSBGEN_CACHE_DIR``), one file per key. A key (:func:`key`) is the SHA-256 of everything the
entry depends on (for a model the robot file's content hash, for a compiled function its C or
CasADi serialisation, the compiler's version and flags, for a plot what it shows, and the source
of the modules that build each), and of the twsbgen, CasADi and SymPy versions, which
:func:`key` adds itself: an entry of another version has another key and is never found.

Nothing read from the folder is trusted because of where it lies:

- An entry carries the SHA-256 of its kind, its key and its payload, checked before the payload
  is used: a corrupt or truncated entry, or another key's entry copied or renamed under this
  key, fails the check, is removed, and is built again.
- Values are stored as JSON (:func:`write_value`), never pickled: reading an entry builds data
  (numbers, strings, bytes, twsbgen's own dataclasses, SymPy expressions parsed from their
  ``srepr`` by a whitelist, never evaluated) and can run no code the entry brings.
- The folder must be the user's own: owned by this user and writable by no one else (created
  0700). A shared or foreign folder could hold entries anyone made to pass the check (a
  compiled library is loaded, so it would run their code), so it is refused and the command
  runs without the disk cache.

A folder that cannot be used (refused as above, read-only, a path through a file, a full disk)
only makes commands slower: one warning line on stderr, once per process, and the command
builds what it needs in memory. An entry is written to a temporary file in the same folder and
renamed into place (atomic: concurrent runs writing one key leave one whole entry). ``twsbgen
--no-cache`` (or ``TWSBGEN_NO_CACHE=1``) bypasses reading and writing.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import stat
import sys
import tempfile
from pathlib import Path

__all__ = ["enabled", "set_enabled", "directory", "key", "versions", "installed_version",
           "compiler_version", "sources", "read", "write", "read_value", "write_value", "remember",
           "prune", "MAGIC"]

MAGIC = b"twsbgen-cache 2\n"
_state = {"enabled": None, "warned": False}


def enabled() -> bool:
    """False under --no-cache or TWSBGEN_NO_CACHE=1."""
    if _state["enabled"] is None:
        return os.environ.get("TWSBGEN_NO_CACHE", "") not in ("1", "true", "yes")
    return _state["enabled"]


def set_enabled(value: bool | None):
    """Turn the caches on or off for this process (None: back to the environment's choice)."""
    _state["enabled"] = value
    _state["warned"] = False


def directory(kind: str) -> Path | None:
    """The folder of one kind of entry ("models", "functions", "plots", ...), created on demand
    (0700); None, with one warning line per process, when the cache root or this folder cannot
    be made or is not the user's own (:func:`_unsafe`)."""
    root = os.environ.get("TWSBGEN_CACHE_DIR")
    if not root:
        import platformdirs
        root = platformdirs.user_cache_dir("twsbgen", appauthor=False)
    root = Path(root)
    for folder in (root, root / kind):
        try:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
            problem = _unsafe(folder.stat())
        except OSError as exc:
            problem = exc.strerror or str(exc)
        if problem:
            _warn(f"cache folder {folder}: {problem}")
            return None
    return root / kind


def _unsafe(st) -> str | None:
    """Why a folder with this stat may hold entries someone else wrote, or None. (POSIX owner
    and mode bits; elsewhere the user's profile folder is the user's by its ACL.)"""
    if not stat.S_ISDIR(st.st_mode):
        return "not a folder"
    if os.name != "posix":
        return None
    if st.st_uid != os.geteuid():
        return f"owned by another user (uid {st.st_uid})"
    if st.st_mode & 0o022:
        return f"writable by others (mode {stat.S_IMODE(st.st_mode):o}; chmod 700 makes it private)"
    return None


def _warn(problem: str):
    if not _state["warned"]:
        _state["warned"] = True
        print(f"twsbgen: warning: {problem}; running without the disk cache (only slower)",
              file=sys.stderr)


def _digest(*parts) -> str:
    """SHA-256 hex of the parts (str or bytes), each length-prefixed so that no two different
    part lists give the same text."""
    digest = hashlib.sha256()
    for part in parts:
        data = part if isinstance(part, bytes) else str(part).encode("utf-8")
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()


@functools.cache
def versions() -> tuple[str, ...]:
    """The twsbgen, CasADi and SymPy versions: in every key, and in a robustness campaign's
    identity. Read from the installed packages' metadata without importing them."""
    from .version import __version__
    return (f"twsbgen {__version__}", *(f"{p} {installed_version(p)}" for p in ("casadi", "sympy")))


def installed_version(package: str) -> str:
    """``package``'s installed version: from the name of its ``NAME-VERSION.dist-info`` folder
    beside it (a directory listing: importlib.metadata's import alone takes 50 ms, more than a
    second simulate's cache reads), else from importlib.metadata; "absent" if not installed."""
    found = importlib.util.find_spec(package)
    if found is not None and found.origin:
        beside = list(Path(found.origin).parent.parent.glob(f"{package}-*.dist-info"))
        if len(beside) == 1:
            return beside[0].name[len(package) + 1:-len(".dist-info")]
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version(package)
    except PackageNotFoundError:
        return "absent"


@functools.cache
def compiler_version(compiler: str) -> str:
    """The first line of ``compiler --version`` (a compiler's name says nothing of its release),
    for the keys of what it compiles; "unavailable" when it cannot run (compiling will say so)."""
    import subprocess
    try:
        done = subprocess.run([compiler, "--version"], capture_output=True, text=True,
                              stdin=subprocess.DEVNULL, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return f"{compiler}: unavailable"
    lines = done.stdout.splitlines()
    return f"{compiler}: {lines[0] if lines else 'unavailable'}"


def key(*parts) -> str:
    """The key of an entry that depends on ``parts`` (str or bytes) and on :func:`versions`."""
    return _digest(*versions(), *parts)


def sources(*modules: str) -> list[bytes]:
    """The source files' bytes of the named modules (dotted names), for a key's code part: an
    entry built by other code is never found. Found without importing a module not yet
    imported (a cached path that needs no SymPy keys on modules that import it)."""
    paths = [sys.modules[name].__file__ if name in sys.modules
             else importlib.util.find_spec(name).origin for name in modules]
    return [Path(path).read_bytes() for path in paths]


def _check(kind: str, name: str, payload: bytes) -> bytes:
    """What an entry's header holds: its kind, key and payload bound in one hash, so that an
    entry is valid under its own key only."""
    return _digest(kind, name, payload).encode("ascii")


def read(kind: str, name: str) -> bytes | None:
    """The payload stored under ``name``, or None if missing, disabled, or failing its check
    (a failing entry is removed, so the caller rebuilds and rewrites it)."""
    if not enabled():
        return None
    folder = directory(kind)
    if folder is None:
        return None
    try:
        data = (folder / name).read_bytes()
    except OSError:
        return None
    header = len(MAGIC) + 65
    payload = data[header:]
    if data[:len(MAGIC)] == MAGIC and data[len(MAGIC):header] == _check(kind, name, payload) + b"\n":
        return payload
    _remove(folder / name)
    return None


def write(kind: str, name: str, payload: bytes) -> Path | None:
    """Store ``payload`` under ``name`` atomically; returns the entry's path (None if disabled
    or the folder is not usable: a cache that cannot be written is only slower)."""
    if not enabled():
        return None
    folder = directory(kind)
    if folder is None:
        return None
    try:
        handle, temporary = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as out:
                out.write(MAGIC + _check(kind, name, payload) + b"\n")
                out.write(payload)
            os.replace(temporary, folder / name)
        except BaseException:
            _remove(Path(temporary))
            raise
    except OSError as exc:
        _warn(f"cache folder {folder}: {exc.strerror or exc}")
        return None
    return folder / name


def read_value(kind: str, name: str):
    """The value stored under ``name`` (:func:`write_value`), or None: missing, disabled,
    failing its check, or not readable by this version (the caller builds it again)."""
    payload = read(kind, name)
    if payload is None:
        return None
    import json
    try:
        return _decode(json.loads(payload))
    except Exception:   # noqa: BLE001: another version's classes, a payload that is not ours
        return None


def write_value(kind: str, name: str, value) -> Path | None:
    """:func:`write` of ``value`` as JSON (:func:`_encode`); None, nothing written, for a value
    the format does not hold (the cache is then only not used)."""
    import json
    try:
        text = json.dumps(_encode(value), separators=(",", ":"))
    except (TypeError, ValueError):
        return None
    return write(kind, name, text.encode("utf-8"))


def remember(kind: str, parts, compute):
    """``compute()``'s value (one :func:`write_value` stores) for the key of ``parts``: from the
    cache when an entry holds it, else computed and stored."""
    name = key(kind, *parts)
    value = read_value(kind, name)
    if value is None:
        value = compute()
        write_value(kind, name, value)
    return value


# --- the value format: JSON, with a tag for what JSON lacks -----------------------------------

def _encode(value):
    """JSON data for ``value``: None, bool, int, float, str and lists as themselves; a tuple,
    dict, bytes, a dataclass of twsbgen's, a SymPy expression or matrix as a one-key object
    naming what it is. TypeError for anything else."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, list):
        return [_encode(v) for v in value]
    if isinstance(value, tuple):
        return {"tuple": [_encode(v) for v in value]}
    if isinstance(value, dict):
        return {"dict": [[_encode(k), _encode(v)] for k, v in value.items()]}
    if isinstance(value, bytes):
        import base64
        return {"bytes": base64.b64encode(value).decode("ascii")}
    import dataclasses
    if dataclasses.is_dataclass(value) and type(value).__module__.startswith("twsbgen."):
        cls = type(value)
        return {"dataclass": f"{cls.__module__}:{cls.__qualname__}",
                "fields": {f.name: _encode(getattr(value, f.name))
                           for f in dataclasses.fields(value)}}
    if "sympy" in sys.modules:
        import sympy
        if isinstance(value, (sympy.Basic, sympy.MatrixBase)):
            return {"sympy": sympy.srepr(value)}
    raise TypeError(f"the cache does not store a {type(value).__name__}")


def _decode(data):
    """The value of :func:`_encode`'s ``data``; ValueError for anything it does not write."""
    if data is None or isinstance(data, (bool, int, float, str)):
        return data
    if isinstance(data, list):
        return [_decode(v) for v in data]
    tags = set(data) if isinstance(data, dict) else set()
    if tags == {"tuple"}:
        return tuple(_decode(v) for v in data["tuple"])
    if tags == {"dict"}:
        return {_decode(k): _decode(v) for k, v in data["dict"]}
    if tags == {"bytes"}:
        import base64
        return base64.b64decode(data["bytes"], validate=True)
    if tags == {"sympy"}:
        return _sympy(data["sympy"])
    if tags == {"dataclass", "fields"}:
        return _dataclass(data["dataclass"], data["fields"])
    raise ValueError("not a cache value")


def _dataclass(name, fields):
    """An instance of a twsbgen dataclass already imported (no module is imported for it) with
    exactly the stored fields, made as pickle made it: without calling its __init__."""
    import dataclasses
    module, _, qualname = name.partition(":")
    cls = sys.modules.get(module) if module.startswith("twsbgen.") else None
    for part in qualname.split("."):
        cls = getattr(cls, part, None)
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise ValueError(f"not a twsbgen dataclass: {name}")
    if {f.name for f in dataclasses.fields(cls)} != set(fields):
        raise ValueError(f"{name}: other fields")
    value = object.__new__(cls)
    for field, item in fields.items():
        object.__setattr__(value, field, _decode(item))
    return value


def _sympy(text: str):
    """The SymPy object whose ``srepr`` is ``text``, parsed (ast) and built node by node from
    SymPy's own classes, never evaluated: calls of SymPy classes (string arguments only for the
    names of symbols and functions and the digits of a Float), SymPy's constants, numbers and
    lists; anything else is a ValueError."""
    import ast

    import sympy
    named = ("Symbol", "Dummy", "Float", "Function")

    def build(node, strings=False):
        if isinstance(node, ast.Constant) and type(node.value) in (int, float, bool) or (
                strings and isinstance(node, ast.Constant) and type(node.value) is str):
            return node.value
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            value = build(node.operand)
            if type(value) in (int, float):
                return -value
        if isinstance(node, (ast.List, ast.Tuple)):
            return [build(e) for e in node.elts]
        if isinstance(node, ast.Name):
            value = getattr(sympy, node.id, None)
            if isinstance(value, sympy.Basic):        # pi, E, I, oo, nan, zoo
                return value
        if isinstance(node, ast.Call):
            if isinstance(node.func, ast.Name):
                cls = getattr(sympy, node.func.id, None)
                if not (isinstance(cls, type) and issubclass(cls, (sympy.Basic, sympy.MatrixBase))):
                    raise ValueError(f"not a SymPy class: {node.func.id}")
                strings = node.func.id in named
            else:   # an undefined function applied: Function('f')(x)
                cls = build(node.func)
                if not isinstance(cls, sympy.FunctionClass):
                    raise ValueError("a call of something that is not a function")
                strings = False
            args = [build(a, strings) for a in node.args]
            kwargs = {k.arg: build(k.value, strings) for k in node.keywords if k.arg}
            if len(kwargs) != len(node.keywords):
                raise ValueError("** in a SymPy call")
            return cls(*args, **kwargs)
        raise ValueError(f"not SymPy's srepr: {ast.dump(node)[:80]}")

    return build(ast.parse(text, mode="eval").body)


def prune(kind: str, keep: int):
    """Remove all but the ``keep`` newest entries of ``kind`` (for kinds written on every new
    input, such as plots: the cache does not grow without bound)."""
    if not enabled():
        return
    folder = directory(kind)
    if folder is None:
        return
    try:
        entries = [(p.stat().st_mtime, p) for p in folder.iterdir() if p.is_file()]
    except OSError:
        return
    for _, path in sorted(entries, reverse=True)[keep:]:
        _remove(path)


def _remove(path: Path):
    try:
        path.unlink()
    except OSError:
        pass
