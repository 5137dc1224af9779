"""Use cases: one function per command, the one home of each command's workflow.

Each module holds one command's workflow as a plain function of typed objects (a RobotSpec or a
derived Model, a ControllerSpec, a Scenario, the command's frozen options dataclass, whose
docstring gives the units) that returns a result object and, given a folder ``out``, writes the
command's files there (all or nothing, through the writer of reports/ or of the layer that owns
them). The CLI (``twsbgen/commands/``, click) parses its options into those objects, calls the
function and prints; the notebook API (``twsbgen/__init__``) and a script call the same function::

    from twsbgen import load_controller, load_robot
    from twsbgen.app.simulate import simulate
    from twsbgen.scenarios import preset
    result = simulate(load_robot("examples/paper_sim.toml"),
                      load_controller("examples/anpd_gains.toml"), preset("2", duration=6.0))
    result.runs["anpd"].metrics["angle"]["rmse"]

Modules (a command's name means one job in each place: the computing in its layer, e.g.
``twsbgen.simulate``; the writing in ``twsbgen.reports.simulate``; the use case here; the click
shell in ``twsbgen.commands.simulate``): :mod:`.derive`, :mod:`.simulate`, :mod:`.tune`,
:mod:`.emit` (emit-c, emit-py), :mod:`.analyze`, :mod:`.bound`, :mod:`.robustness`,
:mod:`.pil` and :mod:`.shipped` (``examples copy``). They import only dataclasses and the
errors at module level, so that the CLI's ``--help`` stays cheap; the layers below are imported
inside the functions.
"""
