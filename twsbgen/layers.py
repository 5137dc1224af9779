"""The layers of twsbgen, lowest first: the one table that docs/architecture.md prints and
tests/test_architecture.py holds every import to.

A module may import one on its own layer or a lower one, never a higher one, and the imports
on one layer form no circle. Each entry is a module or a package (a package holds its modules
unless one is named on its own); ``__init__`` is the package's own ``twsbgen/__init__.py``.
Data only: nothing here is imported by the package.
"""

from __future__ import annotations

__all__ = ["LAYERS"]

# (layer, its modules, why it sits there)
LAYERS = (
    ("base", ("errors", "text", "units", "resources", "cache", "limits", "version", "jsonable",
              "layers", "progress"),
     "no twsbgen imports but each other; what every layer uses (errors, free text, units, "
     "shipped files, caches, budgets, the version, JSON numbers, progress bars)"),
    ("records", ("laws",),
     "the law registry: one record per control law (names, labels, colours, terms as SymPy "
     "builders, seeds, bounds); spec checks a controller file against it, plots take its colours"),
    ("output", ("reports.document", "reports.folders", "reports.plotting"),
     "the report primitives (the Doc builder, all-or-nothing folders and headers, Agg figures): "
     "analysis, robustness and codegen write with them, so they sit below all three"),
    ("spec", ("spec",),
     "robot and controller files, read and validated"),
    ("model", ("model", "numeric", "batch_kernel"),
     "the Euler-Lagrange model and its CasADi functions, from a spec"),
    ("programs", ("controllers", "trajectory"),
     "a law's record built into a symbolic program over the model, and the reference"),
    ("simulation", ("simulate", "result", "scenarios"),
     "closed loops of a law and the model, runs and scenarios"),
    ("design", ("analysis", "fitness", "tune", "bound", "robustness"),
     "what runs closed loops to judge or choose gains: analysis, the GA and its objective, the "
     "optimal bound, campaigns"),
    ("codegen", ("codegen", "estimator", "boards", "sil", "pil"),
     "C and Python printed from the laws (and the firmware's estimator) for a board, and the "
     "loops that run that code"),
    ("reports", ("reports",),
     "one writer per command (derive, simulate, tune, bound, pil; the lines analyze and "
     "robustness print) and simulate's painter: they present what the layers below compute"),
    ("app", ("app", "regenerate", "__init__"),
     "use cases, one function per command, and the package's API (twsbgen.load_robot, ...)"),
    ("cli", ("commands", "cli", "__main__"),
     "the click shell: one module per command, the command table, python -m twsbgen"),
)
