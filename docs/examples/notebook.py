# %% [markdown]
# # twsbgen in a notebook
#
# A percent-format script: open it in Jupyter (jupytext), VS Code or Spyder and run it cell by
# cell, or run it whole with `python docs/examples/notebook.py`. It uses the examples shipped
# with twsbgen, so it works from a checkout and from an installed package alike. Nothing here
# changes matplotlib's backend: every figure is a `matplotlib.figure.Figure` on its own canvas,
# which Jupyter displays when it is the cell's last value.

# %%
import numpy as np

import twsbgen
from twsbgen.resources import folder
from twsbgen.simulate import ClosedLoop, Scenario

examples = folder("examples")
robot = twsbgen.load_robot(examples / "paper_sim.toml")
model = twsbgen.derive(robot)
model            # a one-line repr; Jupyter renders model._repr_latex_(): M(q), G(q), B, B_xi

# %% [markdown]
# ## A closed loop, one scenario

# %%
controller = twsbgen.load_controller(examples / "tuned_anpd.toml")   # GA-tuned (Table 1)
loop = ClosedLoop(model, controller)
result = loop.simulate(Scenario(case="2", duration=6.0))
print(loop)
print(result)    # stayed up, did not settle: the pulse forces ~21 m/s on any causal law

# %%
fig = twsbgen.result_figure(result, title="paper_sim, case 2, ANPD")
fig              # position, pitch, both wheels' commands with their limit, the pulse

# %% [markdown]
# ## A command as a function
#
# Each CLI command's workflow is one function of `twsbgen.app`, taking the objects above; given
# `out=FOLDER` it writes the folder the command writes (here it only runs).

# %%
from twsbgen.app.simulate import simulate
from twsbgen.scenarios import preset

comparison = simulate(model, {"pd": controller.replace(law="pd"), "anpd": controller},
                      preset("1", duration=4.0))
for law, run in comparison.runs.items():
    print(law, run)

# %% [markdown]
# ## The data: arrays, or a dict ready for JSON or pandas

# %%
data = result.arrays()                 # {"t": ..., "x": ..., "pitch": ..., "fallen": ...}
table = result.to_dict()               # pandas.DataFrame(table["columns"]) if you have pandas
print(sorted(data), f"max |pitch| = {np.max(np.abs(data['pitch'])):.3f} rad")

# %% [markdown]
# ## The linearisation as python-control systems

# %%
import control

plant = twsbgen.linearise(model)                          # continuous, x = [q, q']
sampled = twsbgen.linearise(model, period=controller.period)
cascade = twsbgen.linearise(model, reduced=True)          # z = [x, v, pitch, pitch_rate]
print(plant.state_labels, plant.input_labels)
print("open-loop poles:", np.round(np.sort_complex(control.poles(cascade)), 4))
print("sampled at", sampled.dt, "s:", np.round(np.sort_complex(control.poles(sampled)), 4))
