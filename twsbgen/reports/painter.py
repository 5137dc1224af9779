"""Plots drawn in a second process that imports matplotlib while the command goes on.

A command's plots first pay matplotlib's import and its first drawing (fonts, caches): about
half a second before a line is drawn. :class:`Painter`, made at the command's start, starts
``python -m twsbgen.reports.painter``, which does that work on another core while the command
loads the model and simulates; :meth:`Painter.draw` then hands it the plot calls.

A child process of its own (not multiprocessing): multiprocessing's spawn would run the
caller's ``__main__`` again in the child (a script without a ``__main__`` guard would start
over), and fork copies a threaded caller's locks. The protocol: the parent writes pickled
``(function, args, kwargs)`` to the child's stdin (length-prefixed), the child answers each
with a pickled ``(ok, exception)`` on its stdout; EOF ends it. Where the child cannot be
started or dies, the calls run in the calling process.

:meth:`Painter.draw_files` also keeps what a call wrote in the disk cache (twsbgen.cache, kind
"plots"), keyed by the call's function and arguments (the runs' arrays, titles: everything the
plot shows), the source of its module and of reports.plotting, the matplotlib version and the
matplotlibrc files matplotlib reads: the same plot is never drawn twice (PNGs carry no date, so
the bytes are the same), and a command whose plots are all in the cache never imports
matplotlib. The cached bytes carry a checksum like every entry; ``--no-cache`` draws afresh.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import subprocess
import sys
import traceback
from pathlib import Path

__all__ = ["Painter", "PARALLEL", "files_key"]

#: Painter's default: draw in a painter process. False draws in the calling process (a test
#: that inspects the figures in-process sets it).
PARALLEL = True

#: The plot cache keeps this many calls' files (about 150 kB each for simulate's PNGs).
PLOTS_KEPT = 200


def _send(stream, value):
    data = pickle.dumps(value, protocol=4)
    stream.write(len(data).to_bytes(8, "little") + data)
    stream.flush()


def _receive(stream):
    size = stream.read(8)
    if len(size) < 8:
        raise EOFError("the painter process ended")
    data = stream.read(int.from_bytes(size, "little"))
    if len(data) < int.from_bytes(size, "little"):
        raise EOFError("the painter process ended")
    return pickle.loads(data)


def _matplotlib_inputs():
    """What else decides the pixels: matplotlib's version and the matplotlibrc files it may
    read (matplotlib.matplotlib_fname's candidates), found without importing matplotlib
    (importlib.metadata alone costs 50 ms)."""
    import importlib.util
    spec = importlib.util.find_spec("matplotlib")
    where = Path(spec.origin).parent if spec is not None and spec.origin else None
    parts = [where.joinpath("_version.py").read_bytes()
             if where is not None and where.joinpath("_version.py").is_file() else b"none"]
    config = os.environ.get("MPLCONFIGDIR") or os.path.join(
        os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config", "matplotlib")
    rc = os.environ.get("MATPLOTLIBRC")
    candidates = [Path.cwd() / "matplotlibrc", Path(config) / "matplotlibrc"]
    if rc:
        candidates += [Path(rc), Path(rc) / "matplotlibrc"]
    for path in candidates:
        parts.append(path.read_bytes() if path.is_file() else b"")
    return parts


def _fold(digest, value):
    """Feed ``value`` into ``digest`` canonically (pickle is not: the same data can pickle to
    other bytes): arrays by dtype, shape and bytes, dataclasses by their fields, dicts in their
    order (a plot's legend follows it), scalars by repr (exact for floats)."""
    import dataclasses

    import numpy as np
    if isinstance(value, np.ndarray):
        digest.update(f"a{value.dtype.str}{value.shape}".encode())
        digest.update(np.ascontiguousarray(value).tobytes())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        digest.update(f"c{type(value).__module__}.{type(value).__qualname__}".encode())
        for f in dataclasses.fields(value):
            digest.update(f.name.encode())
            _fold(digest, getattr(value, f.name))
    elif isinstance(value, dict):
        digest.update(f"d{len(value)}".encode())
        for k, v in value.items():
            _fold(digest, k)
            _fold(digest, v)
    elif isinstance(value, (list, tuple)):
        digest.update(f"l{len(value)}".encode())
        for v in value:
            _fold(digest, v)
    elif value is None or isinstance(value, (str, int, float, bool, np.generic, Path)):
        digest.update(f"s{type(value).__name__}:{value!r}|".encode())
    else:
        raise TypeError(f"no plot-cache key for a {type(value).__name__}")


def files_key(function, args, kwargs) -> str | None:
    """The cache key of a plot call: what it draws (its arguments but the folder), its code,
    matplotlib's inputs; None when an argument has no canonical form (the call is not cached).
    The same plot anywhere has the same key."""
    from .. import __version__, cache
    data = hashlib.sha256()
    try:
        _fold(data, (args, sorted(kwargs.items())))
    except TypeError:
        return None
    sources = [Path(sys.modules[function.__module__].__file__),
               Path(__file__).with_name("plotting.py")]
    return cache.key("plots", __version__, function.__module__, function.__qualname__,
                     data.hexdigest(), *[source.read_bytes() for source in sources],
                     *_matplotlib_inputs())


class Painter:
    """Run plot calls in a painter process (or here, where there is none).

    ``draw(function, *args, **kwargs)`` queues a call of a module-level function (pickled by
    name, its arguments too); ``draw_files(function, folder, *args, **kwargs)`` the same for a
    function that writes files into ``folder`` (passed as ``folder=``) and returns their names,
    through the plot cache; ``wait()`` returns when every call is done and raises the first
    failing call's exception; ``close()`` ends the process (also on leaving ``with``).
    """

    def __init__(self, parallel: bool | None = None):
        self._calls, self._answered, self._child = [], 0, None
        if not (PARALLEL if parallel is None else parallel):
            return
        root = str(Path(__file__).resolve().parents[2])    # twsbgen's folder, for -m
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
        try:
            self._child = subprocess.Popen([sys.executable, "-m", "twsbgen.reports.painter"],
                                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        except OSError:
            self._child = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def draw(self, function, *args, **kwargs):
        self._queue(function, args, kwargs, None)

    def draw_files(self, function, folder, *args, **kwargs):
        from .. import cache
        key = files_key(function, args, kwargs)
        if key is None:
            self._queue(function, args, dict(kwargs, folder=folder), None)
            return
        payload = cache.read("plots", key)
        if payload is not None:
            try:
                files = pickle.loads(payload)
                for name, data in files.items():
                    (Path(folder) / name).write_bytes(data)
                return
            except (pickle.UnpicklingError, AttributeError, TypeError, ValueError, EOFError):
                pass        # not this version's entry: draw it again
        self._queue(function, args, dict(kwargs, folder=folder), (key, Path(folder)))

    def wait(self):
        while self._child is not None and self._answered < len(self._calls):
            try:
                ok, value = _receive(self._child.stdout)
            except (EOFError, OSError, pickle.UnpicklingError):
                self._in_process()
                break
            if not ok:
                self._answered = len(self._calls)
                raise value
            self._done(value)
        self.close()

    def _queue(self, function, args, kwargs, store):
        self._calls.append((function, args, kwargs, store))
        if self._child is None:
            self._done(function(*args, **kwargs))
            return
        try:
            _send(self._child.stdin, (function, args, kwargs))
        except OSError:
            self._in_process()

    def _done(self, value):
        """The next call answered ``value``: a cached call's files go into the cache."""
        store = self._calls[self._answered][3]
        self._answered += 1
        if store is not None and value:
            from .. import cache
            key, folder = store
            cache.write("plots", key, pickle.dumps(
                {name: (folder / name).read_bytes() for name in value}, protocol=4))
            cache.prune("plots", PLOTS_KEPT)

    def _in_process(self):
        """The child is gone: the calls it did not answer run here."""
        self.close()
        while self._answered < len(self._calls):
            function, args, kwargs, _ = self._calls[self._answered]
            self._done(function(*args, **kwargs))

    def close(self):
        """End the painter process (after :meth:`wait`, or to abandon its calls)."""
        child, self._child = self._child, None
        if child is None:
            return
        child.kill()    # done, only warming up, or the command failed: nothing more is needed
        for stream in (child.stdin, child.stdout):
            try:
                stream.close()
            except OSError:
                pass
        child.wait()


def _import_matplotlib():
    """matplotlib without the docstrings of its artists' set() (built from every setter's
    docstring as each Artist class is made: 0.1 s of its 0.45 s import). Only this process
    draws with it, and nobody reads its docstrings here; the pixels are the same
    (tests/test_painter.py compares the bytes with a plot drawn in the calling process)."""
    import matplotlib.artist
    if hasattr(matplotlib.artist.Artist, "_update_set_signature_and_docstring"):
        matplotlib.artist.Artist._update_set_signature_and_docstring = classmethod(lambda cls: None)
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.figure  # noqa: F401


def _warm_up():
    """matplotlib imported and a figure like simulate's drawn into a PNG in memory: the font
    files loaded and the caches built that the first real plot would otherwise pay for."""
    import io

    from .plotting import PNG_METADATA, figure
    _import_matplotlib()
    fig = figure(7, 3.4, dpi=110)      # simulate's size and dpi (reports.simulate.PLOT_DPI)
    ax = fig.add_subplot()
    ax.plot([0, 10], [0, 1], label="ANPD")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("pitch (rad)")
    ax.set_title("warm-up", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    fig.savefig(io.BytesIO(), format="png", metadata=PNG_METADATA)


def _serve():
    import signal
    # Ctrl-C reaches the whole process group: the command reports the interrupt and ends this
    # process; a traceback from here would be a second, confusing message.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    calls, answers = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr         # a print in a plot call must not reach the answers
    _warm_up()
    while True:
        try:
            function, args, kwargs = _receive(calls)
        except EOFError:
            return
        try:
            answer = (True, function(*args, **kwargs))
        except BaseException as error:     # noqa: BLE001 (the parent raises it)
            answer = (False, error)
        try:
            _send(answers, answer)
        except (pickle.PicklingError, TypeError, AttributeError):
            _send(answers, (False, RuntimeError("".join(
                traceback.format_exception(answer[1])))))


if __name__ == "__main__":
    _serve()
