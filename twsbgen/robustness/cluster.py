"""What a campaign on a cluster can lose, and how it says so: :class:`DaskWatch` (is the
scheduler there, has it a worker left), :data:`LOST_AFTER` (:func:`lost_after`), :class:`BackendLost` (the one line,
exit status 1), and :func:`silence` (distributed's own log lines while a campaign runs). The
runner (:mod:`.runner`) sets the watch up with the Dask client and checks it while it waits."""

from __future__ import annotations

import logging
import math
import os
import time

from ..errors import TwsbError

__all__ = ["LOST_AFTER", "lost_after", "BackendLost", "DaskWatch", "silence"]


# Seconds without a scheduler, or with no worker at all, before a campaign on Dask gives up with
# one line (its saved chunks kept for --resume): longer than a worker's restart, far below the
# minutes a lost scheduler left a campaign idle. TWSBGEN_DASK_LOST_AFTER sets another (a
# cluster whose workers restart slowly; the tests, which lose theirs on purpose).
LOST_AFTER = 20.0


def lost_after() -> float:
    """The seconds a campaign waits for a lost scheduler or worker (:data:`LOST_AFTER`, or
    TWSBGEN_DASK_LOST_AFTER's); TwsbError (one line) on a value that is not a positive number."""
    text = os.environ.get("TWSBGEN_DASK_LOST_AFTER")
    if text is None:
        return LOST_AFTER
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise TwsbError(f"TWSBGEN_DASK_LOST_AFTER: '{text}' is not a positive number of seconds")
    return value


class BackendLost(TwsbError):
    """The cluster a campaign runs on is gone (its scheduler, or every worker); exit status 1:
    not the user's mistake, and --resume completes the campaign."""
    status = 1


class DaskWatch:
    """What a campaign on a Dask ``client`` (of the scheduler at ``address``) is short of:
    :meth:`problem` now, :meth:`lost` (the problem and how long it lasted) once it has lasted
    ``patience`` s (:func:`lost_after`). Read from the client's own
    state (its connection, and the worker count it refreshes every 2 s), never a call to the
    scheduler, which could block for a connection's timeout when it is gone."""

    def __init__(self, client, address, patience=None):
        self.client, self.address, self.since = client, address, {}
        self.patience = lost_after() if patience is None else patience

    def problem(self):
        if self.client.status != "running":
            return f"lost the Dask scheduler at {self.address}"
        # n_workers: the scheduler's count, kept by the client (distributed's scheduler-info)
        count = getattr(self.client, "_scheduler_identity", {}).get("n_workers")
        return f"the Dask scheduler at {self.address} has no workers left" if count == 0 else None

    def lost(self):
        problem = self.problem()
        if problem is None:
            self.since.clear()
            return None
        started = self.since.setdefault(problem, time.monotonic())
        return (f"{problem} for {self.patience:g} s" if time.monotonic() - started >= self.patience
                else None)


def silence(names):
    """Silence the loggers ``names`` and their children (distributed sets some children's levels
    itself): its reconnection attempts and its event loop's tracebacks (tornado, asyncio) when
    a scheduler is lost; the campaign says what happened in one line. {logger: level before}."""
    loggers = [logging.getLogger(n) for n in [*names, *logging.root.manager.loggerDict]
               if n.split(".")[0] in names]
    before = {logger: logger.level for logger in loggers}
    for logger in loggers:
        logger.setLevel(logging.CRITICAL + 1)
    return before
