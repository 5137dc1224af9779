"""The package as a user installs it: a wheel with its templates, examples and docs, which works
without the source tree (issue 15, item 4)."""

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import EXAMPLES, ROOT

pytestmark = pytest.mark.slow   # every test builds the wheel (a module fixture), some install it

SOURCES = ("pyproject.toml", "setup.py", "README.md", "twsbgen", "templates", "examples", "docs")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """The wheel built offline (--no-build-isolation: the venv's setuptools) from a copy of the
    tree's sources, and the build's log."""
    base = tmp_path_factory.mktemp("wheel")
    source = base / "src"
    source.mkdir()
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(path, source / name)
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "-v", "--no-deps", "--no-index",
                            "--no-build-isolation", "-w", str(base / "dist"), str(source)],
                           capture_output=True, text=True, cwd=base)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    (path,) = (base / "dist").glob("twsbgen-*.whl")
    return path, build.stdout + build.stderr


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory):
    """The wheel installed into a fresh target folder (pip install --target)."""
    target = tmp_path_factory.mktemp("target")
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index",
                           "--target", str(target), str(wheel[0])], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return target


def test_the_build_gives_no_packaging_warning(wheel):
    # distutils' "byte-compiling is disabled" is pip's --no-compile, not a finding.
    lines = [line for line in wheel[1].splitlines() if re.search(r"warn|deprecat", line, re.I)
             and "byte-compiling is disabled" not in line]
    assert not lines, "\n".join(lines)


def test_the_wheel_holds_every_template_example_and_doc(wheel):
    names = set(zipfile.ZipFile(wheel[0]).namelist())
    expected = ([p for p in (ROOT / "templates").rglob("*.j2")]
                + [p for p in EXAMPLES.iterdir() if p.suffix in (".toml", ".py")]
                + list((ROOT / "docs").glob("*.md"))
                + [ROOT / "docs" / "examples" / "notebook.py"])
    assert len(expected) > 30
    missing = [str(p.relative_to(ROOT)) for p in expected
               if f"twsbgen/_data/{p.relative_to(ROOT).as_posix()}" not in names]
    assert not missing
    metadata = zipfile.ZipFile(wheel[0]).read(
        next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert "Requires-Dist: sympy<2,>=1.13" in metadata       # a range, not the pin
    assert re.search(r"Requires-Dist: dask\[distributed\].*extra == \"dask\"", metadata)
    assert "License-Expression: MIT" in metadata


def _run(installed, cwd, *args):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PYTHONPATH"] = str(installed)
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=900)


def test_the_installed_wheel_derives_emits_and_analyses_outside_the_tree(installed, tmp_path):
    work = tmp_path / "user"
    work.mkdir()
    where = _run(installed, work, "-c", "import twsbgen, twsbgen.resources as r; "
                 "print(twsbgen.__file__); print(r.source_tree())")
    assert where.returncode == 0, where.stderr
    module, tree = where.stdout.split()
    assert Path(module).is_relative_to(installed) and tree == "None"

    def cli(*args):
        done = _run(installed, work, "-m", "twsbgen", *args)
        assert done.returncode == 0, f"{args}: {done.stderr}"
        return done.stdout

    assert "paper_sim.toml" in cli("examples")
    cli("examples", "copy", "paper_sim", "anpd_gains", ".")
    assert "robot description" in cli("docs", "robot-spec").lower()
    cli("derive", "paper_sim.toml")
    assert (work / "out" / "paper_sim" / "derive" / "model.md").is_file()
    cli("emit-c", "paper_sim.toml", "--controller", "anpd_gains.toml", "--board", "stm32f4",
        "--out", "fw")
    from twsbgen import boards
    from twsbgen.codegen.render import generate_c
    from twsbgen.spec import load_controller, load_robot
    # Byte for byte what the source tree generates from the same two files.
    tree = generate_c(load_robot(EXAMPLES / "paper_sim.toml"),
                      load_controller(EXAMPLES / "anpd_gains.toml"), boards.get("stm32f4"))
    for name, text in tree.items():
        assert (work / "fw" / name).read_text() == text, name
    cli("emit-py", "paper_sim.toml", "--controller", "anpd_gains.toml", "--out", "ref")
    cli("analyze", "paper_sim.toml", "--controller", "anpd_gains.toml", "--duration", "1",
        "--out", "analysis")
    assert "Lyapunov" in (work / "analysis" / "analysis.md").read_text()
    # The example notebook script ships too, and runs from the installed package's examples,
    # as a user runs it (the suite's one run of it: it takes 13-18 s). python-control imports
    # pyplot itself; what matters is that nobody switches the backend.
    notebook = _run(installed, work, "-c", "import twsbgen.resources as r; "
                    "print(r.folder('docs') / 'examples' / 'notebook.py')").stdout.strip()
    assert Path(notebook).read_text() == (ROOT / "docs" / "examples" / "notebook.py").read_text()
    done = _run(installed, work, "-c", "import sys, runpy, matplotlib\n"
                "matplotlib.use('pdf')\n"
                f"runpy.run_path({notebook!r}, run_name='__main__')\n"
                "assert matplotlib.get_backend() == 'pdf', matplotlib.get_backend()\n"
                "print('notebook ok')\n")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "notebook ok" in done.stdout and "open-loop poles" in done.stdout
    assert "\npd Result(" in done.stdout and "\nanpd Result(" in done.stdout   # twsbgen.app
    assert "stayed up" in done.stdout and "fell" not in done.stdout    # gains that hold up
    # the python-control closed loop (twsbgen.plant, twsbgen.controller) against simulate
    gap = re.search(r"largest difference from simulate's pitch: (\S+) rad", done.stdout)
    assert gap and float(gap.group(1)) < 1e-6
    assert not done.stderr.strip(), done.stderr


def test_the_dask_backend_without_dask_is_one_line(installed, tmp_path):
    # An import hook that hides dask, as on a machine installed without the [dask] extra: every
    # finder answers None for it, so `import dask` fails and importlib.util.find_spec("dask") is
    # None, as there (pint asks find_spec at import; a finder that raised would crash it).
    hide = tmp_path / "hide"
    hide.mkdir()
    (hide / "sitecustomize.py").write_text(
        "import sys\nclass Hide:\n    def __init__(self, finder):\n        self.finder = finder\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'dask' or name.startswith('dask.'):\n            return None\n"
        "        return self.finder.find_spec(name, path, target)\n"
        "    def __getattr__(self, attr):\n        return getattr(self.finder, attr)\n"
        "sys.meta_path[:] = [Hide(f) for f in sys.meta_path]\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = f"{hide}{os.pathsep}{installed}"
    done = subprocess.run([sys.executable, "-m", "twsbgen", "robustness",
                           str(EXAMPLES / "paper_sim.toml"), "--controller",
                           str(EXAMPLES / "anpd_gains.toml"), "--campaign",
                           str(EXAMPLES / "robustness.toml"), "--samples", "2", "--backend", "dask",
                           "--out", str(tmp_path / "r")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        "twsbgen: error: --backend dask needs dask.distributed, which is not installed "
        "(pip install 'twsbgen[dask]')"]
