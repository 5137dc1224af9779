"""The campaign folder's own files: the chunk files of OUT/chunks/ (:func:`save_chunk`,
:func:`load_chunk`: each stamped with the campaign's hash, seed and index) and the manifest
OUT/campaign.json's text (:func:`manifest_text`: the plan's identity, and the SHA-256 of each
saved chunk, :func:`record_chunks`, :func:`chunk_hashes`), so that resume recomputes a chunk that
is damaged, another campaign's, or edited since it was saved. The plan itself (what the
manifest holds, read back by ``runner.read_plan``) is :class:`~.runner.Plan`'s."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import signal
import tempfile
import threading
from pathlib import Path

import numpy as np

__all__ = ["MANIFEST", "save_chunk", "load_chunk", "chunk_hashes", "record_chunks",
           "manifest_text", "chunk_path", "atomic_write", "signals_deferred"]

MANIFEST = "campaign.json"


def chunk_path(out, index):
    return Path(out) / "chunks" / f"chunk-{index:06d}.npz"


@contextlib.contextmanager
def signals_deferred():
    """Ctrl-C and SIGTERM wait for the block's end, then arrive as they would have. An interrupt
    inside np.savez leaves its zip with an open member, whose close then raises a ValueError
    that replaces the KeyboardInterrupt: a traceback and exit 1 where the run should end in
    one line with 130. The blocks it guards take milliseconds. Outside the main thread (where
    no signal handler can be set, and none runs) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    kinds = (signal.SIGINT, signal.SIGTERM)
    handlers = {kind: signal.signal(kind, lambda signum, frame: caught.append(signum))
                for kind in kinds}
    try:
        yield
    finally:
        for kind, handler in handlers.items():
            signal.signal(kind, handler)
        if caught:
            signal.raise_signal(caught[0])


def atomic_write(path, write):
    """Write ``path`` whole or not at all: ``write(tmp)`` a temporary file beside it, renamed
    over it, with Ctrl-C and SIGTERM held until it is done (:func:`signals_deferred`). An error
    names ``path``, not the temporary file (a folder in a chunk's place)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    os.close(fd)
    try:
        with signals_deferred():
            write(tmp)
            try:
                os.replace(tmp, path)
            except OSError as exc:
                raise OSError(exc.errno, exc.strerror, str(path)) from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_chunk(out, index, cols, plan) -> str:
    """Write chunk ``index`` (its columns) to OUT/chunks/, stamped with the campaign's hash
    (Plan.digest), seed and index, through a temporary file and a rename (whole or absent);
    returns the file's SHA-256 (for the manifest's record, :func:`record_chunks`)."""
    digest = []

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, __order__=np.array(list(cols)), __campaign__=np.array(plan.digest),
                     __seed__=np.array(plan.seed), __index__=np.array(index), **cols)
        digest.append(hashlib.sha256(Path(tmp).read_bytes()).hexdigest())
    atomic_write(chunk_path(out, index), write)
    return digest[0]


def load_chunk(out, index, plan, hashes=None):
    """(columns, None) of the saved chunk ``index`` of ``plan``; (None, None) if there is no
    file; (None, why) if the file is unreadable (truncated, corrupt: the zip's CRC fails), is
    not this chunk of this campaign (another hash, seed, index, controllers or samples), or is
    not the file that was saved: its SHA-256 is not the one the manifest keeps for it
    (``hashes``, {index: sha256}, default the manifest's: :func:`chunk_hashes`). The stamps
    and rows say whose chunk a file is; only the hash tells that its numbers were not edited."""
    path = chunk_path(out, index)
    if not path.exists():
        return None, None
    if hashes is None:
        hashes = chunk_hashes(out)
    try:
        data = path.read_bytes()
        # Our own file object: np.load leaves its file open when the zip is damaged.
        with io.BytesIO(data) as f, np.load(f, allow_pickle=False) as data_:
            stamp = (str(data_["__campaign__"]), int(data_["__seed__"]), int(data_["__index__"]))
            cols = {str(k): data_[str(k)] for k in data_["__order__"]}
    except KeyError:
        return None, "it has no campaign stamp"
    except Exception as exc:  # noqa: BLE001: a damaged zip raises many kinds; any is "unreadable"
        return None, f"it is unreadable ({type(exc).__name__}: {exc})"
    if stamp[0] != plan.digest:
        return None, "it belongs to another campaign (its campaign hash differs)"
    if stamp[1:] != (plan.seed, index):
        return None, f"it is stamped seed {stamp[1]}, chunk {stamp[2]}"
    start, stop = plan.chunk_range(index)
    try:
        ok = (set(cols["controller"]) == {c[0] for c in plan.controllers}
              and np.all(cols["chunk"] == index)
              and np.array_equal(np.unique(cols["sample"]), np.arange(start, stop)))
    except (KeyError, TypeError, ValueError):
        ok = False
    if not ok:
        return None, "its rows are not those of this chunk"
    if hashes.get(index) != hashlib.sha256(data).hexdigest():
        return None, (f"its SHA-256 is not the one {MANIFEST} keeps for it (changed since it was "
                      "saved)" if index in hashes else f"{MANIFEST} keeps no SHA-256 of it")
    return cols, None


def manifest_text(plan, hashes=None):
    """The manifest's text: the plan's (its identity, :attr:`Plan.digest`), and with ``hashes``
    the saved chunks' SHA-256 under "chunks" (not part of the identity)."""
    data = plan.manifest()
    if hashes is not None:
        data["chunks"] = {str(i): hashes[i] for i in sorted(hashes)}
    return json.dumps(data, indent=2, sort_keys=True) + "\n"


def chunk_hashes(out) -> dict:
    """{index: sha256} of the chunks the manifest in ``out`` records as saved ({} if none)."""
    try:
        data = json.loads((Path(out) / MANIFEST).read_text()).get("chunks", {})
        return {int(i): str(h) for i, h in data.items()}
    except (OSError, ValueError, AttributeError, TypeError):
        return {}


def record_chunks(out, plan, hashes):
    """Rewrite the manifest with the saved chunks' ``hashes`` (atomically: whole or the last)."""
    atomic_write(Path(out) / MANIFEST, lambda tmp: Path(tmp).write_text(manifest_text(plan, hashes)))
