"""Plots drawn in a second process that imports matplotlib while the command goes on.

A command's plots first pay matplotlib's import and its first drawing (fonts, caches): about
half a second before a line is drawn. :class:`Painter`, made at the command's start, starts
``python -m twsbgen.reports.painter``, which does that work on another core while the command
loads the model and simulates; :meth:`Painter.draw` then hands it the plot calls.

A child process of its own (not multiprocessing): multiprocessing's spawn would run the
caller's ``__main__`` again in the child (a script without a ``__main__`` guard would start
over), and fork copies a threaded caller's locks. The protocol: the parent writes pickled
``(function, args, kwargs)`` to the child's stdin (length-prefixed), the child answers each,
in order, with a pickled ``(ok, value or exception)`` on its stdout; EOF ends it. On Linux the
child draws each call in a process forked from it once matplotlib is warm (WORKERS at once),
so a command's PNGs are drawn side by side on the cores the command no longer needs. Where the
child cannot be started or dies, the calls run in the calling process.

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
import signal
import subprocess
import sys
import traceback
from pathlib import Path

__all__ = ["Painter", "PARALLEL", "files_key"]

#: Painter's default: draw in a painter process. False draws in the calling process (a test
#: that inspects the figures in-process sets it).
PARALLEL = True

#: Plot calls the painter draws at once (on Linux: each in a process forked from it). At least
#: simulate's three PNGs: on two cores, three at once end sooner than two and then one.
WORKERS = max(3, os.cpu_count() or 1)

#: The plot cache keeps this many calls' files (about 150 kB each for simulate's PNGs).
PLOTS_KEPT = 200


def _frame(data: bytes) -> bytes:
    return len(data).to_bytes(8, "little") + data


def _send(stream, value):
    stream.write(_frame(pickle.dumps(value, protocol=4)))
    stream.flush()


def _read(stream, size):
    """``size`` bytes from ``stream`` (an unbuffered one may return fewer per read)."""
    data = b""
    while len(data) < size:
        chunk = stream.read(size - len(data))
        if not chunk:
            raise EOFError("the painter process ended")
        data += chunk
    return data


def _receive(stream):
    return pickle.loads(_read(stream, int.from_bytes(_read(stream, 8), "little")))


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
    from .. import cache
    from ..version import __version__
    data = hashlib.sha256()
    try:
        _fold(data, (args, sorted(kwargs.items())))
    except TypeError:
        return None
    return cache.key("plots", __version__, function.__module__, function.__qualname__,
                     data.hexdigest(),
                     *cache.sources(function.__module__, "twsbgen.reports.plotting"),
                     *_matplotlib_inputs())


class Painter:
    """Run plot calls in a painter process (or here, where there is none).

    ``draw(function, *args, **kwargs)`` queues a call of a module-level function (pickled by
    name, its arguments too); ``draw_files(function, folder, *args, **kwargs)`` the same for a
    function that writes files into ``folder`` (passed as ``folder=``) and returns their names,
    through the plot cache; ``wait()`` returns when every call is done (the plot cache trimmed
    to PLOTS_KEPT entries) and raises the first failing call's exception; ``close()`` ends the
    process (also on leaving ``with``).
    """

    def __init__(self, parallel: bool | None = None):
        self._calls, self._answered, self._child, self._stored = [], 0, None, False
        if not (PARALLEL if parallel is None else parallel):
            return
        root = str(Path(__file__).resolve().parents[2])    # twsbgen's folder, for -m
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [root] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]),
            # single-threaded, so that it may fork its workers (numpy's BLAS starts no threads)
            OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        try:
            # a session of its own: close() ends it and its workers together
            self._child = subprocess.Popen([sys.executable, "-m", "twsbgen.reports.painter"],
                                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                           start_new_session=True)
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
        files = cache.read_value("plots", key)
        if isinstance(files, dict) and all(isinstance(name, str) and name not in ("", ".", "..")
                                           and Path(name).name == name and isinstance(data, bytes)
                                           for name, data in files.items()):
            # (else missing, or not PNGs under plain file names in ``folder``: draw it)
            for name, data in files.items():
                (Path(folder) / name).write_bytes(data)
            return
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
        if self._stored:    # once for all this painter's entries (simulate stores one per PNG)
            from .. import cache
            cache.prune("plots", PLOTS_KEPT)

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
            cache.write_value("plots", key, {name: (folder / name).read_bytes() for name in value})
            self._stored = True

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
        # done, only warming up, or the command failed: nothing more is needed
        if hasattr(os, "killpg"):
            try:
                os.killpg(child.pid, signal.SIGKILL)   # the painter and any worker it forked
            except (ProcessLookupError, PermissionError):
                pass
        else:
            child.kill()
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
    """matplotlib imported and simulate's control plot (its busiest: two commands, the limit
    lines, a legend) drawn for a short run into a PNG in memory: the modules imported, the
    font files loaded and the caches built that the first real plot would otherwise pay for
    (the painter's workers, forked after this, share them)."""
    import io

    import numpy as np

    from ..result import Result
    from .plotting import save
    from .simulate import PLOT_DPI, plot_figure
    _import_matplotlib()
    t = np.linspace(0, 10, 5)
    run = Result(t=t, x=0 * t, x_ref=0.1 * t, pitch=0.01 * t, pitch_ref=0 * t,
                 torque_left=0.1 * t, torque_right=-0.1 * t, disturbance=0 * t,
                 fallen=np.zeros(t.size, bool), period=2.5, fall_limit=0.8, law="anpd",
                 command_limit=1.0)
    save(plot_figure({"anpd": run}, "control.png", "warm-up"), io.BytesIO(), dpi=PLOT_DPI,
         tight=True)


def _answer(function, args, kwargs) -> bytes:
    """A call run here, answered as the parent reads it: (True, value) or (False, exception),
    pickled (an exception that does not pickle becomes a RuntimeError with its traceback)."""
    try:
        answer = (True, function(*args, **kwargs))
    except BaseException as error:     # noqa: BLE001 (the parent raises it)
        answer = (False, error)
    try:
        return pickle.dumps(answer, protocol=4)
    except (pickle.PicklingError, TypeError, AttributeError):
        text = ("".join(traceback.format_exception(answer[1])) if not answer[0]
                else f"the plot call's result does not pickle: {answer[1]!r}")
        return pickle.dumps((False, RuntimeError(text)), protocol=4)


def _can_fork():
    """Forking is safe here: Linux, and this process has a single thread (the painter starts
    with BLAS and OpenMP on one thread, so numpy starts none)."""
    try:
        return (sys.platform.startswith("linux") and hasattr(os, "fork")
                and len(os.listdir("/proc/self/task")) == 1)
    except OSError:         # no /proc: the threads cannot be counted
        return False


def _fork(call, answers_fd):
    """``call`` run in a process forked from this one (matplotlib already imported and warmed
    up, shared copy-on-write); returns (pid, the pipe its answer comes on)."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:    # the worker: answer on the pipe and leave without this process's exit
        try:
            os.close(read)
            os.close(answers_fd)
            data = _answer(*call)
            with open(write, "wb") as out:
                out.write(data)
        finally:
            sys.stderr.flush()
            os._exit(0)
    os.close(write)
    return pid, read


def _read_until_eof(fd):
    chunks = []
    while chunk := os.read(fd, 1 << 16):
        chunks.append(chunk)
    return b"".join(chunks)


def _serve():
    """The painter: warm up, then answer each call in order; on Linux each call is drawn in a
    process forked from this one, up to WORKERS at once, so a command's PNGs are drawn side by
    side on the free cores."""
    import select
    from collections import deque
    # The command reports an interrupt and ends this process (a terminal's Ctrl-C does not
    # reach its session); a SIGINT sent here must not add a second, confusing traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The answers go on a copy of stdout; fd 1 becomes stderr, so that a print in a plot call
    # (Python's or C's) cannot reach them.
    answers_fd = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    answers = os.fdopen(answers_fd, "wb")
    calls = os.fdopen(0, "rb", buffering=0)   # unbuffered: select sees every waiting byte
    _warm_up()
    fork = _can_fork()
    pending = deque()       # (pid, pipe, call) of the forked calls, oldest first
    reading = True

    def reply(data):
        try:
            answers.write(_frame(data))
            answers.flush()
        except BrokenPipeError:     # the command is gone (killed): nobody waits for answers
            os._exit(0)

    while reading or pending:
        wanted = [pending[0][1]] if pending else []
        if reading and len(pending) < WORKERS:
            wanted.append(0)
        ready, _, _ = select.select(wanted, [], []) if fork else ([0], [], [])
        if pending and pending[0][1] in ready:
            pid, pipe, call = pending.popleft()
            data = _read_until_eof(pipe)
            os.close(pipe)
            os.waitpid(pid, 0)
            reply(data or _answer(*call))   # a worker that died: answered here
            continue
        try:
            call = _receive(calls)
        except EOFError:
            reading = False
            continue
        if fork:
            pending.append((*_fork(call, answers_fd), call))
        else:
            reply(_answer(*call))


if __name__ == "__main__":
    _serve()
