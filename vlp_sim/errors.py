"""The project's error types: what a user is told, in one line, without a traceback.

Every failure that a user can cause (a bad config file, a bad image, a missing
file, an argument of the wrong type given to a public function) is raised as a
:class:`VlpSimError` or one of its subclasses; the command line prints it on one
line and exits with status 2 (see :mod:`vlp_sim.cli`).
"""
from __future__ import annotations

from pathlib import Path


class VlpSimError(Exception):
    """Base class of every error vlp_sim reports to a user (one line, no traceback).

    Line breaks in the message (a file name or value the user gave may hold them) are
    shown escaped, ``\\n`` and ``\\r``, so that the message stays one line.
    """

    def __init__(self, *args):
        if len(args) == 1 and isinstance(args[0], str):
            args = (one_line(args[0]),)
        super().__init__(*args)


def one_line(text: str) -> str:
    """``text`` with its line breaks escaped (``\\n``, ``\\r``): a message or report line
    naming what a user gave stays one line."""
    return text.replace("\r", "\\r").replace("\n", "\\n") if ("\n" in text or "\r" in text) else text


class ConfigError(VlpSimError):
    """A configuration file is malformed or physically impossible.

    Parameters
    ----------
    path : str or Path
        File the problem is in.
    key : str
        Dotted key of the offending value (empty for the whole file).
    message : str
        What was expected.
    """

    def __init__(self, path: str | Path, key: str, message: str):
        self.path = str(path)
        self.key = key
        self.message = message
        where = f"{self.path}: {key}: " if key else f"{self.path}: "
        super().__init__(where + message)


__all__ = ["VlpSimError", "ConfigError", "one_line"]
