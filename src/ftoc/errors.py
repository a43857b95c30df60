"""The library's own error types for bad input.

:class:`ScenarioError` is what every scenario check raises: a ``ValueError`` (so existing
``except ValueError`` code keeps working) that names the dotted key at fault (``.key``) and,
when the scenario came from a file, that file (``.file``).  The command line prints it as one
line, ``FILE: KEY ...`` (see ``docs/reliability.md``).  The code that raises it names the key
(:mod:`ftoc.schema` for the file's types and shapes, the configuration classes for their
value ranges): the key is never read back from the message.
"""

from __future__ import annotations

import os

#: the top-level tables of a scenario document (a key named in a message starts with one)
TOP_KEYS = ("name", "robot", "plant", "reference", "funnel", "controller", "initial", "sim",
            "implementable")


class ScenarioError(ValueError):
    """A scenario (or a run's saved files) is invalid; names the key and the file.

    Parameters
    ----------
    message : str
        The description, which names ``key`` (white space is collapsed to one line).
    key : str or None
        The dotted key at fault (``"sim.duration"``).
    file : str or None
        The file the scenario came from, when there is one; the message then starts with it.
    """

    def __init__(self, message: str, key: str | None = None,
                 file: str | os.PathLike[str] | None = None):
        message = " ".join(str(message).split())  # one line, whatever a key holds
        self.key = key
        self.file = None if file is None else str(file)
        self.detail = message
        super().__init__(message if file is None else f"{file}: {message}")

    def with_file(self, file: str | os.PathLike[str]) -> ScenarioError:
        """The same error, naming ``file`` (kept when one is already named)."""
        if self.file is not None:
            return self
        err = type(self)(self.detail, key=self.key, file=file)
        err.__cause__ = self.__cause__
        return err

    def moved(self, old: str, new: str) -> ScenarioError:
        """The same error for a table that lives at ``new`` rather than ``old``.

        The key ``old.rest`` becomes ``new.rest``, and so does the message where it starts
        with the key (``"Arm3.masses must be > 0"`` -> ``"plant.robot.masses must be > 0"``).
        """
        key = self.key or old
        new_key = new + key[len(old):] if key.startswith(old) else key
        detail = self.detail
        if detail.startswith(key):
            detail = new_key + detail[len(key):]
        err = type(self)(detail, key=new_key, file=self.file)
        err.__cause__ = self.__cause__
        return err


class ResultError(ScenarioError):
    """A saved run's files are malformed, truncated, or of two different runs.

    ``.key`` names the entry (``metrics.rms``, ``signals``, ``run_id``) and ``.file`` the file.
    """


class OutputError(ValueError):
    """A run cannot be saved to the folder it was given (``.path``)."""

    def __init__(self, message: str, path: str | os.PathLike[str] | None = None):
        super().__init__(message)
        self.path = None if path is None else str(path)
