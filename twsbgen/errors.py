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


def exit_interrupted():
    """Exit with status 130 (128 + SIGINT) after an interrupt that was handled.

    A KeyboardInterrupt that passed through a string ``exec`` (a dataclass or namedtuple built
    while a lazy import ran) sets CPython's "unhandled KeyboardInterrupt" flag even when it was
    caught, and under ``python -m`` the interpreter then kills itself with SIGINT (status -2)
    instead of exiting 130. Every string ``exec`` clears that flag when it starts, so a trivial
    one does here.
    """
    import sys
    exec("pass", {})
    sys.exit(130)
