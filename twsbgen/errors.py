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


def interrupted(message: str | None = None):
    """End the run after an interrupt: one line on stderr (``message``, by default
    :func:`interrupt_text`; it may say what is kept) and exit 130, or 143 after a SIGTERM,
    whichever command and phase it came in. The one place every command's Ctrl-C and SIGTERM
    end (cli.main, tune's best-so-far, robustness's resumable campaign)."""
    import signal
    import sys
    try:       # a second Ctrl-C while exiting must not turn the line into a traceback
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:              # not the main thread
        pass
    print(f"twsbgen: {message or interrupt_text()}", file=sys.stderr, flush=True)
    exit_interrupted()


class DeferredInterrupt:
    """A block of C code that swallows Ctrl-C (ipopt through CasADi turns it into a failed solve
    and a warning): inside it, SIGINT and SIGTERM are recorded instead of raised, ``requested``
    tells the code's callback to stop, and leaving the block raises KeyboardInterrupt. Outside
    the main thread (no signal handlers there) the block changes nothing."""

    def __init__(self):
        self.requested, self._previous = False, {}

    def __enter__(self):
        import signal

        def record(signum, frame):
            interrupted_by(signum)      # the exit status: 130 or 143
            self.requested = True
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, record)
            except ValueError:
                break
        return self

    def __exit__(self, kind, value, traceback):
        import signal
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        if self.requested and kind is None:
            raise KeyboardInterrupt
        return False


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
