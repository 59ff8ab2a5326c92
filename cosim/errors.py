"""Error types shared by every stage.

`BadInput` is a user's mistake (scenario, argument, FMU): the CLI prints its one-line
message and exits 2. `RunFailure` happens while stepping (FMU error status, NaN,
controller exception or timeout): the CLI exits 1 after the recorder has kept every row.
A `RunFailure` caused by a plug-in's own exception carries that exception's full
traceback as text (`traceback`), also across a process boundary: run.json keeps it
next to the one-line message, and `cosim orchestrate --debug` prints it.
"""

from __future__ import annotations

import difflib
import traceback as _tb
from typing import Iterable


class CosimError(Exception):
    """Base class of every error cosim reports to a user."""

    exit_code = 1


class BadInput(CosimError):
    """A user's mistake: names what, where, the value, and what would fix it."""

    exit_code = 2


class RunFailure(CosimError):
    """A fault during a run, naming the component, the variable and the time."""

    exit_code = 1

    def __init__(self, message: str, component: str | None = None,
                 variable: str | None = None, time: float | None = None,
                 traceback: str | None = None):
        super().__init__(message)
        self.component = component
        self.variable = variable
        self.time = time
        self.traceback = traceback

    def as_dict(self) -> dict:
        d = {"message": str(self), "component": self.component,
             "variable": self.variable, "time": self.time}
        if self.traceback:
            d["traceback"] = self.traceback
        return d


TRACEBACK_LIMIT = 50_000      # characters; a runaway recursion must not bloat run.json


def traceback_text(exc: BaseException) -> str:
    """The full traceback of `exc` (with its file and line numbers) as one text; at most
    TRACEBACK_LIMIT characters, keeping the end, where the raising line is."""
    text = "".join(_tb.format_exception(type(exc), exc, exc.__traceback__))
    return text if len(text) <= TRACEBACK_LIMIT else "…\n" + text[-TRACEBACK_LIMIT:]


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """' (did you mean "x"?)' for a near miss, else a list of what exists."""
    candidates = sorted(set(candidates))
    close = difflib.get_close_matches(name, candidates, n=1, cutoff=0.5)
    if close:
        return f' (did you mean "{close[0]}"?)'
    if not candidates:
        return ""
    shown = ", ".join(candidates[:12]) + (", …" if len(candidates) > 12 else "")
    return f" (known: {shown})"
