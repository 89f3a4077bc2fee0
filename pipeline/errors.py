"""The one exception type the pipeline raises for bad input.

Every message is a single line that names the file (and row or element) and the problem, so
the CLI can print it as it is and exit with status 1.
"""

from __future__ import annotations

import errno
from pathlib import Path


class InputError(Exception):
    """Bad or unusable input: the message says where and what."""

    def __init__(self, where: str | Path, problem: str) -> None:
        self.where = str(where)
        self.problem = problem
        super().__init__(f"{self.where}: {problem}")

    def __reduce__(self) -> tuple[type[InputError], tuple[str, str]]:
        # Worker processes send errors back pickled; keep both parts of the message.
        return (InputError, (self.where, self.problem))


def os_error_line(err: OSError) -> str:
    """One line for a failed write or read of the machine's files: which file, and what to do."""
    where = err.filename or "a file"
    if err.errno == errno.ENOSPC:
        return f"no space left on device while writing {where}; free some and rerun (finished outputs are kept)"
    if err.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return f"{where}: cannot write here ({err.strerror}); choose a writable folder"
    if err.errno in (errno.EEXIST, errno.ENOTDIR):
        return f"{where}: is a file, not a folder (or lies under one); choose a folder"
    if err.errno == errno.EISDIR:
        return f"{where}: is a folder; name the file to write"
    return f"{where}: {err.strerror or err}"
