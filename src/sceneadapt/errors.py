"""One error type for bad input: the CLI turns it into one line on stderr and exit code 2."""

from __future__ import annotations

from os import PathLike


class InputError(ValueError):
    """Bad user input: a file (or argument) and what is wrong with it.

    ``str(err)`` is the single line the CLI prints, e.g. ``data/x.npy: expected (T, 263), got (10, 12)``.
    """

    def __init__(self, where: str | PathLike | None, fault: str):
        self.where = None if where is None else str(where)
        self.fault = fault
        super().__init__(f"{self.where}: {fault}" if self.where else fault)
