"""The files `twsbgen analyze` writes: an :class:`~twsbgen.analysis.run.Analysis` as poles.json,
linear.json, analysis.json, analysis.md / .html and the PNG plots (docs/analysis.md).

:func:`write_report` writes them all into a folder. One module per kind of file: ``data`` the
JSON files' dicts, ``sections`` the report (a reports.document.Doc; its long fixed prose in
templates/reports/analysis_<section>.j2), ``plots`` the PNGs (reports.plotting, no pyplot).
Their names are re-exported here.
"""

from __future__ import annotations

from ...jsonable import to_json
from ..run import Analysis
from .data import analysis_dict, linear_dict, poles_dict
from .plots import plot_lyapunov, plot_poles, plot_simulations
from .sections import analysis_doc, prose

__all__ = ["PLOTS", "linear_dict", "poles_dict", "analysis_dict", "to_json", "prose",
           "analysis_doc", "plot_poles", "plot_simulations", "plot_lyapunov", "write_report"]

PLOTS = ("poles.png", "simulations.png", "lyapunov.png")


def write_report(a: Analysis, folder, command=""):
    """Write analysis.md, analysis.html, analysis.json, linear.json, poles.json and the PNGs."""
    from pathlib import Path
    folder = Path(folder)
    doc = analysis_doc(a, command)
    (folder / "linear.json").write_text(to_json(linear_dict(a)))
    (folder / "poles.json").write_text(to_json(poles_dict(a)))
    (folder / "analysis.json").write_text(to_json(analysis_dict(a)))
    (folder / "analysis.md").write_text(doc.markdown())
    (folder / "analysis.html").write_text(doc.html(f"twsbgen analysis: {a.model.spec.name}"))
    plot_poles(a, folder / "poles.png")
    plot_simulations(a, folder / "simulations.png")
    if a.lyapunov:
        plot_lyapunov(a, folder / "lyapunov.png")
    if a.evidence:
        from ..evidence import evidence_dict, plot_roa
        plot_roa(a.evidence, folder / "roa.png")
        (folder / "roa.json").write_text(to_json(evidence_dict(a.evidence)))
