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

# %% [markdown]
# ## The closed loop as python-control systems
#
# `twsbgen.plant(model, controller)` is the nonlinear plant, discrete at the control period
# (simulate's RK4 substeps, the commands held); `twsbgen.controller(model, controller)` the
# sampled law with its guards. Connected by their signal names, `input_output_response` gives
# simulate's run; case 2's push, a function of time, is read at every substep as simulate reads it.

# %%
scenario = Scenario(case="2", pulse="gravity_23deg", duration=6.0)
t, ref, xi, _ = loop.inputs(scenario)
closed = control.interconnect(
    [twsbgen.plant(model, controller, disturbance=lambda s: loop.pulse(scenario, np.atleast_1d(s))),
     twsbgen.controller(model, controller)],
    inputs=["position_ref", "velocity_ref", "acceleration_ref", "xi3"],
    outputs=["position", "pitch", "pitch_ref", "Ml", "Mr", "fallen"])
response = control.input_output_response(closed, t, np.vstack([ref, xi[:1]]))
same = loop.simulate(scenario)
print("largest difference from simulate's pitch:",
      f"{np.max(np.abs(response.outputs[1] - same.pitch)):.1e} rad")
