"""The use case of `twsbgen robustness`: a campaign of closed loops on drawn robots, run or
resumed on a backend, and its folder.

This module owns :func:`robustness` (a new campaign), :func:`resume` (one interrupted before),
:class:`RobustnessOptions` (how it runs) and :class:`CampaignResult`. What a campaign runs is
its :class:`twsbgen.robustness.runner.Plan` (make_plan: the robot, controllers, campaign and
scenario files, validated and carried); the draws, chunks, executors and the report
(samples.csv, summary.md, plots, and the lines the command prints) are
:mod:`twsbgen.robustness`'s; the click shell is :mod:`twsbgen.commands.robustness`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import TwsbError

if TYPE_CHECKING:
    from ..robustness.runner import Plan

__all__ = ["RobustnessOptions", "CampaignResult", "robustness", "resume"]

BACKENDS = ("local", "dask")


@dataclass(frozen=True)
class RobustnessOptions:
    """How a campaign runs (what it runs is its Plan).

    backend: "local" (this machine) or "dask" (a dask.distributed cluster).
    workers: local: the chunks run in this many worker processes (None: in-process); dask
        without a scheduler: the LocalCluster's workers (None: 2).
    threads: simulation threads of the in-process local backend (>= 1).
    scheduler: the address of a running Dask scheduler (tcp://host:8786); None: a LocalCluster.
    progress: a progress bar on stderr (None: when stderr is a terminal).
    TwsbError (one line) on an unknown backend, a scheduler without dask, or threads < 1.
    """
    backend: str = "local"
    workers: int | None = None
    threads: int = 2
    scheduler: str | None = None
    progress: bool | None = None

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise TwsbError(f"unknown backend '{self.backend}' (local, dask)")
        if self.scheduler and self.backend != "dask":
            raise TwsbError("--scheduler needs --backend dask")
        if self.threads < 1:
            raise TwsbError(f"threads must be at least 1, got {self.threads}")


@dataclass(frozen=True)
class CampaignResult:
    """A finished campaign: its ``plan``, the ``table`` of samples.csv's columns (one row per
    closed loop: the controller, the case, the drawn values, the metrics in SI) and the folder
    ``out`` that holds its report, chunks and manifest."""
    plan: Plan
    table: dict
    out: Path

    def falls(self) -> dict:
        """{controller: (closed loops that fell, closed loops)}."""
        rows = self.table["controller"]
        return {name: (int(self.table["fallen"][rows == name].sum()), int((rows == name).sum()))
                for name, *_ in self.plan.controllers}


def robustness(plan: Plan, out: str | Path, options: RobustnessOptions = RobustnessOptions(),
               *, resume: bool = False) -> CampaignResult:
    """Run the campaign ``plan`` (twsbgen.robustness.make_plan) in the folder ``out``: the chunks
    on the backend of ``options``, each saved in out/chunks/ as it arrives, then samples.csv,
    summary.md and plots/; ``resume``: complete the campaign ``out`` holds. Ctrl-C raises
    twsbgen.robustness.Interrupted (a KeyboardInterrupt) whose text says what is saved."""
    from ..robustness.runner import run_on_backend
    table = run_on_backend(plan, out, backend=options.backend, workers=options.workers,
                           threads=options.threads, scheduler=options.scheduler, resume=resume,
                           progress=options.progress)
    return CampaignResult(plan, table, Path(out))


def resume(out: str | Path, options: RobustnessOptions = RobustnessOptions()) -> CampaignResult:
    """Complete the interrupted campaign in ``out``, its inputs read from its manifest
    (out/campaign.json); TwsbError if that is missing or an input file changed since."""
    from ..robustness.runner import read_plan
    return robustness(read_plan(out), out, options, resume=True)
