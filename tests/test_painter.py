"""The painter (twsbgen.reports.painter): plots drawn in a second process while a command goes
on, the same plot never drawn twice (the plot cache), and the calling process as the fallback."""

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twsbgen import cache
from twsbgen.reports import painter
from twsbgen.reports.simulate import plot_files, plot_runs
from twsbgen.result import Result

ROOT = Path(__file__).resolve().parents[1]
PNGS = ("angle.png", "control.png", "position.png")


def a_run(scale=1.0):
    t = np.arange(0, 2, 0.01)
    return Result(t=t, x=0.1 * scale * np.sin(t), x_ref=0.1 * t, pitch=0.02 * scale * np.cos(3 * t),
                  pitch_ref=0 * t, torque_left=0.3 * np.sin(2 * t), torque_right=0.2 * np.sin(2 * t),
                  disturbance=0 * t, fallen=np.zeros(t.size, bool), period=0.01, fall_limit=0.8,
                  law="anpd", command_limit=1.0)


def written(folder):
    return {name: (folder / name).read_bytes() for name in PNGS}


@pytest.mark.slow
def test_the_painter_process_draws_what_the_calling_process_draws(tmp_path):
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir(), there.mkdir()
    plot_runs({"anpd": a_run()}, here, title="a run")
    with painter.Painter(parallel=True) as p:
        assert p._child is not None
        p.draw(plot_runs, {"anpd": a_run()}, there, title="a run")
        p.wait()
    assert written(here) == written(there)


@pytest.mark.slow
def test_a_plot_is_drawn_once_then_comes_from_the_cache_without_matplotlib(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir(), second.mkdir()
    run = a_run(scale=1.2345)           # a plot no other test draws
    with painter.Painter() as p:
        p.draw_files(plot_runs, first, {"anpd": run}, title="cached")
        p.wait()
    (tmp_path / "run.pkl").write_bytes(pickle.dumps(run))
    script = f"""
import pickle, sys
from pathlib import Path
from twsbgen.reports.painter import Painter
from twsbgen.reports.simulate import plot_runs
run = pickle.loads(Path({str(tmp_path / 'run.pkl')!r}).read_bytes())
with Painter(parallel=False) as p:
    p.draw_files(plot_runs, Path({str(second)!r}), {{"anpd": run}}, title="cached")
    p.wait()
print("matplotlib" in sys.modules)
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), check=True).stdout
    assert out.strip() == "False"           # the cache hit never imported matplotlib
    assert written(second) == written(first)


def test_the_key_is_what_the_plot_shows_not_where_it_goes(tmp_path, monkeypatch):
    runs = {"anpd": a_run()}
    key = painter.files_key(plot_runs, (runs,), {"title": "t"})
    assert painter.files_key(plot_runs, ({"anpd": a_run()},), {"title": "t"}) == key
    assert painter.files_key(plot_runs, (runs,), {"title": "u"}) != key
    assert painter.files_key(plot_runs, ({"anpd": a_run(scale=1 + 1e-15)},), {"title": "t"}) != key
    monkeypatch.chdir(tmp_path)
    (tmp_path / "matplotlibrc").write_text("lines.linewidth: 3\n")    # matplotlib reads it
    assert painter.files_key(plot_runs, (runs,), {"title": "t"}) != key


calls = []


def draw_here(function, folder, *args):
    """``function``'s files in ``folder`` through the plot cache, drawn in this process."""
    with painter.Painter(parallel=False) as p:
        p.draw_files(function, folder, *args)
        p.wait()


def write_one(text, folder):
    calls.append(text)
    (folder / "one.txt").write_text(text)
    return ["one.txt"]


def test_a_corrupt_cache_entry_is_drawn_again(tmp_path, cache_dir):
    # its own cache: make test-fast keeps one between sessions, which may hold the entry
    calls.clear()
    for attempt in range(3):
        folder = tmp_path / str(attempt)
        folder.mkdir()
        draw_here(write_one, folder, f"text {tmp_path.name}")
        assert (folder / "one.txt").read_text() == f"text {tmp_path.name}"
        if attempt == 1:    # the second came from the cache; now spoil the entry
            entry = cache.directory("plots") / painter.files_key(write_one, (f"text {tmp_path.name}",), {})
            entry.write_bytes(entry.read_bytes()[:-3] + b"xyz")
    assert len(calls) == 2


@pytest.mark.slow
def test_a_failing_plot_call_raises_in_the_caller(tmp_path):
    with painter.Painter(parallel=True) as p:
        p.draw(plot_runs, {"anpd": a_run()}, tmp_path / "no" / "such" / "folder", title="x")
        with pytest.raises(FileNotFoundError):
            p.wait()


@pytest.mark.parametrize("executable", ["/nonexistent/python", "/bin/false"])
def test_without_a_painter_process_the_calling_process_draws(tmp_path, monkeypatch, executable):
    """No process can be started, or it ends at once: the plots are still written."""
    monkeypatch.setattr(sys, "executable", executable)
    with painter.Painter(parallel=True) as p:
        p.draw(plot_runs, {"anpd": a_run()}, tmp_path, title="fallback")
        p.wait()
    assert all((tmp_path / name).stat().st_size > 0 for name in PNGS)


@pytest.mark.slow
def test_a_script_without_a_main_guard_runs_once(tmp_path):
    """The painter is its own process (not multiprocessing's spawn, which would run the
    caller's __main__ again): an unguarded script calling the CLI runs once."""
    script = tmp_path / "script.py"
    script.write_text(f"""print("started")
from twsbgen.cli import main
main(["simulate", {str(ROOT / 'examples' / 'paper_sim.toml')!r}, "--controller",
      {str(ROOT / 'examples' / 'anpd_gains.toml')!r}, "--duration", "1", "--out", {str(tmp_path / 'out')!r}])
""")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("started") == 1
    assert all((tmp_path / "out" / name).stat().st_size > 0 for name in PNGS)


# Calls the painter runs in its workers (this module is on its path: tests_on_painter_path).

def timed(seconds, index):
    """Who ran the call, when it started and ended (time.monotonic is the same clock in every
    process of the machine)."""
    import time
    start = time.monotonic()
    time.sleep(seconds)
    return index, os.getpid(), start, time.monotonic()


def dies_in_the_first_process(flag):
    """Ends its process the first time it is called (as a killed worker would), answers the
    second time."""
    if not Path(flag).exists():
        Path(flag).write_text("died once")
        os._exit(1)
    return "answered", os.getpid()


@pytest.fixture
def tests_on_painter_path(monkeypatch):
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the painter forks on Linux")
def test_calls_are_drawn_side_by_side_in_workers_and_answered_in_order(tests_on_painter_path):
    with painter.Painter(parallel=True) as p:
        child = p._child
        for index, seconds in enumerate([1.0, 0.1, 0.1]):     # the first ends last
            p.draw(timed, seconds, index)
        answers = [painter._receive(child.stdout) for _ in range(3)]
    assert all(ok for ok, _ in answers)
    runs = [value for _, value in answers]
    assert [index for index, *_ in runs] == [0, 1, 2]              # in the order of the calls
    pids = {pid for _, pid, _, _ in runs}
    assert len(pids) == 3 and child.pid not in pids                # each in a worker of its own
    (_, _, start0, end0), (_, _, start1, _), _ = runs
    assert start1 < end0                                           # the second did not wait


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the painter forks on Linux")
def test_a_worker_that_dies_has_its_call_answered_by_the_painter(tests_on_painter_path, tmp_path):
    with painter.Painter(parallel=True) as p:
        p.draw(dies_in_the_first_process, str(tmp_path / "flag"))
        ok, (what, pid) = painter._receive(p._child.stdout)
        assert ok and what == "answered" and pid == p._child.pid


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_closing_the_painter_ends_its_workers(tests_on_painter_path):
    import time

    from test_interrupt import _command, _descendants
    with painter.Painter(parallel=True) as p:
        for index in range(2):
            p.draw(timed, 60.0, index)
        deadline, workers = time.monotonic() + 60, []
        while time.monotonic() < deadline and len(workers) < 2:
            workers = _descendants(p._child.pid)
            time.sleep(0.05)
        assert len(workers) == 2, "the workers never started"
    time.sleep(0.2)
    assert not [pid for pid in workers if _command(pid)]


def test_a_painter_whose_command_is_gone_ends_quietly():
    """The command killed (its end of the answers closed): the painter ends without a
    traceback on the terminal they share."""
    child = subprocess.Popen([sys.executable, "-m", "twsbgen.reports.painter"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             env=dict(os.environ, PYTHONPATH=str(ROOT)))
    child.stdout.close()                        # nobody reads the answers any more
    painter._send(child.stdin, (len, ((),), {}))
    child.stdin.close()
    errors = child.stderr.read()
    child.wait(timeout=120)
    assert child.returncode == 0 and b"Traceback" not in errors, errors.decode()


def test_plot_runs_draws_the_files_asked_for_as_all_of_them_would(tmp_path):
    every, one = tmp_path / "every", tmp_path / "one"
    every.mkdir(), one.mkdir()
    runs = {"anpd": a_run()}
    assert sorted(plot_runs(runs, every, title="t")) == sorted(plot_files(runs)) == list(PNGS)
    assert plot_runs(runs, one, title="t", files=("angle.png",)) == ["angle.png"]
    assert [f.name for f in one.iterdir()] == ["angle.png"]
    assert (one / "angle.png").read_bytes() == (every / "angle.png").read_bytes()
    with pytest.raises(ValueError, match="disturbance.png"):     # a run without a disturbance
        plot_runs(runs, one, files=("disturbance.png",))


def test_the_plot_cache_keeps_only_the_newest_calls(tmp_path, monkeypatch):
    monkeypatch.setenv("TWSBGEN_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(painter, "PLOTS_KEPT", 3)
    for n in range(5):
        folder = tmp_path / str(n)
        folder.mkdir()
        draw_here(write_one, folder, f"text {n}")
    assert len(list(cache.directory("plots").iterdir())) == 3


@pytest.mark.slow
def test_the_painter_process_ignores_ctrl_c_the_command_reports_it(tmp_path):
    """A SIGINT sent to the painter (a terminal's Ctrl-C does not reach its session) leaves it
    quiet: a traceback from it would follow the command's one line; the command ends it."""
    import signal
    import time
    with painter.Painter(parallel=True) as p:
        child = p._child
        p.draw(plot_runs, {"anpd": a_run()}, tmp_path, title="before")
        ok, names = painter._receive(child.stdout)      # answered: its handler is in place
        assert ok and sorted(names) == list(PNGS)
        os.kill(child.pid, signal.SIGINT)
        time.sleep(0.3)
        assert child.poll() is None
