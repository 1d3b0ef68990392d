"""`CaptureError`, alone: the command line catches it without loading numpy."""

from __future__ import annotations

from pathlib import Path


class CaptureError(ValueError):
    """A capture that cannot be read; the message names the file, line and field."""

    def __init__(self, file: str | Path, message: str, line: int | None = None,
                 field: str | None = None):
        self.file, self.line, self.field, self.reason = str(file), line, field, message
        where = self.file + (f" line {line}" if line else "") + (f", field {field}" if field else "")
        super().__init__(f"{where}: {message}")
