"""The project's exception types: one for every reader/validator, so callers catch one thing."""

from __future__ import annotations


class GripError(Exception):
    """Base class of every error GRIP raises on purpose."""


class GripInputError(GripError, ValueError):
    """Bad input: a file or array that cannot be used. The message names the source and the problem.

    ``source`` is the file path (or a short label such as ``"cloud"``) and ``field`` what was wrong
    (``"header"``, ``"dtype"``, ``"values"`` ...); both are kept for services that map errors to codes.
    """

    def __init__(self, source: str, message: str, *, field: str | None = None, code: str = "invalid_input"):
        self.source = str(source)
        self.field = field
        self.code = code
        where = f"{self.source}" + (f" [{field}]" if field else "")
        super().__init__(f"{where}: {message}")
