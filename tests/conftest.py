"""Shared fixtures. Tools a test needs may be missing on a user's machine (the test then skips
with the reason), but in CI (CI=true) a missing tool is a failure."""

import atexit
import os
import shutil
import signal
import tempfile
from functools import lru_cache
from pathlib import Path

import pytest

import twsbgen  # noqa: F401  (first: it sets OpenBLAS to one thread before numpy loads)
from harness import MAKE_ENVIRONMENT

# The on-disk caches (twsbgen.cache) of a test session live in a folder of its own, removed at
# the end: tests never read a user's entries nor leave any behind.
if "TWSBGEN_CACHE_DIR" not in os.environ:
    os.environ["TWSBGEN_CACHE_DIR"] = tempfile.mkdtemp(prefix="twsbgen-test-cache-")
    atexit.register(shutil.rmtree, os.environ["TWSBGEN_CACHE_DIR"], True)

# An enclosing make (`make -C DIR test`) leaves MAKEFLAGS with its -w in the environment: every
# make a test runs, run_command's or a plain subprocess.run, would then print "make[1]: Entering
# directory" into the output the test parses (`make size`, the replay's lines) and join the
# outer jobserver. The session's processes start without them.
for _name in MAKE_ENVIRONMENT:
    os.environ.pop(_name, None)

# A suite started in the background (`make test &` in a non-interactive shell, some CI runners)
# inherits SIGINT ignored, and so would every command a test starts and then interrupts: Python
# keeps an inherited SIG_IGN, so those commands never saw the Ctrl-C (the interrupt tests failed
# or skipped). In a terminal the default holds; the tests of Ctrl-C need it too.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
# Every robot description under examples/ (a robot file has [coordinates]; the others are
# controllers, boards and campaigns): tests of "every example robot" read this, never a list.
EXAMPLE_ROBOTS = tuple(p.stem for p in sorted(EXAMPLES.glob("*.toml"))
                       if "\n[coordinates]" in "\n" + p.read_text())


@pytest.fixture(autouse=True)
def _signal_handlers():
    """Each test gets SIGINT and SIGTERM as the session had them and leaves them so: a command
    run in-process that ends in errors.interrupted ignores SIGINT from then on (a second Ctrl-C
    while it exits), and every later test's commands would inherit that, deaf to Ctrl-C."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, handler in saved.items():
        if signal.getsignal(s) is not handler:
            signal.signal(s, handler)


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    """A cache folder of the test's own (twsbgen.cache), enabled whatever the environment says."""
    from twsbgen import cache
    monkeypatch.setenv("TWSBGEN_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("TWSBGEN_NO_CACHE", raising=False)
    cache.set_enabled(None)
    yield tmp_path / "cache"
    cache.set_enabled(None)


# Tools of the emulated targets: a test that needs one must carry its marker (pyproject.toml),
# so that `-m "not qemu"` or `-m "not avr"` selects what runs without them.
TOOL_MARKERS = {"arm-none-eabi-": "qemu", "qemu-system-arm": "qemu",
                "avr-": "avr", "simavr": "avr", "libsimavr": "avr"}
_running = {}


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    # require_tool is called from tests and their fixtures: it checks the marker of this item
    _running["item"] = item


def _check_marker(name):
    item = _running.get("item")
    for prefix, marker in TOOL_MARKERS.items():
        if name.startswith(prefix) and item is not None and item.get_closest_marker(marker) is None:
            pytest.fail(f"{item.nodeid} needs {name}: mark it @pytest.mark.{marker}")


def _missing(message):
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(message)
    pytest.skip(message)


def require_tool(name):
    """The path of command ``name``; skip (fail in CI) when it is not installed. A test that
    needs an ARM or QEMU tool fails unless it is marked qemu, an AVR or simavr tool unless it
    is marked avr: markers are read at collection time, so the check cannot be left to this
    call."""
    _check_marker(name)
    path = shutil.which(name)
    if path is None:
        _missing(f"{name} is not installed (apt-get install the packages listed in .ci/run)")
    return path


def require_file(path, name):
    """``path`` (a library's header, say); skip (fail in CI) when it is missing, as
    require_tool does for a command. ``name``: what it is part of ("libsimavr"), for the marker
    check and the message."""
    _check_marker(name)
    if not Path(path).exists():
        _missing(f"{path} ({name}) is missing (apt-get install the packages listed in .ci/run)")
    return Path(path)


@lru_cache(maxsize=None)
def _model(name):
    from twsbgen.model import derive
    from twsbgen.spec import load_robot
    return derive(load_robot(EXAMPLES / f"{name}.toml"))


@pytest.fixture(scope="session")
def paper_model():
    return _model("paper_sim")


@pytest.fixture(scope="session")
def reaction_model():
    return _model("reaction_torque")


@pytest.fixture(scope="session")
def model_of():
    return _model


@pytest.fixture(scope="session")
def firmware_work(tmp_path_factory):
    """firmware_work(*names): a ``work`` folder for pil.run_pil, one per name in this test
    process (name it for the firmware: its robot, gains and board), so the runs of one firmware
    build it once. run_pil writes and builds afresh (make -B) wherever the files differ, so a
    name shared by two firmwares costs a build, never a wrong one."""
    base = tmp_path_factory.mktemp("firmware")
    return lambda *names: base / "-".join(names)


@pytest.fixture
def run_cli(capsys):
    """Run `twsbgen ARGS...` in-process: returns (exit status, stdout, stderr)."""
    from twsbgen.cli import main

    def run(*args):
        try:
            main([str(a) for a in args])
            status = 0
        except SystemExit as exc:
            status = exc.code if isinstance(exc.code, int) else 1
        captured = capsys.readouterr()
        return status, captured.out, captured.err
    return run


def python_calls(function, *args):
    """(function(*args), the number of Python function calls it made), SymPy's cache cleared
    first. A count of the work done: unlike a wall time, a loaded machine does not change it."""
    import sys

    from sympy.core.cache import clear_cache
    clear_cache()
    calls = 0

    def count(frame, event, arg):
        nonlocal calls
        calls += event == "call"
    sys.setprofile(count)
    try:
        result = function(*args)
    finally:
        sys.setprofile(None)
    return result, calls


def assert_user_error(status, stderr, path, key, problem, out):
    """Exit 2, one line `path: key: problem` on stderr, no traceback, nothing written to ``out``."""
    assert status == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert str(path) in lines[0] and problem in lines[0], lines[0]
    if key:
        assert f"{path}: {key}: " in lines[0], lines[0]
    assert "Traceback" not in stderr
    assert not out.exists() or not any(out.iterdir())


def tune_result(controller):
    """A TuneResult holding ``controller`` as its best gains (for tests of the gains writer)."""
    from twsbgen.tune import GAConfig, TuneResult
    return TuneResult(controller=controller, config=GAConfig(), gains=controller.gains,
                      initial_gains=controller.gains, best_objective=1.0, initial_objective=2.0,
                      history=[], generations=0, evaluations=0, wall_seconds=0,
                      simulation_seconds=0, ga_seconds=0, setup_seconds=0, interrupted=False,
                      evaluator_name="CaseEvaluator")


def write_campaign(folder, text, name="campaign.toml"):
    """Write ``text`` as folder/name (a campaign file by default); returns the path."""
    path = folder / name
    path.write_text(text)
    return path


def interrupt_at(n):
    """A campaign executor that runs chunks in-process and raises KeyboardInterrupt (a Ctrl-C)
    at the n-th submit."""
    from twsbgen.robustness import InlineExecutor

    class InterruptAt(InlineExecutor):
        def __init__(self):
            self.calls = 0

        def submit(self, fn, /, *args, **kwargs):
            self.calls += 1
            if self.calls == n:
                raise KeyboardInterrupt
            return super().submit(fn, *args, **kwargs)
    return InterruptAt()
