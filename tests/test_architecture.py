"""The structure a new engineer relies on: one table per concept, one home per job (issue 10)."""

import ast
import dataclasses
import importlib
import pkgutil
import re
import shutil
import types
from dataclasses import dataclass
from pathlib import Path

import pytest

import twsbgen
from conftest import EXAMPLES, ROOT, tune_result
from twsbgen.layers import LAYERS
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


# What a ControllerSpec holds besides one attribute per CONTROLLER_FIELDS entry.
CONTROLLER_SPEC_OWN = ("path", "law", "extra", "digest", "given")


def test_controller_spec_has_exactly_the_controller_fields_with_their_defaults():
    # ControllerSpec is written out as a dataclass (issue 24, item 1): it must not drift from
    # the table, in names, order or defaults (a required field has none in either).
    fields = dataclasses.fields(ControllerSpec)
    assert [f.name for f in fields if f.name not in CONTROLLER_SPEC_OWN] == \
        [f.name for f in CONTROLLER_FIELDS]
    assert set(CONTROLLER_SPEC_OWN) <= {f.name for f in fields}
    defaults = {f.name: f.default for f in fields}
    for f in CONTROLLER_FIELDS:
        expected = dataclasses.MISSING if f.default is None else f.default
        assert defaults[f.name] == expected, f.name


def test_every_controller_field_is_documented_in_docs_controller_md():
    table = (ROOT / "docs" / "controller.md").read_text()
    for f in CONTROLLER_FIELDS:
        key = f.toml_key.split(".")[-1]
        cell = f"`[units] {key}`" if f.toml_key.startswith("units.") else f"`{key}`"
        assert cell in table, f"{f.toml_key} is not in docs/controller.md's field table"
    from twsbgen.laws import LAWS
    for law in LAWS.values():
        for f in law.fields:      # a law's own fields: a row of that law's
            assert f"| `{law.name}` | `{f.toml_key}` |" in table, \
                f"law {law.name}'s field {f.toml_key} is not in docs/controller.md"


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


PACKAGES = ("twsbgen.app", "twsbgen.commands", "twsbgen.spec", "twsbgen.simulate", "twsbgen.analysis",
            "twsbgen.analysis.report", "twsbgen.robustness", "twsbgen.reports", "twsbgen.codegen",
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


# Issue 24, item 3: layers that only point down. Every import counts, at module level or inside a
# function (those stay where they spare start-up time, but they are dependencies all the same);
# only an `if TYPE_CHECKING:` block's imports do not, as they never run.

# (importer, imported) pairs allowed to point up until the work that removes them lands.
KNOWN_UPWARD: set = set()    # none left: the estimator sits with codegen, which prints it


@dataclass(frozen=True)
class Import:
    importer: str       # module names without "twsbgen." ("analysis.report"; "__init__": the package's)
    imported: str
    path: str           # the importer's file, relative to the package's parent
    line: int


def _module_name(path, package_dir):
    parts = list(path.relative_to(package_dir).with_suffix("").parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts.pop()
    return ".".join(parts)


def _package_files(package_dir):
    """The package's .py files, outside folders that are not packages (an installed wheel's _data/)."""
    return [p for p in sorted(package_dir.rglob("*.py"))
            if all((d / "__init__.py").exists() for d in p.parents if d.is_relative_to(package_dir))]


def _type_checking_only(tree):
    """The nodes under `if TYPE_CHECKING:` (or typing.TYPE_CHECKING): imports for annotations."""
    skipped = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and ast.unparse(node.test).split(".")[-1] == "TYPE_CHECKING":
            skipped.update(id(n) for statement in node.body for n in ast.walk(statement))
    return skipped


_IMPORTS = {}


def _raw_imports(text: str, filename: str) -> tuple:
    """(is_from, level, module, names, line) of each import statement in ``text`` that runs
    (not under TYPE_CHECKING); cached on the text alone: several tests read the same package,
    and a test's copy of it (under another path) differs in one file."""
    if text not in _IMPORTS:
        _IMPORTS[text] = _parsed_imports(text, filename)
    return _IMPORTS[text]


def _parsed_imports(text: str, filename: str) -> tuple:
    tree = ast.parse(text, filename)
    skipped = _type_checking_only(tree)
    out = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            out.append((False, 0, None, tuple(a.name for a in node.names), node.lineno))
        elif isinstance(node, ast.ImportFrom):
            out.append((True, node.level, node.module, tuple(a.name for a in node.names), node.lineno))
    return tuple(out)


def import_graph(package_dir: Path) -> list[Import]:
    """Every import between the modules of the package at ``package_dir`` (twsbgen/), found with
    ast wherever it is written, relative ones resolved; ``from pkg import module`` names the module."""
    files = {_module_name(p, package_dir): p for p in _package_files(package_dir)}
    top = package_dir.name
    imports = []
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        package = "" if package in ("__init__", "") else package
        for is_from, level, module, names, line in _raw_imports(path.read_text(), str(path)):
            if not is_from:
                targets = [a for a in names if a.split(".")[0] == top]
                targets = [t.partition(".")[2] or "__init__" for t in targets]
            else:
                if level:
                    base = package.split(".") if package else []
                    base = base[:len(base) - (level - 1)]
                    if module:
                        base += module.split(".")
                elif module.split(".")[0] == top:
                    base = module.split(".")[1:]
                else:
                    continue
                base = ".".join(base)
                targets = [f"{base}.{a}".lstrip(".") for a in names]
                targets = [t if t in files else (base or "__init__") for t in targets]
            for target in targets:
                while target not in files:      # an attribute path: its module
                    target = target.rpartition(".")[0] or "__init__"
                if target != name:
                    imports.append(Import(name, target, str(path.relative_to(package_dir.parent)),
                                          line))
    return imports


def layer_of(module, layers=LAYERS):
    """(index, name) of the module's layer: the longest entry that is it or a package holding it."""
    best = None
    for index, (layer, members, _) in enumerate(layers):
        for member in members:
            if module == member or module.startswith(member + "."):
                if best is None or len(member) > len(best[2]):
                    best = (index, layer, member)
    return None if best is None else best[:2]


def _cycles(imports):
    """The circles of the graph: for each strongly connected component of two modules or more
    (Tarjan's algorithm), a shortest closed path through its first module, and its modules."""
    edges = {}
    for i in imports:
        edges.setdefault(i.importer, set()).add(i.imported)
    index, low, stack, on_stack, components = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(component)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    paths = []
    for component in components:    # a shortest way back to the first module, through the rest
        start = min(component)
        seen, frontier = {start: [start]}, [start]
        while frontier:
            nxt = []
            for v in frontier:
                for w in sorted(edges.get(v, set()) & component):
                    if w == start:
                        paths.append((seen[v] + [start], sorted(component)))
                        frontier, nxt = [], []
                        break
                    if w not in seen:
                        seen[w] = seen[v] + [w]
                        nxt.append(w)
                else:
                    continue
                break
            frontier = nxt
    return paths


def layering_errors(imports, modules, layers=LAYERS, allowed=frozenset()):
    """One line per fault: a module with no layer, an import to a higher layer (file:line, both
    modules and both layers; ``allowed`` pairs excepted), a circle of imports (its path)."""
    errors = [f"{m}: on no layer of twsbgen/layers.py" for m in sorted(modules)
              if layer_of(m, layers) is None]
    for i in imports:
        low, high = layer_of(i.importer, layers), layer_of(i.imported, layers)
        if low and high and high[0] > low[0] and (i.importer, i.imported) not in allowed:
            errors.append(f"{i.path}:{i.line}: {i.importer} (layer {low[1]}) imports "
                          f"{i.imported} (layer {high[1]}, higher)")
    for path, members in _cycles(imports):
        errors.append("circle of imports: " + " -> ".join(path) + (
            f" (one of those among {', '.join(members)})" if len(members) > len(path) - 1 else ""))
    return errors


PACKAGE_DIR = Path(twsbgen.__file__).parent


def _modules(package_dir):
    return {_module_name(p, package_dir) for p in _package_files(package_dir)}


def test_imports_point_down_the_layers_and_make_no_circle():
    errors = layering_errors(import_graph(PACKAGE_DIR), _modules(PACKAGE_DIR), allowed=KNOWN_UPWARD)
    assert not errors, "\n".join(errors)


def test_the_known_upward_imports_still_exist():
    # When the board registry removes one, its exception goes too.
    pairs = {(i.importer, i.imported) for i in import_graph(PACKAGE_DIR)}
    assert KNOWN_UPWARD <= pairs, KNOWN_UPWARD - pairs


def test_the_checker_finds_an_upward_import_written_inside_a_function(tmp_path):
    # A copy of the package with one upward import added where imports hide best: in a function.
    copy = tmp_path / "twsbgen"
    shutil.copytree(PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    spec = copy / "spec" / "robot.py"
    lines = spec.read_text().splitlines()
    line = len(lines) + 4      # after two blank lines and the def
    spec.write_text("\n".join(lines) + "\n\n\ndef _upward():\n    from ..reports import simulate\n")
    errors = layering_errors(import_graph(copy), _modules(copy), allowed=KNOWN_UPWARD)
    assert errors[0] == (f"twsbgen/spec/robot.py:{line}: spec.robot (layer spec) imports "
                         f"reports.simulate (layer reports, higher)"), errors
    # reports.simulate reaches spec.robot again, so the import also closes a circle, named as one
    assert errors[1:] and all(e.startswith("circle of imports: ") and "spec.robot -> reports.simulate"
                              in e for e in errors[1:]), errors


def test_the_checker_names_a_circle_and_skips_type_checking_imports(tmp_path):
    package = tmp_path / "twsbgen"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "__init__.py").write_text("")
    (package / "errors.py").write_text("def f():\n    import twsbgen.text\n")
    (package / "text.py").write_text("from . import errors\n")
    (package / "sub" / "a.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .. import spec\n"
        "from ..errors import TwsbError\n")
    (package / "spec.py").write_text("from .sub.a import x\n")
    layers = (("low", ("errors", "text"), ""), ("mid", ("spec",), ""),
              ("high", ("sub", "__init__"), ""))
    imports = import_graph(package)
    assert {(i.importer, i.imported) for i in imports} == {
        ("errors", "text"), ("text", "errors"), ("sub.a", "errors"), ("spec", "sub.a")}
    assert layering_errors(imports, _modules(package), layers) == [
        "twsbgen/spec.py:1: spec (layer mid) imports sub.a (layer high, higher)",
        "circle of imports: errors -> text -> errors"]


# Issue 24, item 5: modules with one job. A module past this many lines holds more than one.
MAX_MODULE_LINES = 700


def test_no_module_is_longer_than_700_lines():
    long = {str(p.relative_to(PACKAGE_DIR.parent)): n for p in _package_files(PACKAGE_DIR)
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, (f"split these by job (a package re-exporting their names, as spec/ and "
                      f"simulate/ do): {long}")


def test_docs_architecture_lists_the_layers_of_twsbgen_layers_py():
    section = (ROOT / "docs" / "architecture.md").read_text().split("\n## Layers\n")[1].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "---" not in line][1:]
    expected = [f"| {layer} | {', '.join(f'`{m}`' for m in members)} | {why} |"
                for layer, members, why in LAYERS]
    assert rows == expected, "docs/architecture.md's Layers table should read:\n" + "\n".join(expected)


# Issue 24, item 4: one home per command's workflow. A command's workflow is one function of
# twsbgen.app that the CLI and the notebook both call; commands/ is the click shell around it:
# it parses the options, builds the typed objects, calls the use case and prints.

# CLI command -> (the app module, the use case(s) its shell calls)
USE_CASES = {
    "derive": ("app.derive", {"derive"}),
    "simulate": ("app.simulate", {"simulate"}),
    "tune": ("app.tune", {"tune"}),
    "emit-c": ("app.emit", {"emit_c"}),
    "emit-py": ("app.emit", {"emit_py"}),
    "analyze": ("app.analyze", {"analyze"}),
    "bound": ("app.bound", {"bound"}),
    "robustness": ("app.robustness", {"robustness", "resume"}),
    "pil": ("app.pil", {"pil"}),
    "examples": ("app.shipped", {"copy_examples"}),
    "docs": ("app.shipped", {"shipped_name"}),
}
# What commands/ may import from the layers between spec and reports: the modules that define
# the typed inputs a shell builds from its options (and their option syntax), nothing that
# derives, simulates, solves, prints code or writes.
SHELL_INPUTS = {
    "scenarios": "Scenario presets and scenario files (--case, --scenario)",
    "tune": "GAConfig, the --bound syntax and the --case choices",
    "analysis.lqr": "LQRWeights (the --lqr-* options and their file)",
    "analysis.evidence": "RoaOptions and the default --roa-laws",
    "boards": "the board registry (--board)",
    "robustness.runner": "a campaign's Plan (make_plan) and the manifest --resume reads",
}
SHELL_LAYERS = {"base", "records", "output", "spec", "reports", "app", "cli"}
# what commands/ never calls: writing is the writers' (reports/, app/)
WRITES = {"write_text", "write_bytes", "mkdir", "unlink", "rename", "replace", "rmtree",
          "open", "output_dir", "write_files"}
SHELL_FUNCTION_LINES = 32     # statements of a command's function, docstring and decorators aside
SHELL_MODULE_LINES = 130     # analyze's 15 options take most of its 126


def _commands_modules():
    return sorted((PACKAGE_DIR / "commands").glob("*.py"))


def test_every_command_calls_its_use_case():
    from twsbgen.cli import COMMANDS
    assert set(USE_CASES) == set(COMMANDS), "a new command: give it its app function here"
    for command, target in COMMANDS.items():
        module = target.split(":")[0].split(".")[-1]
        path = PACKAGE_DIR / "commands" / f"{module}.py"
        app_module, functions = USE_CASES[command]
        tree = ast.parse(path.read_text())
        aliases = {}                          # local name -> use case
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 2 and node.module == app_module:
                aliases.update({a.asname or a.name: a.name for a in node.names
                                if a.name in functions})
        assert set(aliases.values()) == functions, \
            f"{path.name} ({command}) should import {', '.join(sorted(functions))} from " \
            f"{app_module}"
        called = {aliases[n.func.id] for n in ast.walk(tree) if isinstance(n, ast.Call)
                  and isinstance(n.func, ast.Name) and n.func.id in aliases}
        assert called == functions, f"{path.name} imports but does not call {functions - called}"
        assert importlib.import_module(f"twsbgen.{app_module}").__all__, app_module


def test_commands_import_nothing_that_computes():
    errors = []
    for i in import_graph(PACKAGE_DIR):
        if not i.importer.startswith("commands"):
            continue
        layer = layer_of(i.imported)[1]
        if layer not in SHELL_LAYERS and i.imported not in SHELL_INPUTS:
            errors.append(f"{i.path}:{i.line}: {i.importer} imports {i.imported} (layer {layer}): "
                          "call it from the command's app function instead")
    assert not errors, "\n".join(errors)
    # every exception is still used (an unused one would let a computing import back in quietly)
    used = {i.imported for i in import_graph(PACKAGE_DIR) if i.importer.startswith("commands")}
    assert set(SHELL_INPUTS) <= used, set(SHELL_INPUTS) - used


def test_commands_write_no_files_and_stay_short():
    for path in _commands_modules():
        text = path.read_text()
        tree = ast.parse(text)
        calls = [n.func.attr if isinstance(n.func, ast.Attribute) else getattr(n.func, "id", "")
                 for n in ast.walk(tree) if isinstance(n, ast.Call)]
        imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                    for a in n.names]
        assert not WRITES & (set(calls) | set(imported)), \
            f"{path.name} writes ({WRITES & (set(calls) | set(imported))}): leave it to the writer"
        assert len(text.splitlines()) <= SHELL_MODULE_LINES, \
            f"{path.name}: over {SHELL_MODULE_LINES} lines"
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and node.body:
                body = node.body[1:] if ast.get_docstring(node) else node.body
                lines = body[-1].end_lineno - body[0].lineno + 1 if body else 0
                assert lines <= SHELL_FUNCTION_LINES, \
                    f"{path.name}:{node.lineno}: {node.name} has {lines} lines: move work to app/"


def test_the_thin_shell_checks_find_a_workflow_written_in_a_command(tmp_path):
    # A copy of the package whose derive command writes model.md itself and derives the model.
    copy = tmp_path / "twsbgen"
    shutil.copytree(PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    command = copy / "commands" / "derive.py"
    command.write_text(command.read_text().replace(
        "    model = run(spec, out)\n",
        "    from ..model import derive as derive_model\n    model = derive_model(spec)\n"
        "    (out / 'model.md').write_text('')\n"))
    computing = [i for i in import_graph(copy)
                 if i.importer == "commands.derive" and i.imported == "model"]
    assert computing and layer_of("model")[1] not in SHELL_LAYERS
    tree = ast.parse(command.read_text())
    assert "write_text" in {n.func.attr for n in ast.walk(tree)
                            if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)}
