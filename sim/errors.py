"""Errors that the CLI turns into exit statuses.

`InputError` is bad input (exit 2): it names the file, the key path and, when the YAML
parser knows it, the line. Anything else escaping a command is an internal error (exit 1).
"""

from __future__ import annotations


class InputError(Exception):
    """Bad user input: a scenario file, an override, a DEM or a model file.

    Args:
        file: the file (or pseudo-source such as ``--set``) the bad value came from.
        key: dotted key path inside it (``terrain.rocks.abundance_k``), or ``""``.
        message: what is wrong, one line.
        line: 1-based line number in ``file`` when known.
    """

    def __init__(self, file: str, key: str, message: str, line: int | None = None):
        self.file = str(file)
        self.key = key
        self.message = " ".join(str(message).split())  # always one line
        self.line = line
        super().__init__(str(self))

    def __str__(self) -> str:
        where = self.file if self.line is None else f"{self.file}:{self.line}"
        key = f" {self.key}:" if self.key else ""
        return f"{where}:{key} {self.message}"
