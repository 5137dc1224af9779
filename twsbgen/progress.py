"""What a long command shows while it runs, one home for every command: the progress bar (tqdm
on stderr) and the verbosity that the global ``--quiet`` and ``--verbose`` options set.

quiet: no bars and no notes; normal (the default): bars when stderr is a terminal; verbose:
bars always, and a note on stderr as each phase ends. A command's own ``--progress`` /
``--no-progress`` overrides the bar either way. stdout (what a command prints as its result)
is the same at every level.
"""

from __future__ import annotations

import sys
import time

__all__ = ["QUIET", "NORMAL", "VERBOSE", "set_verbosity", "verbosity", "shown", "bar", "note"]

QUIET, NORMAL, VERBOSE = -1, 0, 1
_state = {"level": NORMAL, "start": time.monotonic()}


def set_verbosity(level: int):
    """QUIET, NORMAL or VERBOSE for the rest of the process (the CLI sets it per run)."""
    _state["level"], _state["start"] = level, time.monotonic()


def verbosity() -> int:
    return _state["level"]


def shown(wanted: bool | None = None) -> bool:
    """Whether a progress bar is drawn: ``wanted`` if the command was told (--progress or
    --no-progress), else never with --quiet, always with --verbose, otherwise when stderr is a
    terminal (a log file gets no carriage returns)."""
    if wanted is not None:
        return bool(wanted)
    if _state["level"] != NORMAL:
        return _state["level"] == VERBOSE
    return sys.stderr.isatty()


def bar(desc: str, total=None, unit: str = "it", wanted: bool | None = None, **options):
    """A tqdm bar on stderr, drawn when :func:`shown` says so (else a silent counter: its
    update and close still work). total None: a count without an end (e.g. ipopt's
    iterations)."""
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True,
                disable=not shown(wanted), **options)


def note(text: str):
    """One line on stderr with --verbose (the time since the command started, then ``text``)."""
    if _state["level"] == VERBOSE:
        elapsed = time.monotonic() - _state["start"]
        print(f"twsbgen: [{elapsed:7.1f} s] {text}", file=sys.stderr, flush=True)
