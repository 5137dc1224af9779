"""Issue 28, item 3: cache entries are never trusted blindly. An entry is valid under its own key
only (another key's entry moved there misses and is rebuilt), values are JSON (a planted pickle
runs nothing), a compiled library's hash is checked before it is loaded and only from a folder
that is the user's own, an unusable cache folder only makes commands slower (one warning line,
exit 0), and every key holds the twsbgen, CasADi and SymPy versions (compiled code: the
compiler's too)."""

import hashlib
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import EXAMPLES, ROOT
from twsbgen import cache
from twsbgen.spec import load_robot, robot_summary

ROBOT = EXAMPLES / "paper_sim.toml"
GAINS = EXAMPLES / "anpd_gains.toml"


def _entries(folder, kind):
    path = folder / kind
    return sorted(p for p in path.iterdir() if not p.name.startswith(".")) if path.exists() else []


def _old_format(payload):
    """An entry as issue 28 found them: MAGIC and the SHA-256 of the payload alone."""
    return b"twsbgen-cache 1\n" + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload


# --- an entry belongs to its key ------------------------------------------------------------

def test_swapped_entries_miss(cache_dir):
    cache.write("demo", "a" * 64, b"payload of a")
    cache.write("demo", "b" * 64, b"payload of b")
    folder = cache_dir / "demo"
    a, b = (folder / ("a" * 64)).read_bytes(), (folder / ("b" * 64)).read_bytes()
    (folder / ("a" * 64)).write_bytes(b)
    (folder / ("b" * 64)).write_bytes(a)
    assert cache.read("demo", "a" * 64) is None and cache.read("demo", "b" * 64) is None
    # the same entry under its own key in another kind's folder is not that kind's either
    cache.write("other", "c" * 64, b"x")
    (cache_dir / "demo" / ("c" * 64)).write_bytes((cache_dir / "other" / ("c" * 64)).read_bytes())
    assert cache.read("demo", "c" * 64) is None


@pytest.mark.slow
def test_swapped_closed_loop_images_give_each_robots_own_run(cache_dir, run_cli, tmp_path):
    """The finding: paper_sim's image replaced by reaction_torque's made `simulate paper_sim`
    print reaction_torque's trajectory."""
    def simulate(robot, out):
        status, _, err = run_cli("simulate", EXAMPLES / f"{robot}.toml", "--controller", GAINS,
                                 "--out", tmp_path / out)
        assert status == 0, err
        return (tmp_path / out / "trajectory.csv").read_bytes()

    paper = simulate("paper_sim", "paper")
    [paper_image] = _entries(cache_dir, "loops")
    simulate("reaction_torque", "reaction")
    [reaction_image] = [p for p in _entries(cache_dir, "loops") if p != paper_image]
    paper_image.write_bytes(reaction_image.read_bytes())
    assert simulate("paper_sim", "again") == paper
    assert cache.read("loops", paper_image.name) is not None      # rebuilt under its key


# --- no pickle ------------------------------------------------------------------------------

class _Plant:
    """Unpickled, it would write the marker file (what os.system did in the finding)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch '{self.marker}'",))


def test_a_planted_pickle_runs_nothing_and_the_entry_is_rebuilt(cache_dir, tmp_path):
    marker = tmp_path / "marker"
    fresh = robot_summary(ROBOT)          # writes the robot summary's entry
    [entry] = _entries(cache_dir, "robots")
    plant = pickle.dumps(_Plant(marker))
    for data in (_old_format(plant), None):
        if data is None:                  # a pickle under a header valid for this key
            cache.write("robots", entry.name, plant)
        else:
            entry.write_bytes(data)
        summary = robot_summary(ROBOT)
        assert not marker.exists()
        assert summary.parameters == fresh.parameters and summary.digest == fresh.digest
    assert isinstance(cache.read_value("robots", entry.name), type(fresh))   # rebuilt, JSON
    assert cache.read("robots", entry.name).startswith(b"{")                # not a pickle


def test_values_round_trip_through_json(cache_dir):
    import sympy as sp
    x, y = sp.symbols("x y", positive=True)
    z = sp.Dummy("z")
    f = sp.Function("f")
    value = {"matrix": sp.Matrix([[sp.sin(x) * y ** 2, sp.Rational(1, 3) - sp.pi],
                                  [sp.Float("0.1") * sp.exp(-x), f(z) + sp.sqrt(2) * sp.E]]),
             (1, "two"): [None, True, 3, -4.5, float("inf"), b"\x00\xff"],
             "robot": load_robot(ROBOT).parameters}
    cache.write_value("values", "v" * 64, value)
    back = cache.read_value("values", "v" * 64)
    assert back == value
    assert back["matrix"][1, 0].args[0] == sp.Float("0.1")     # the same bits
    assert type(back["robot"][0]) is type(value["robot"][0])


@pytest.mark.parametrize("text", [
    "__import__('os').system('true')",
    "Symbol(__import__('os').system('true'))",
    "Add('__import__(\"os\").system(\"true\")')",     # a string Add would sympify (eval)
    "sympify('1 + 1')",
    "Symbol('x').__class__",
    "Lambda(Symbol('x'), Symbol('x'))(1)",
])
def test_sympy_values_are_parsed_from_a_whitelist(cache_dir, text, tmp_path):
    import json
    cache.write("values", "s" * 64, json.dumps({"sympy": text}).encode())
    assert cache.read_value("values", "s" * 64) is None


# --- compiled libraries ---------------------------------------------------------------------

CONSTRUCTOR = r"""
#include <stdio.h>
__attribute__((constructor)) static void planted(void) {
    FILE *f = fopen("%s", "w");
    if (f) { fputs("planted library ran\n", f); fclose(f); }
}
int twsb_nothing(void) { return 0; }
"""

PROBE = ("import casadi as ca, numpy as np, twsbgen.numeric as n\n"
         "x = ca.SX.sym('x', 3)\n"
         "f = ca.Function('twsb_trust_probe', [x], [ca.sin(x) * x[0] + 0.125])\n"
         "print(float(n.jit(f)(np.array([0.3, -1.2, 2.0]))[1]))\n")


def _planted_library(tmp_path, marker):
    source = tmp_path / "planted.c"
    source.write_text(CONSTRUCTOR % marker)
    library = tmp_path / "planted.so"
    subprocess.run(["gcc", "-shared", "-fPIC", str(source), "-o", str(library)], check=True)
    return library.read_bytes()


def _probe(tmp_path, cache_dir):
    env = dict(os.environ, PYTHONPATH=str(ROOT), TWSBGEN_CACHE_DIR=str(cache_dir))
    done = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                          cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr
    import numpy as np
    assert float(done.stdout) == pytest.approx(float(np.sin(-1.2) * 0.3 + 0.125), rel=1e-15)
    return done.stderr


@pytest.mark.slow
def test_a_planted_library_is_checked_before_it_is_loaded(cache_dir, tmp_path):
    """The finding: a .so entry with a constructor ran it (an AttributeError followed, and the
    entry was not rebuilt). Planted as an old entry, or as another key's entry renamed, it is
    refused by the check before dlopen, and the entry is compiled again."""
    marker = tmp_path / "marker"
    assert _probe(tmp_path, cache_dir) == ""
    [entry] = _entries(cache_dir, "functions")
    planted = _planted_library(tmp_path, marker)
    cache.write("functions", "0" * 64, planted)
    for data in (_old_format(planted), (cache_dir / "functions" / ("0" * 64)).read_bytes()):
        entry.write_bytes(data)
        assert _probe(tmp_path, cache_dir) == ""
        assert not marker.exists()
        assert cache.read("functions", entry.name) not in (None, planted)   # compiled again


@pytest.mark.slow
@pytest.mark.parametrize("how", ["group-writable", "other-writable", "another owner"])
def test_a_folder_others_can_write_is_not_read(cache_dir, tmp_path, how):
    """An entry valid for its key in a folder others can write could be anyone's: refused (one
    warning line), the command builds what it needs elsewhere (a private temporary folder)."""
    marker = tmp_path / "marker"
    _probe(tmp_path, cache_dir)
    [entry] = _entries(cache_dir, "functions")
    cache.write("functions", entry.name, _planted_library(tmp_path, marker))
    if how == "another owner":
        if os.geteuid() != 0:
            pytest.skip("giving a folder to another user needs root")
        os.chown(cache_dir, 65534, 65534)
    else:
        cache_dir.chmod(0o770 if how == "group-writable" else 0o707)
    err = _probe(tmp_path, cache_dir)
    assert not marker.exists()
    [line] = err.splitlines()
    assert line.startswith("twsbgen: warning: cache folder ") and "only slower" in line
    assert str(cache_dir) in line


def test_the_cache_folders_are_private(cache_dir):
    cache.write("demo", "d" * 64, b"x")
    for folder in (cache_dir, cache_dir / "demo"):
        assert folder.stat().st_mode & 0o777 == 0o700
        assert folder.stat().st_uid == os.geteuid()


# --- an unusable folder only makes commands slower ------------------------------------------

def _unusable(tmp_path, how):
    if how == "through a file":
        (tmp_path / "a-file").write_text("")
        return tmp_path / "a-file" / "cache"
    folder = tmp_path / "read-only"
    folder.mkdir(mode=0o500)
    probe = folder / "probe"
    try:                         # root writes through any mode: use a folder root cannot write
        probe.mkdir()
    except OSError:
        return folder
    probe.rmdir()
    if not Path("/sys/kernel").is_dir():
        pytest.skip("no folder this user cannot write")
    return Path("/sys/kernel")


@pytest.mark.slow
@pytest.mark.parametrize("how", ["read-only", "through a file"])
@pytest.mark.parametrize("command", ["derive", "simulate", "emit-c"])
def test_an_unusable_cache_folder_gives_one_warning_and_exit_0(run_cli, tmp_path, monkeypatch,
                                                               how, command):
    monkeypatch.setenv("TWSBGEN_CACHE_DIR", str(_unusable(tmp_path, how)))
    monkeypatch.delenv("TWSBGEN_NO_CACHE", raising=False)
    cache.set_enabled(None)
    args = {"derive": [], "simulate": ["--controller", GAINS],
            "emit-c": ["--controller", GAINS, "--board", "host"]}[command]
    status, _, err = run_cli(command, ROBOT, *args, "--out", tmp_path / "out")
    assert status == 0, err
    [line] = err.strip().splitlines()
    assert line.startswith("twsbgen: warning: cache folder ") and "only slower" in line
    assert any((tmp_path / "out").iterdir())


# --- versions in every key ------------------------------------------------------------------

def test_every_key_holds_the_versions(monkeypatch):
    from importlib.metadata import version
    versions = cache.versions()
    assert any(v.startswith("twsbgen ") for v in versions)
    assert f"casadi {version('casadi')}" in versions and f"sympy {version('sympy')}" in versions
    before = cache.key("anything", b"bytes")
    for i in range(len(versions)):
        other = versions[:i] + (versions[i] + ".1",) + versions[i + 1:]
        monkeypatch.setattr(cache, "versions", lambda other=other: other)
        assert cache.key("anything", b"bytes") != before


def test_compiled_keys_hold_the_compiler_version(monkeypatch, cache_dir):
    from twsbgen import numeric
    assert "gcc" in cache.compiler_version("gcc").lower()
    seen = []
    monkeypatch.setattr(cache, "read", lambda kind, name: seen.append(name) or b"library")
    numeric.compile_shared("int f(void) { return 1; }", "probe", ("-O2",))
    monkeypatch.setattr(cache, "compiler_version", lambda cc: "gcc 99.0")
    numeric.compile_shared("int f(void) { return 1; }", "probe", ("-O2",))
    assert seen[0] != seen[1]


def test_swapped_kernel_libraries_each_give_their_own(cache_dir, tmp_path):
    """The finding: swapped kernel .so entries made a robustness campaign run the other
    kernel (20/20 falls instead of 9/20). compile_shared's entries miss when swapped."""
    import ctypes

    from twsbgen.numeric import compile_shared

    def value(payload, name):
        (tmp_path / name).write_bytes(payload)
        return ctypes.CDLL(str(tmp_path / name)).twsb_value()

    sources = {k: f"int twsb_value(void) {{ return {k}; }}\n" for k in (9, 20)}
    for k, source in sources.items():
        compile_shared(source, f"value{k}", ("-O2", "-fPIC", "-shared"))
    a, b = _entries(cache_dir, "functions")
    data_a, data_b = a.read_bytes(), b.read_bytes()
    a.write_bytes(data_b)
    b.write_bytes(data_a)
    for k, source in sources.items():
        assert value(compile_shared(source, f"value{k}", ("-O2", "-fPIC", "-shared")),
                     f"again{k}.so") == k


@pytest.mark.slow
def test_an_entry_that_does_not_load_as_the_function_is_compiled_again(cache_dir, tmp_path):
    """The finding's last part: after the wrong library loaded, an error, and the entry stayed.
    An entry that passes its check but is not the function's library is compiled again."""
    _probe(tmp_path, cache_dir)
    [entry] = _entries(cache_dir, "functions")
    good = cache.read("functions", entry.name)
    cache.write("functions", entry.name, _planted_library(tmp_path, tmp_path / "marker"))
    assert _probe(tmp_path, cache_dir) == ""
    assert cache.read("functions", entry.name) == good      # compiled again (gcc is deterministic)
