"""The command line as a whole: every command has a fast --help, and `make demo` works on a clone."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT
from twsbgen.cli import COMMANDS

LAZY = ("import sys\nfrom twsbgen.cli import main\n"
        "try:\n    main(sys.argv[1:])\nexcept SystemExit as e:\n    assert e.code == 0, e.code\n"
        "heavy = [m for m in ('sympy', 'casadi', 'matplotlib', 'control') if m in sys.modules]\n"
        "assert not heavy, heavy\n")


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_explains_and_stays_lazy(command):
    args = ["--help"] if command is None else [command, "--help"]
    out = subprocess.run([sys.executable, "-c", LAZY, *args], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "Usage:" in out.stdout
    if command is None:
        for name in COMMANDS:
            assert name in out.stdout
    else:
        assert len(out.stdout.splitlines()) > 5  # options are explained


@pytest.mark.slow
def test_make_demo_on_a_fresh_clone(tmp_path):
    """The Makefile's demo recipe, run in a fresh clone with this interpreter's environment."""
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    stamp = tmp_path / "installed"
    stamp.touch()
    bin_dir = Path(sys.executable).parent
    out = subprocess.run(["make", "-C", str(clone), "demo", f"BIN={bin_dir}", f"STAMP={stamp}"],
                         capture_output=True, text=True, env={**os.environ})
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    for path in ("out/demo/model/model.json", "out/demo/model/model.md",
                 "out/demo/case1/comparison.md", "out/demo/case2/comparison.md"):
        assert (clone / path).stat().st_size > 100, path
    assert "out/demo" in out.stdout


def test_version_names_the_libraries_and_compilers_stays_lazy(monkeypatch):
    monkeypatch.setenv("CC", "gcc")
    out = subprocess.run([sys.executable, "-c", LAZY, "--version"], capture_output=True,
                         text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    from importlib.metadata import version
    assert lines[0].startswith("twsbgen 0.") and "(Python 3." in lines[0]
    assert lines[1] == (f"SymPy {version('sympy')}, CasADi {version('casadi')}, NumPy "
                        f"{version('numpy')}, python-control {version('control')}")
    assert lines[2].startswith("gcc: ") and lines[3].startswith("arm-none-eabi-gcc: ")


@pytest.mark.parametrize("typed, meant", [("simulat", "simulate"), ("emitc", "emit-c"),
                                          ("anlyze", "analyze")])
def test_a_mistyped_command_gets_did_you_mean(run_cli, typed, meant):
    status, out, err = run_cli(typed, "x.toml")
    assert status == 2 and out == ""
    assert err.strip().splitlines() == [f"twsbgen: error: twsbgen: No such command '{typed}'. "
                                        f"Did you mean '{meant}'? (see twsbgen --help)"]


def test_quiet_and_verbose_exclude_each_other(run_cli):
    status, out, err = run_cli("--quiet", "derive", "x.toml", "--verbose")
    assert status == 2 and "--quiet and --verbose exclude each other" in err
