"""The one error type stfbench raises for bad input.

Every problem a user can cause (a corrupt file, a wrong parameter, a missing folder) is a
:class:`StfbenchError`. The CLI prints ``str(error)`` as one line and exits without a traceback;
library users can catch the one class.
"""

from __future__ import annotations

from os import PathLike


class StfbenchError(Exception):
    """Bad input: the message names what (a file or a parameter) and what is wrong with it."""


class DataError(StfbenchError):
    """A problem with one file or folder of a dataset tree.

    ``str(err)`` is ``"<path>: <problem>"``, so a list of them reads like compiler output.
    """

    def __init__(self, path: str | PathLike[str], problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self):  # picklable, so data check's reading processes can return problems
        return (DataError, (self.path, self.problem))
