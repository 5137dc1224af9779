"""On-disk caches: derived models, compiled CasADi functions and drawn plots, so a command does
not redo work an earlier run already did.

Entries live in the user cache directory (platformdirs' ``user_cache_dir("twsbgen")``, or
``$TWSBGEN_CACHE_DIR``), one file per key. A key is the SHA-256 of everything the entry depends
on: for a model the robot file's content hash, the twsbgen and SymPy versions; for a compiled
function its CasADi serialisation, the CasADi version, the compiler and its flags; for a plot
what it shows and the code that draws it (reports.painter); for a robot's plain summary
(spec.robot_summary) and a closed loop's image (simulate.ClosedLoop.load), which let a second
simulate run without SymPy, the file's bytes, the law's structure, the versions and the source
of the modules that build them. An entry is
written to a temporary file in the same folder and renamed into place (atomic: concurrent runs
writing one key leave one whole entry), and it carries the SHA-256 of its payload, checked
before the payload is used: a stale entry has another key and is never found, a corrupt or
truncated one fails the check and is rebuilt. ``twsbgen --no-cache`` (or
``TWSBGEN_NO_CACHE=1``) bypasses reading and writing.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
from pathlib import Path

__all__ = ["enabled", "set_enabled", "directory", "key", "sources", "read", "write",
           "read_value", "write_value", "remember", "prune", "MAGIC"]

MAGIC = b"twsbgen-cache 1\n"
_state = {"enabled": None}


def enabled() -> bool:
    """False under --no-cache or TWSBGEN_NO_CACHE=1."""
    if _state["enabled"] is None:
        return os.environ.get("TWSBGEN_NO_CACHE", "") not in ("1", "true", "yes")
    return _state["enabled"]


def set_enabled(value: bool | None):
    """Turn the caches on or off for this process (None: back to the environment's choice)."""
    _state["enabled"] = value


def directory(kind: str) -> Path:
    """The folder of one kind of entry ("models", "functions", "plots", ...), created on demand."""
    root = os.environ.get("TWSBGEN_CACHE_DIR")
    if not root:
        import platformdirs
        root = platformdirs.user_cache_dir("twsbgen", appauthor=False)
    folder = Path(root) / kind
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def key(*parts) -> str:
    """SHA-256 hex of the parts (str or bytes), each length-prefixed so that no two
    different part lists give the same text."""
    digest = hashlib.sha256()
    for part in parts:
        data = part if isinstance(part, bytes) else str(part).encode("utf-8")
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()


def sources(*modules: str) -> list[bytes]:
    """The source files' bytes of the named modules (dotted names), for a key's code part: an
    entry built by other code is never found. Found without importing a module not yet
    imported (a cached path that needs no SymPy keys on modules that import it)."""
    paths = [sys.modules[name].__file__ if name in sys.modules
             else importlib.util.find_spec(name).origin for name in modules]
    return [Path(path).read_bytes() for path in paths]


def read(kind: str, name: str) -> bytes | None:
    """The payload stored under ``name``, or None if missing, disabled, or failing its check
    (a failing entry is removed, so the caller rebuilds and rewrites it)."""
    if not enabled():
        return None
    path = directory(kind) / name
    try:
        data = path.read_bytes()
    except OSError:
        return None
    header = len(MAGIC) + 65
    payload = data[header:]
    if (data[:len(MAGIC)] == MAGIC and len(data) > header
            and data[len(MAGIC):header - 1].decode("ascii", "replace")
            == hashlib.sha256(payload).hexdigest()):
        return payload
    _remove(path)
    return None


def write(kind: str, name: str, payload: bytes) -> Path | None:
    """Store ``payload`` under ``name`` atomically; returns the entry's path (None if disabled
    or the folder is not writable: a cache that cannot be written is only slower)."""
    if not enabled():
        return None
    try:
        folder = directory(kind)
        handle, temporary = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as out:
                out.write(MAGIC + hashlib.sha256(payload).hexdigest().encode("ascii") + b"\n")
                out.write(payload)
            os.replace(temporary, folder / name)
        except BaseException:
            _remove(Path(temporary))
            raise
    except OSError:
        return None
    return folder / name


def read_value(kind: str, name: str):
    """The value pickled under ``name`` (:func:`write_value`), or None: missing, disabled,
    failing its check, or not readable by this version (the caller builds it again)."""
    payload = read(kind, name)
    if payload is None:
        return None
    import pickle
    try:
        return pickle.loads(payload)
    except Exception:   # another version's classes, or a payload that is not a pickle
        return None


def write_value(kind: str, name: str, value) -> Path | None:
    """:func:`write` of ``value`` pickled."""
    import pickle
    return write(kind, name, pickle.dumps(value, protocol=4))


def remember(kind: str, parts, compute):
    """``compute()``'s value (picklable) for the key of ``parts``: from the cache when an
    entry holds it, else computed and stored."""
    name = key(kind, *parts)
    value = read_value(kind, name)
    if value is None:
        value = compute()
        write_value(kind, name, value)
    return value


def prune(kind: str, keep: int):
    """Remove all but the ``keep`` newest entries of ``kind`` (for kinds written on every new
    input, such as plots: the cache does not grow without bound)."""
    if not enabled():
        return
    try:
        entries = [(p.stat().st_mtime, p) for p in directory(kind).iterdir() if p.is_file()]
    except OSError:
        return
    for _, path in sorted(entries, reverse=True)[keep:]:
        _remove(path)


def _remove(path: Path):
    try:
        path.unlink()
    except OSError:
        pass
