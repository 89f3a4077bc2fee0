"""The one exception type the pipeline raises for bad input.

Every message is a single line that names the file (and row or element) and the problem, so
the CLI can print it as it is and exit with status 1.
"""

from __future__ import annotations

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
