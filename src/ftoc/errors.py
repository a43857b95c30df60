"""The library's own error types for bad input.

:class:`ScenarioError` is what every scenario check raises: a ``ValueError`` (so existing
``except ValueError`` code keeps working) that names the dotted key at fault (``.key``) and,
when the scenario came from a file, that file (``.file``).  The command line prints it as one
line, ``FILE: KEY ...`` (see ``docs/reliability.md``).
"""

from __future__ import annotations

import re

#: the top-level tables of a scenario document (a key named in a message starts with one)
TOP_KEYS = ("name", "robot", "plant", "reference", "funnel", "controller", "initial", "sim")

_KEY_RE = re.compile(r"(?<![\w.])((?:" + "|".join(TOP_KEYS) + r")(?:\.[A-Za-z_]\w*|\[\d+\])*)")


def key_in(message: str) -> str | None:
    """The first dotted scenario key named in ``message`` (``plant.noise.hold``), or None."""
    m = _KEY_RE.search(message)
    return m.group(1) if m else None


class ScenarioError(ValueError):
    """A scenario (or a run's saved files) is invalid; names the key and the file.

    Parameters
    ----------
    message : str
        The one-line description, which names ``key``.
    key : str or None
        The dotted key at fault (``"sim.duration"``); found in ``message`` when not given.
    file : str or None
        The file the scenario came from, when there is one; the message then starts with it.
    """

    def __init__(self, message: str, key: str | None = None, file=None):
        self.key = key if key is not None else key_in(message)
        self.file = None if file is None else str(file)
        self.detail = message
        super().__init__(message if file is None else f"{file}: {message}")

    def with_file(self, file) -> ScenarioError:
        """The same error, naming ``file`` (kept when one is already named)."""
        if self.file is not None:
            return self
        err = ScenarioError(self.detail, key=self.key, file=file)
        err.__cause__ = self.__cause__
        return err


class ResultError(ScenarioError):
    """A saved run's files are malformed, truncated, or of two different runs.

    ``.key`` names the entry (``metrics.rms``, ``signals``, ``run_id``) and ``.file`` the file.
    """


class OutputError(ValueError):
    """A run cannot be saved to the folder it was given (``.path``)."""

    def __init__(self, message: str, path=None):
        super().__init__(message)
        self.path = None if path is None else str(path)
