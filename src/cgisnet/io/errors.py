"""The project's errors: what a user can fix, named precisely.

Every command turns a `CgisnetError` into one line on stderr and a non-zero exit (`cgisnet.cli`);
anything else is a bug and raises with its traceback. Library code raises the most precise kind:

- `FormatError(path, field, expected, found)`: a file on disk does not follow its format;
- `ConfigError`: a configuration value, preset or override that cannot be used;
- `MissingInputError`: a file or folder the user named (or an artifact it needs) is not there;
- `InputError`: any other bad input (a dataset that cannot be trained on, an empty split …);
- `ResourceError`: the machine ran out of something (disk space, a worker killed by the system).

They subclass the builtin errors a caller would naturally catch (`ValueError`,
`FileNotFoundError`), so `except ValueError` keeps working around library calls.
"""

from __future__ import annotations

from pathlib import Path


class CgisnetError(Exception):
    """An error in what the user gave (input, configuration, paths), not in the program."""


class InputError(CgisnetError, ValueError):
    """Input that cannot be used as it is (a split without keyframes, too few scenes …)."""


class ConfigError(CgisnetError, ValueError):
    """A configuration value, preset name, config file or `--set` override that cannot be used."""


class MissingInputError(CgisnetError, FileNotFoundError):
    """A file or folder that was named, or that an artifact lists, does not exist."""


class OutputExistsError(CgisnetError, FileExistsError):
    """The output folder holds something this step would not overwrite."""


class ResourceError(CgisnetError, OSError):
    """The machine, not the input, stopped the step: a full disk, a worker killed (OOM killer)."""


def disk_full(path: str | Path) -> ResourceError:
    """The error for a write to `path` that found its disk full, naming the free space left."""
    import shutil

    path = Path(path)
    folder = next((p for p in (path, *path.parents) if p.is_dir()), Path("."))
    try:
        free = f"{shutil.disk_usage(folder).free / 2**20:,.1f} MiB free"
    except OSError:
        free = "free space unknown"
    return ResourceError(
        f"{path}: no space left on the device holding {folder} ({free}); nothing was "
        "half-written: free some space and run the command again"
    )


class FormatError(InputError):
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

    def __reduce__(self):  # picklable across worker processes (the builder's pool)
        return (type(self), (self.path, self.field, self.expected, self.found))
