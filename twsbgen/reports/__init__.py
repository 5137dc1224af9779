"""What every command's report shares: the document builder (:mod:`.document`), the plotting
helper (:mod:`.plotting`) and the output folders and file headers (:mod:`.folders`).

Each command's own writer lives beside it: reports.derive (model.json, model.md),
reports.simulate (metrics, trajectories, comparison.md), reports.tune (gains.toml, history,
summary), reports.bound (the optimal-control bound's table, for bound and simulate),
analysis.report and robustness.report.
"""
