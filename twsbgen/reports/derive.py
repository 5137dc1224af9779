"""The outputs of `twsbgen derive`: model.json (machine-readable) and model.md (for a person).

This module owns what derive writes about a derived :class:`~twsbgen.model.Model`: the content
of model.json (names, parameter values, the matrices as expression strings, the structural
checks), the comparison of the derived matrices with the description's [reference] equations,
and model.md (the equations in LaTeX, the parameter and check tables, the differences), built
with :class:`~twsbgen.reports.document.Doc`; :func:`write_model` writes both, all or nothing,
:func:`summary_lines` are the lines the command prints and :func:`failed_line` its last line
when a check fails. The derivation is
:mod:`twsbgen.model`, the use case (derive, then write) :mod:`twsbgen.app.derive`, the click
shell :mod:`twsbgen.commands.derive`.
"""

from __future__ import annotations

import json

import sympy as sp

from ..errors import SpecError
from ..model import Model
from ..spec import parse_expression
from .document import Doc
from .folders import header_lines, output_dir

__all__ = ["MATRICES", "model_dict", "model_json", "compare_with_reference", "model_markdown",
           "write_model", "summary_lines", "failed_line"]

MATRICES = {  # model.json key -> (Model attribute, symbol in the equations)
    "mass_matrix": ("mass_matrix", "M(q)"),
    "coriolis_matrix": ("coriolis_matrix", "C(q, \\dot q)"),
    "gravity_vector": ("gravity_vector", "G(q)"),
    "input_matrix": ("input_matrix", "B"),
    "disturbance_matrix": ("disturbance_matrix", "B_\\xi"),
}


def _rows(mat):
    """A matrix as a list of rows of expression strings (an n x 1 matrix too: n rows of one)."""
    return [[str(e) for e in mat.row(i)] for i in range(mat.shape[0])]


def model_dict(model: Model) -> dict:
    """The content of model.json: names, parameter values and matrices as expression strings.

    Every expression parses with ``sympy.sympify`` given the listed names as symbols.
    """
    spec = model.spec
    out = {
        "name": spec.name,
        "coordinates": [c.name for c in spec.coordinates],
        "velocities": [c.name + "_dot" for c in spec.coordinates],
        "inputs": [i.name for i in spec.inputs],
        "disturbances": [d.name for d in spec.disturbances],
        "parameters": {p.name: p.value for p in spec.parameters},
        "mass_matrix": _rows(model.mass_matrix),
        "coriolis_matrix": _rows(model.coriolis_matrix),
        "gravity_vector": [str(e) for e in model.gravity_vector],
        "input_matrix": _rows(model.input_matrix) if model.input_matrix is not None else None,
        "generalized_forces": [str(e) for e in model.generalized_forces],
        "disturbance_matrix": _rows(model.disturbance_matrix),
        "disturbance_forces": [str(e) for e in model.disturbance_forces],
        "outputs": {k: str(v) for k, v in spec.outputs.items()},
        "checks": [{"name": c.name, "holds": c.holds, "method": c.method, "detail": c.detail}
                   for c in model.checks],
        "generator": header_lines("model", [(spec.path.name, spec.digest)]),
    }
    return out


def model_json(model: Model) -> str:
    """model.json: :func:`model_dict` as indented JSON."""
    return json.dumps(model_dict(model), indent=2) + "\n"


def compare_with_reference(model: Model):
    """Entries where the derived matrices differ from the description's [reference] equations.

    Returns a list of (matrix key, "row,col" 1-based, printed, derived, note).
    """
    spec = model.spec
    ref = spec.reference
    if not ref:
        return []
    scope = dict(spec.symbols)
    scope.update(spec.definitions)
    found = []
    for key, (attr, _) in MATRICES.items():
        if key not in ref:
            continue
        derived = getattr(model, attr)
        printed = ref[key]
        if derived is None:
            continue
        if printed and not isinstance(printed[0], list):
            printed = [[e] for e in printed]
        if len(printed) != derived.shape[0] or any(len(r) != derived.shape[1] for r in printed):
            raise SpecError(spec.path, f"reference.{key}",
                            f"shape does not match the derived {derived.shape[0]}x{derived.shape[1]}")
        for i, row in enumerate(printed):
            for j, text in enumerate(row):
                p = parse_expression(text, scope, spec.path, f"reference.{key}[{i + 1},{j + 1}]")
                if sp.simplify(derived[i, j] - p) != 0:
                    where = f"{i + 1},{j + 1}" if derived.shape[1] > 1 else f"{i + 1}"
                    note = ref.get("notes", {}).get(f"{key}[{where}]", "no note in the description")
                    found.append((key, where, p, derived[i, j], note))
    return found


def model_markdown(model: Model) -> str:
    """model.md: the equations in LaTeX, parameters, structural checks, reference differences."""
    spec = model.spec
    L = sp.latex
    doc = Doc()
    for line in header_lines("model report", [(spec.path.name, spec.digest)]):
        doc.comment(line)
    doc.h(1, f"Model of `{spec.name}`")
    doc.p(Doc.literal(spec.description))
    doc.p("Euler-Lagrange equations, with C in the Christoffel form:")
    doc.p("$$M(q)\\,\\ddot q + C(q, \\dot q)\\,\\dot q + G(q) = Q(q, \\dot q, u) + B_\\xi\\,\\xi$$")
    doc.ul([f"coordinates $q = [{', '.join(L(s) for s in spec.q)}]^T$",
            f"inputs $u = [{', '.join(L(s) for s in spec.u)}]^T$",
            f"disturbances $\\xi = [{', '.join(L(s) for s in spec.xi)}]^T$"])
    doc.h(2, "Parameters")
    doc.table(["name", "value", "unit", "description"],
              [[p.name, f"{p.value:g}", Doc.literal(p.unit + (f" (file: {p.given})" if p.given else "")),
                Doc.literal(p.description)]
               for p in spec.parameters])
    doc.h(2, "Matrices")
    for key, (attr, symbol) in MATRICES.items():
        mat = getattr(model, attr)
        if mat is None:
            doc.p(f"$${symbol}$$: the generalized forces are not linear in the inputs;\n"
                  f"$$Q = {L(model.generalized_forces)}$$")
            continue
        doc.p(f"$${symbol} = {L(mat)}$$")
    doc.p(f"$$Q(q, \\dot q, u) = {L(model.generalized_forces)}$$")
    doc.h(2, "Structural checks")
    doc.table(["check", "holds", "how"],
              [[c.name, "yes" if c.holds else "**no**",
                c.method + (f" ({c.detail})" if c.detail else "")] for c in model.checks])
    diffs = compare_with_reference(model)
    if spec.reference:
        source = spec.reference.get("source", "the reference equations")
        doc.h(2, f"Differences from {source}")
        doc.ul(spec.reference.get("remarks", []))
        if not diffs:
            doc.p("None: the derived matrices equal the printed ones.")
        else:
            doc.table(["matrix", "entry", "printed", "derived", "why"],
                      [[k, w, f"${L(p)}$", f"${L(d)}$", note] for k, w, p, d, note in diffs])
    return doc.markdown()


def write_model(model: Model, out):
    """OUT/model.json and OUT/model.md, all or nothing (both are built before the folder is)."""
    markdown = model_markdown(model)
    with output_dir(out) as tmp:
        (tmp / "model.json").write_text(model_json(model))
        (tmp / "model.md").write_text(markdown)


def summary_lines(model: Model):
    """What `twsbgen derive` prints: one line per structural check."""
    for c in model.checks:
        mark = "ok  " if c.holds else "FAIL"
        yield f"  [{mark}] {c.name}: {c.method}" + (f" ({c.detail})" if c.detail else "")


def failed_line(model: Model, out) -> str | None:
    """The one line `twsbgen derive` ends with when a structural check fails (it then exits 2
    unless --allow-fail): the failed checks, where the files are, the flag; None when all hold."""
    failed = [c.name for c in model.checks if not c.holds]
    if not failed:
        return None
    return (f"{model.spec.path}: structural check{'s' if len(failed) > 1 else ''} failed: "
            f"{'; '.join(failed)} (model.json and model.md are in {out}; --allow-fail exits 0)")
