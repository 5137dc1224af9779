"""twsbgen: from the physics of a two-wheeled self-balancing robot to a verified controller.

The Python API is the pipeline; the CLI is a thin shell over it::

    from twsbgen import load_robot, derive
    model = derive(load_robot("examples/paper_sim.toml"))
    model.mass_matrix          # M(q), sympy.Matrix
    from twsbgen.numeric import NumericModel
    NumericModel(model).dynamics   # CasADi x' = f(x, u, xi, p)
    twsbgen.linearise(model)       # python-control StateSpace at upright (period=T: discrete)
    twsbgen.result_figure(result)  # a simulated run as a matplotlib Figure
    twsbgen.plant(model, c), twsbgen.controller(model, c)  # python-control NonlinearIOSystems

Each command's workflow is one function of :mod:`twsbgen.app` (``twsbgen.app.simulate.simulate``,
``twsbgen.app.tune.tune``, ...), the one the CLI calls; ``derive`` here is
``twsbgen.app.derive.derive``. docs/examples/notebook.py is a notebook-style walk through the API.
"""

import os

# twsbgen runs its own work in parallel (the batch kernel's threads, a campaign's processes) and
# its linear algebra is on small matrices, where OpenBLAS's threads only spin, after each call,
# on the cores that work needs (Table 1's GA: 0.15-0.33 s of its 2.3-3.0 s of CPU; a suite on
# two cores, 4 % of its CPU). One thread unless the user sets another; it takes effect where
# twsbgen is imported before numpy (the CLI, a script that starts with it).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["load_robot", "load_controller", "derive", "linearise", "result_figure", "plant",
           "controller", "__version__"]

from .version import __version__


def __getattr__(name):
    # Lazy, so that `twsbgen --help` does not import SymPy.
    if name == "load_robot":
        from .spec import load_robot
        return load_robot
    if name == "load_controller":
        from .spec import load_controller
        return load_controller
    if name == "derive":
        from .app.derive import derive      # the command's use case: derive(spec[, out])
        return derive
    if name == "linearise":
        from .analysis.linear import linearise
        return linearise
    if name == "result_figure":
        # here, not as Result.plot: a run (the simulation layer) does not import its reports
        from .reports.simulate import result_figure
        return result_figure
    if name in ("plant", "controller"):
        from .simulate import iosys     # the robot and its law as python-control systems
        return getattr(iosys, name)
    raise AttributeError(name)
