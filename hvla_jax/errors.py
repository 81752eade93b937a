"""Errors that reach the user as one clear line (the CLI prints them without a traceback)."""

from __future__ import annotations


class MotionDataError(ValueError):
    """Bad motion data: names the file (when known), the field and what was expected."""

    def __init__(self, message: str, path: str | None = None, field: str | None = None):
        self.path = None if path is None else str(path)
        self.field = field
        self.reason = message
        where = self.path or ""
        if field:
            where = f"{where}: {field}" if where else field
        super().__init__(f"{where}: {message}" if where else message)

    def with_path(self, path) -> MotionDataError:
        """The same error, attributed to a file (keeps an already-set path)."""
        if self.path is not None:
            return self
        return MotionDataError(self.reason, path=path, field=self.field)


class CheckpointError(MotionDataError):
    """A checkpoint or work directory that cannot be used as asked (e.g. another config)."""
