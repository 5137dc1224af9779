"""twsbgen's version, in a module of its own: every layer keys its caches and headers on it, and
importing it from the package's ``__init__`` (the API, near the top) pointed those imports up."""

__version__ = "0.1.0"
