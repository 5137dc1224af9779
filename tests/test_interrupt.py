"""Ctrl-C and a SIGINT to the process alone stop a run during CasADi's compile step: one line,
exit 130, nothing written, no compiler left running (issue 15, item 7)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import EXAMPLES, ROOT, require_tool


def _descendants(pid):
    """The pids below ``pid`` (from /proc: Linux)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                children = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            out += children
            todo += children
    return out


def _command(pid):
    """The command name of a live process ("" when gone or a zombie)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return ""
    name, state = stat[stat.index("(") + 1:stat.rindex(")")], stat[stat.rindex(")") + 2]
    return "" if state == "Z" else name


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
@pytest.mark.parametrize("whom", ["process", "group", "sigterm"])
def test_sigint_during_the_compile_step_exits_130_with_one_line(tmp_path, whom):
    """... and a SIGTERM there exits 143 with its own line (issue 28 item 4)."""
    require_tool("gcc")
    out = tmp_path / "tuned"
    run = subprocess.Popen(
        [sys.executable, "-m", "twsbgen", "tune", str(EXAMPLES / "paper_sim.toml"), "--controller",
         str(EXAMPLES / "anpd_gains.toml"), "--generations", "2", "--population", "4",
         "--no-progress", "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # a cache of its own: with the session's, a function an earlier test compiled is a hit
        # and there is no compile step to interrupt
        env=dict(os.environ, TWSBGEN_CACHE_DIR=str(tmp_path / "cache")),
        start_new_session=True)         # its own group: "group" is what Ctrl-C in a terminal does
    deadline = time.monotonic() + 300
    compilers = []
    while time.monotonic() < deadline and run.poll() is None and not compilers:
        compilers = [p for p in _descendants(run.pid) if _command(p) == "gcc"]
        time.sleep(0.05)
    time.sleep(0.3)                     # into cc1's work
    compilers += _descendants(compilers[0]) if compilers else []
    assert compilers, "the compile step never started"
    if whom == "process":
        os.kill(run.pid, signal.SIGINT)
    elif whom == "sigterm":
        os.kill(run.pid, signal.SIGTERM)
    else:
        os.killpg(run.pid, signal.SIGINT)
    _ends_interrupted(run, out, lambda: compilers + _descendants(compilers[0]),
                      *((143, "twsbgen: terminated (SIGTERM)") if whom == "sigterm" else ()))


def _ends_interrupted(run, out, processes, status=130, line="twsbgen: interrupted"):
    """``run`` exits ``status`` with one ``line``, leaves no ``out`` and none of ``processes()``
    alive."""
    stdout, stderr = run.communicate(timeout=60)
    assert run.returncode == status, stderr
    assert stderr.strip().splitlines() == [line], stderr
    assert not out.exists()
    time.sleep(0.2)
    assert not [p for p in processes() if _command(p)]


# A KeyboardInterrupt that passes through a string exec (a dataclass built by a lazy import) sets
# CPython's "unhandled KeyboardInterrupt" flag even when caught; under `python -m` the process then
# died by SIGINT (-2) instead of exiting 130. This is how the robustness Ctrl-C test flaked when
# the interrupt landed while the report's imports ran.
LANDS_IN_EXEC = """
import sys
from twsbgen import cli, spec
from twsbgen.commands import robustness

def interrupt(*args, **kwargs):
    exec("raise KeyboardInterrupt", {})

spec.load_robot = robustness._run = interrupt
cli.main(sys.argv[1:])
"""


@pytest.mark.parametrize("command", [["derive", EXAMPLES / "paper_sim.toml"],  # cli.main's handler
                                     ["robustness", "--resume", "."]])       # the command's own
def test_an_interrupt_inside_a_string_exec_still_exits_130(tmp_path, command):
    (tmp_path / "lands_in_exec.py").write_text(LANDS_IN_EXEC)
    run = subprocess.run([sys.executable, "-m", "lands_in_exec", *map(str, command)], cwd=tmp_path,
                         env=dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{ROOT}"),
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 130, run.stderr
    assert run.stderr.strip().splitlines() == ["twsbgen: interrupted"]


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_ctrl_c_during_simulate_ends_the_painter_too_with_one_line(tmp_path):
    """Ctrl-C during simulate: the command says one line and exits 130, and the painter (in a
    session of its own, which the terminal's Ctrl-C does not reach) is gone with it."""
    out = tmp_path / "simulated"
    run = subprocess.Popen(
        [sys.executable, "-m", "twsbgen", "simulate", str(EXAMPLES / "paper_sim.toml"),
         "--controller", str(EXAMPLES / "anpd_gains.toml"), "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, TWSBGEN_CACHE_DIR=str(tmp_path / "cache")),   # derives: seconds
        start_new_session=True)
    deadline = time.monotonic() + 120
    painters = []
    while time.monotonic() < deadline and run.poll() is None and not painters:
        painters = [p for p in _descendants(run.pid) if _command(p).startswith("python")]
        time.sleep(0.05)
    assert painters, "the painter never started"
    time.sleep(1.0)                     # into its warm-up, and the command into derive
    os.killpg(run.pid, signal.SIGINT)
    _ends_interrupted(run, out, lambda: painters)
