"""Issue 14, item 2: the on-disk caches (twsbgen.cache). A cache hit returns a model equal to a
fresh derivation; a corrupted or truncated entry is rebuilt, never trusted; two processes
writing the same entry leave a valid one; --no-cache neither reads nor writes; compiled CasADi
functions come back from disk and compile in a private folder that leaves nothing behind."""

import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from conftest import EXAMPLES, ROOT
from twsbgen import cache
from twsbgen.model import derive
from twsbgen.numeric import jit
from twsbgen.spec import load_robot


def _entries(folder, kind):
    path = folder / kind
    return sorted(p for p in path.iterdir() if not p.name.startswith(".")) if path.exists() else []


def _same_model(a, b):
    for name in ("mass_matrix", "coriolis_matrix", "gravity_vector", "generalized_forces",
                 "input_matrix", "disturbance_forces", "disturbance_matrix"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.shape == y.shape and (x - y).applyfunc(sp.expand) == sp.zeros(*x.shape), name
    assert [(c.name, c.holds, c.detail) for c in a.checks] == \
        [(c.name, c.holds, c.detail) for c in b.checks]


@pytest.mark.slow
def test_a_cache_hit_equals_a_fresh_derivation(cache_dir):
    spec = load_robot(EXAMPLES / "paper_sim.toml")
    cache.set_enabled(False)
    fresh = derive(spec)
    assert _entries(cache_dir, "models") == []            # disabled: nothing written
    cache.set_enabled(None)
    first = derive(spec)
    [entry] = _entries(cache_dir, "models")
    hit = derive(spec)
    _same_model(hit, fresh)
    _same_model(first, fresh)
    assert hit.spec is spec                                # the caller's spec, its path
    assert hit.mass_matrix.free_symbols <= set(spec.symbols.values()) | set(spec.q)
    # The hit did not derive: an entry holding a different (valid) payload is what it returns.
    assert _entries(cache_dir, "models") == [entry]


@pytest.mark.slow
def test_a_different_description_gets_its_own_entry(cache_dir, tmp_path):
    text = (EXAMPLES / "paper_sim.toml").read_text()
    derive(load_robot(EXAMPLES / "paper_sim.toml"))
    changed = tmp_path / "heavier.toml"
    changed.write_text(text.replace("value = 0.3", "value = 0.31", 1))
    assert changed.read_text() != text
    derive(load_robot(changed))
    assert len(_entries(cache_dir, "models")) == 2


@pytest.mark.slow
@pytest.mark.parametrize("damage", ["flip", "truncate", "empty", "garbage"])
def test_a_corrupted_entry_is_rebuilt(cache_dir, damage):
    spec = load_robot(EXAMPLES / "paper_sim.toml")
    fresh = derive(spec)
    [entry] = _entries(cache_dir, "models")
    data = entry.read_bytes()
    if damage == "flip":
        middle = len(data) // 2 + 40
        data = data[:middle] + bytes([data[middle] ^ 0x55]) + data[middle + 1:]
    elif damage == "truncate":
        data = data[:len(data) - 100]
    elif damage == "empty":
        data = b""
    else:
        data = cache.MAGIC + b"0" * 64 + b"\nnot a value"
    entry.write_bytes(data)
    assert cache.read("models", entry.name) is None        # never trusted
    rebuilt = derive(spec)
    _same_model(rebuilt, fresh)
    assert cache.read("models", entry.name) is not None    # written again, whole


WRITER = """
import sys
from twsbgen import cache
payload = bytes(range(256)) * 4000 + sys.argv[1].encode()
for _ in range(40):
    cache.write("race", "entry", payload)
"""


def test_two_processes_writing_one_entry_leave_a_valid_one(cache_dir):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, tag], env=env)
             for tag in ("a", "b")]
    # Read while they write: every read is a whole entry of one writer, or nothing yet.
    seen = set()
    while any(p.poll() is None for p in procs):
        payload = cache.read("race", "entry")
        if payload is not None:
            assert payload[:-1] == bytes(range(256)) * 4000
            seen.add(payload[-1:])
    assert all(p.wait() == 0 for p in procs)
    final = cache.read("race", "entry")
    assert final is not None and final[-1:] in (b"a", b"b")
    assert [p.name for p in (cache_dir / "race").iterdir()] == ["entry"]   # no temporaries left


@pytest.mark.slow
def test_no_cache_flag_neither_reads_nor_writes(cache_dir, run_cli, tmp_path):
    status, out, err = run_cli("--no-cache", "derive", EXAMPLES / "paper_sim.toml",
                               "--out", tmp_path / "out")
    assert status == 0, err
    assert _entries(cache_dir, "models") == []
    cache.set_enabled(None)
    status, out, err = run_cli("derive", EXAMPLES / "paper_sim.toml", "--out", tmp_path / "out2")
    assert status == 0, err
    assert len(_entries(cache_dir, "models")) == 1


@pytest.mark.slow
def test_compiled_functions_come_back_from_disk_and_leave_no_files(cache_dir, tmp_path,
                                                                 monkeypatch):
    monkeypatch.chdir(tmp_path)
    x = ca.SX.sym("x", 3)
    f = ca.Function("twsb_cache_probe", [x], [ca.sin(x) * x[0] + 0.125])
    compiled = jit(f)
    [entry] = _entries(cache_dir, "functions")
    value = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(np.asarray(compiled(value)).ravel(),
                               np.asarray(f(value)).ravel(), rtol=1e-15)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache"]   # no jit_tmp*.c, no .so
    # Another process loads the entry instead of compiling (the per-process memo is empty there).
    probe = ("import casadi as ca, numpy as np, twsbgen.numeric as n\n"
             "n._compile = None\n"    # compiling would fail: the entry must be used
             "x = ca.SX.sym('x', 3)\n"
             "f = ca.Function('twsb_cache_probe', [x], [ca.sin(x) * x[0] + 0.125])\n"
             "print(float(n.jit(f)(np.array([0.3, -1.2, 2.0]))[1]))\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert float(out.stdout) == pytest.approx(float(np.sin(-1.2) * 0.3 + 0.125), rel=1e-15)
    # A corrupted library entry is compiled again, not loaded.
    entry.write_bytes(entry.read_bytes()[:500])
    out = subprocess.run([sys.executable, "-c", probe.replace("n._compile = None\n", "")],
                         env=env, capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert cache.read("functions", entry.name) is not None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache"]


def test_sources_read_a_modules_code_without_importing_it():
    """A key's code part (cache.sources) names a module that imports SymPy without importing
    it: the cached path of a second simulate keys on controllers.py and model.py."""
    script = ("import sys; from pathlib import Path; from twsbgen import cache; "
              "import twsbgen.units as units; "
              "code = cache.sources('twsbgen.controllers', 'twsbgen.units'); "
              "assert code[0] == (Path(units.__file__).parent / 'controllers.py').read_bytes(); "
              "assert code[1] == Path(units.__file__).read_bytes(); "
              "assert 'twsbgen.controllers' not in sys.modules and 'sympy' not in sys.modules")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr


def test_cache_keys_name_the_modules_that_hold_the_code_they_depend_on(monkeypatch):
    """A robot summary and a closed-loop image are keyed on the source of the modules whose code
    builds them (issue 24, item 5 moved that code into packages, spec/ and simulate/): each key
    names the modules that define that code, and one byte more in any of them gives another key."""
    import twsbgen.units as units
    from twsbgen import controllers, model, numeric
    from twsbgen.simulate import IMAGE_SOURCES, ClosedLoop
    from twsbgen.spec import (SUMMARY_SOURCES, ControllerSpec, RobotSpec, load_controller,
                              parse_expression, read_toml, robot_summary)
    robot_code = {RobotSpec.__module__, load_robot.__module__, parse_expression.__module__,
                  read_toml.__module__}
    assert robot_code | {units.__name__} <= set(SUMMARY_SOURCES)
    assert robot_code | {ClosedLoop.__module__, ControllerSpec.__module__, controllers.__name__,
                         model.__name__, numeric.__name__} <= set(IMAGE_SOURCES)

    class Key(Exception):
        """The name robot_summary looks its summary up by (raised, so nothing is loaded)."""

    def stop(kind, name):
        raise Key(name)

    real = cache.sources
    robot = EXAMPLES / "paper_sim.toml"
    spec, controller = load_robot(robot), load_controller(EXAMPLES / "anpd_gains.toml")

    def keys(changed=None):
        monkeypatch.setattr(cache, "sources", lambda *names: [
            code + b"#" * (name == changed) for name, code in zip(names, real(*names))])
        monkeypatch.setattr(cache, "read_value", stop)
        with pytest.raises(Key) as summary:
            robot_summary(robot)
        return summary.value.args[0], ClosedLoop._image_key(spec, controller)

    summary, image = keys()
    for name in SUMMARY_SOURCES:
        assert keys(name)[0] != summary, name
    for name in IMAGE_SOURCES:
        assert keys(name)[1] != image, name
    assert keys("twsbgen.simulate.metrics") == (summary, image)     # not code either depends on
