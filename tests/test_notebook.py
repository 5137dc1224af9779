"""The notebook API (issue 15, item 5): short reprs, the model in LaTeX, twsbgen.result_figure, Result.arrays /
to_dict, twsbgen.linearise as python-control systems (the example notebook script runs in
tests/test_packaging.py, from the installed wheel)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import sympy as sp

from conftest import EXAMPLES, ROOT

import twsbgen
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller


@pytest.fixture(scope="module")
def runs(paper_model):
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"))
    # case 2 under the gravity reading: these gains fall under the printed pulse (issue 11)
    return loop, {case: loop.simulate(Scenario(case=case, duration=4.0, pulse="gravity_23deg"))
                  for case in ("1", "2")}


def test_reprs_are_one_short_line(paper_model, runs):
    loop, results = runs
    for obj, must in ((paper_model, ["paper_sim", "phi1", "alpha", "Ml", "structural checks"]),
                      (loop, ["paper_sim", "ANPD", "0.01 s"]),
                      (results["2"], ["400 samples", "0.01 s", "RMSE"])):
        text = repr(obj)
        assert "\n" not in text and len(text) < 200, text
        assert "array(" not in text and "Matrix(" not in text
        for word in must:
            assert word in text, (word, text)
    m = results["2"].metrics
    state = f"fell at {m['fall_time']:.3g} s" if m["fallen"] else "settled" if m["settling_time"] else "did not settle"
    assert state in repr(results["2"])


def test_the_model_renders_as_latex(paper_model):
    tex = paper_model._repr_latex_()
    assert tex.startswith("$$\\begin{aligned}") and tex.endswith("\\end{aligned}$$")
    for matrix in (paper_model.mass_matrix, paper_model.gravity_vector, paper_model.input_matrix):
        assert sp.latex(matrix, mat_delim="(") in tex
    assert "B_\\xi" in tex


def test_result_plot_is_a_figure_with_both_wheels_and_the_pulse(runs):
    from matplotlib.figure import Figure
    from twsbgen.reports.plotting import law_colour
    _, results = runs
    for case, panels in (("1", 3), ("2", 4)):
        fig = twsbgen.result_figure(results[case])
        assert isinstance(fig, Figure) and len(fig.axes) == panels
        control = fig.axes[2]
        labels = [line.get_label() for line in control.get_lines()]
        assert "ANPD, left wheel" in labels and "ANPD, right wheel" in labels
        assert all(line.get_color() == law_colour("anpd")
                   for line in control.get_lines() if line.get_label().startswith("ANPD"))
        assert "wheel command (N m)" in control.get_ylabel()


def test_arrays_and_dict_export(runs):
    _, results = runs
    r = results["2"]
    arrays = r.arrays()
    assert set(arrays) == set(r.COLUMNS) | {"fallen"}
    assert all(len(v) == len(r.t) for v in arrays.values())
    arrays["x"][0] = 99.0                     # a copy: the Result is untouched
    assert r.x[0] != 99.0
    data = json.loads(json.dumps(r.to_dict()))
    assert data["period"] == 0.01 and data["metrics"]["angle"]["rmse"] == r.metrics["angle"]["rmse"]
    csv = np.loadtxt(r.csv().splitlines()[1:], delimiter=",")
    for i, column in enumerate(r.COLUMNS):
        np.testing.assert_allclose(data["columns"][column], csv[:, i], rtol=1e-8, atol=1e-12)


def test_linearise_gives_continuous_and_discrete_state_space(paper_model):
    import control
    from scipy.signal import cont2discrete
    from twsbgen.analysis.linear import linear_model

    plant = twsbgen.linearise(paper_model)
    assert isinstance(plant, control.StateSpace) and plant.dt == 0
    lin = linear_model(paper_model, 0.01)
    np.testing.assert_allclose(plant.A, lin.A)
    np.testing.assert_allclose(plant.B, lin.B)
    np.testing.assert_allclose(plant.A, lin.A_fd, atol=1e-4)     # finite differences agree
    assert plant.state_labels == ["phi1", "phi2", "alpha", "phi1_dot", "phi2_dot", "alpha_dot"]
    assert plant.input_labels == ["Ml", "Mr"]
    sampled = twsbgen.linearise(paper_model, period=0.01)
    assert sampled.dt == 0.01
    # The zero-order hold, by SciPy rather than python-control.
    Ad, Bd, *_ = cont2discrete((plant.A, plant.B, plant.C, plant.D), 0.01, method="zoh")
    np.testing.assert_allclose(sampled.A, Ad, atol=1e-12)
    np.testing.assert_allclose(sampled.B, Bd, atol=1e-12)
    cascade = twsbgen.linearise(paper_model, reduced=True)
    assert cascade.state_labels == ["x", "v", "pitch", "pitch_rate"]
    np.testing.assert_allclose(np.sort_complex(control.poles(cascade)),
                               np.sort_complex(np.linalg.eigvals(lin.Ar)))
    # Upright is unstable: one real pole in the right half plane.
    assert sum(p.real > 1e-6 for p in control.poles(cascade)) == 1
    with pytest.raises(twsbgen.errors.TwsbError, match="period"):
        twsbgen.linearise(paper_model, period=0)


# The example notebook script (docs/examples/notebook.py) runs in
# tests/test_packaging.py, from the installed wheel as a user runs it: its output and that the
# backend stays the user's are checked there.


def test_the_readme_python_snippet_prints_what_the_readme_says():
    """The README's first Python API example, run as written from the checkout's top folder,
    prints the text block that follows it (issue 30: it used to show a fall)."""
    import re
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## Python API"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    shown = re.search(r"```python\n.*?```.*?```text\n(.*?)```", section, re.S).group(1)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout == shown
    assert "stayed up" in shown


def test_no_module_of_the_package_uses_pyplot():
    import re
    call = re.compile(r"import\s+matplotlib\.pyplot|from\s+matplotlib\s+import\s+pyplot|"
                      r"matplotlib\.use\(|\bplt\.\w|pyplot\.[a-z]")
    uses = [str(p.relative_to(ROOT)) for p in (ROOT / "twsbgen").rglob("*.py")
            if call.search(p.read_text())]
    assert not uses
