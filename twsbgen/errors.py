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
