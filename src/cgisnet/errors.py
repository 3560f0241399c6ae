"""Errors that name what was wrong: the file, the field (or frame) and what was expected."""

from __future__ import annotations

from pathlib import Path


class FormatError(ValueError):
    """A file on disk does not follow its format.

    The message always names the file; `field` names the part that broke (a header field, a frame
    index, a JSON key, a PLY property) and `expected` says what was expected there.
    """

    def __init__(
        self, path: str | Path, field: str, expected: str, found: str | None = None
    ) -> None:
        self.path = Path(path)
        self.field = field
        self.expected = expected
        self.found = found
        msg = f"{self.path}: {field}: expected {expected}"
        if found is not None:
            msg += f", found {found}"
        super().__init__(msg)
