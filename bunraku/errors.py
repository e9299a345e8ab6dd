"""The exception types the CLI turns into a one-line message and exit code 2."""

from __future__ import annotations

from pathlib import Path


class UserError(Exception):
    """A mistake in the user's input (a file, a flag, a value). ``str()`` is one sentence
    that names the file or option and the problem."""


class OutputExistsError(UserError):
    """An output path that exists and may not be replaced (the CLI adds the ``--force``
    hint when the command has that flag)."""

    def __init__(self, path: Path | str, what: str = "already exists"):
        super().__init__(f"{path}: {what}")
        self.path = Path(path)
