"""Errors a user can cause. The CLI prints them as one line and exits with status 2."""


class TwsbError(Exception):
    """A problem with the user's input, reported without a traceback."""


class SpecError(TwsbError):
    """A problem in a description file, located by file and key.

    str() gives ``file: key: problem``, the one line the CLI prints.
    """

    def __init__(self, path, key, problem):
        self.path, self.key, self.problem = str(path), key, problem
        where = f"{self.path}: {key}: " if key else f"{self.path}: "
        super().__init__(where + problem)


# 128 + the signal that interrupted the run: SIGINT (Ctrl-C) unless interrupted_by said otherwise
_interrupt = {"status": 130}


def interrupted_by(signum):
    """Record that signal ``signum`` (SIGTERM) interrupted the run, which then unwinds as Ctrl-C
    does (a KeyboardInterrupt: the GA keeps its best so far, outputs stay all or nothing);
    :func:`exit_interrupted` exits with 128 + signum."""
    _interrupt["status"] = 128 + int(signum)


def interrupt_status() -> int:
    """The exit status of the interrupt: 130 (SIGINT), 143 (SIGTERM)."""
    return _interrupt["status"]


def interrupt_text() -> str:
    """How the one line names the interrupt: "interrupted" (Ctrl-C), "terminated (SIGTERM)"."""
    return "terminated (SIGTERM)" if interrupt_status() == 143 else "interrupted"


def exit_interrupted():
    """Exit with status 130 (128 + SIGINT), or 143 after a SIGTERM (:func:`interrupted_by`),
    after an interrupt that was handled.

    A KeyboardInterrupt that passed through a string ``exec`` (a dataclass or namedtuple built
    while a lazy import ran) sets CPython's "unhandled KeyboardInterrupt" flag even when it was
    caught, and under ``python -m`` the interpreter then kills itself with SIGINT (status -2)
    instead of exiting 130. Every string ``exec`` clears that flag when it starts, so a trivial
    one does here.
    """
    import sys
    exec("pass", {})
    sys.exit(interrupt_status())
