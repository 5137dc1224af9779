"""The structure a new engineer relies on: one table per concept, one home per job (issue 10)."""

import ast
import importlib
import pkgutil
import re
import types
from pathlib import Path

import pytest

import twsbgen
from conftest import EXAMPLES, ROOT, tune_result
from twsbgen.spec import (CONTROL_PARAMETERS, CONTROLLER_FIELDS, ControllerSpec, controller_defaults,
                          load_controller)


def test_every_controller_field_has_a_unit_a_default_a_doc_and_a_check():
    names = [f.name for f in CONTROLLER_FIELDS]
    assert len(set(names)) == len(names)
    for f in CONTROLLER_FIELDS:
        assert isinstance(f.unit, str), f.name            # "" is dimensionless, stated
        assert f.doc and f.doc == f.doc.strip() and "\n" not in f.doc, f.name
        assert f.check in ("gain", "exponent", "positive", "period", "choice"), f.name
        if f.default is not None:                         # a default passes its own check
            assert controller_defaults(period=0.01, **{f.name: f.default})
        assert f.name in ControllerSpec.__dataclass_fields__
        assert f.name in (ControllerSpec.__doc__ or "")


def test_every_controller_field_is_documented_in_docs_controller_md():
    table = (ROOT / "docs" / "controller.md").read_text()
    for f in CONTROLLER_FIELDS:
        key = f.toml_key.split(".")[-1]
        cell = f"`[units] {key}`" if f.toml_key.startswith("units.") else f"`{key}`"
        assert cell in table, f"{f.toml_key} is not in docs/controller.md's field table"


def test_every_params_field_is_in_the_c_header_with_its_doc():
    from twsbgen.codegen.render import generate
    from twsbgen.spec import load_robot
    paper_generated = generate(load_robot(EXAMPLES / "paper_sim.toml"),
                               load_controller(EXAMPLES / "anpd_gains.toml"))
    header = paper_generated.controller["twsb_controller.h"]
    struct = header[header.index("typedef struct {", header.index("Tunable parameters")):]
    struct = struct[:struct.index("} twsb_params_t;")]
    for f in CONTROLLER_FIELDS:
        if f.param is None:
            continue
        line = next((l for l in struct.splitlines() if re.search(rf"float {f.param};", l)), None)
        assert line is not None, f"{f.param} is not a twsb_params_t field"
        assert (f.param_doc or f.doc) in line, line
    reference = paper_generated.reference["twsb_controller_ref.py"]
    for name in CONTROL_PARAMETERS:
        assert f'"{name}":' in reference


def test_the_gains_writer_writes_every_field_and_reads_back(tmp_path):
    from twsbgen.reports.tune import gains_toml
    c = load_controller(EXAMPLES / "anpd_gains.toml")
    result = tune_result(c)
    path = tmp_path / "g.toml"
    path.write_text(gains_toml(result))
    back = load_controller(path)
    for f in CONTROLLER_FIELDS:
        assert getattr(back, f.name) == getattr(c, f.name), f.name


def test_a_period_the_firmware_cannot_tick_fails_at_load_time(tmp_path, run_cli):
    from conftest import assert_user_error
    gains = tmp_path / "g.toml"
    gains.write_text((EXAMPLES / "anpd_gains.toml").read_text().replace("period = 0.01",
                                                                          "period = 0.0100005")
                     + "integration_step = 0.0100005\n")
    out = tmp_path / "out"
    status, _, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller", gains,
                             "--out", out)
    assert_user_error(status, err, gains, "period", "whole number of microseconds", out)


PACKAGES = ("twsbgen.analysis", "twsbgen.robustness", "twsbgen.reports", "twsbgen.codegen",
            "twsbgen.boards", "twsbgen.boards.stm32f4")


@pytest.mark.parametrize("package", PACKAGES)
def test_each_module_says_what_it_owns(package):
    pkg = importlib.import_module(package)
    for info in pkgutil.iter_modules(pkg.__path__):
        module = importlib.import_module(f"{package}.{info.name}")
        assert module.__doc__ and len(module.__doc__.strip()) > 40, module.__name__
        if info.name != "__init__":
            assert hasattr(module, "__all__"), f"{module.__name__} has no __all__"


def test_the_package_never_imports_the_test_harness():
    for path in Path(twsbgen.__file__).parent.rglob("*.py"):
        assert not re.search(r"^\s*(import|from)\s+\S*harness", path.read_text(), re.M), path


def _project_module(name):
    """The module a benchmark imports if it is ours (twsbgen, the tests' harness, a benchmark
    beside it), else None: benchmarks run by hand, so no other test sees a rename break them."""
    root = name.split(".")[0]
    if root == "twsbgen" or (ROOT / "tests" / f"{root}.py").exists() \
            or (ROOT / "benchmarks" / f"{root}.py").exists():
        return importlib.import_module(name)
    return None


@pytest.mark.parametrize("path", sorted((ROOT / "benchmarks").glob("*.py")), ids=lambda p: p.name)
def test_every_name_a_benchmark_uses_from_the_project_exists(path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    monkeypatch.syspath_prepend(str(ROOT / "tests"))
    tree = ast.parse(path.read_text())
    modules = {}                                          # local name -> a module of ours
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if (module := _project_module(alias.name)) is not None and alias.asname:
                    modules[alias.asname] = module
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if (module := _project_module(node.module)) is None:
                continue
            for alias in node.names:
                value = getattr(module, alias.name, None)
                if value is None:                         # a submodule not yet imported
                    value = importlib.import_module(f"{node.module}.{alias.name}")
                if isinstance(value, types.ModuleType):
                    modules[alias.asname or alias.name] = value
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load) \
                and isinstance(node.value, ast.Name) and node.value.id in modules:
            module = modules[node.value.id]
            assert hasattr(module, node.attr), \
                f"{path.name}:{node.lineno}: {module.__name__} has no {node.attr}"
