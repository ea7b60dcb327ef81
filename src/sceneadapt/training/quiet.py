"""Lightning's lines a user of ``sceneadapt fit | validate | test | predict`` cannot act on, left out of the log.

The warnings that stay are one line each (:func:`one_line_warnings`). Left out are only these, matched
exactly, so that every line about the user's recipe, data or machine stays:

- the advertisements (``💡 Tip: ... litlogger`` / ``litmodels``);
- ``GPU available: False, used: False`` and ``TPU available: False, using: 0 TPU cores`` (nothing there);
  ``GPU available: True, used: False`` stays, with Lightning's warning about it;
- the model summary's note that it counts bf16-mixed weights at 32 bits (a display detail);
- "Found N module(s) in eval mode" when every module in eval mode lies in a frozen part (a Stage 1/2
  backbone, a Stage 2 CaKey: frozen by design, paper §"Stage 1"/"Stage 2"); a module in eval mode that
  holds trainable weights, or lies under none that is frozen, is still warned about.
"""

from __future__ import annotations

import logging
import re
import warnings
from typing import Any

from lightning.pytorch import Callback

LEFT_OUT = re.compile(
    r"💡 Tip: For seamless cloud|GPU available: False, used: False$|TPU available: False, using: 0 TPU cores$")
SUMMARY_PRECISION = r"Precision .* is not supported by the model summary"


class LeaveOut(logging.Filter):
    """Drops the log records :data:`LEFT_OUT` matches."""

    def filter(self, record: logging.LogRecord) -> bool:
        return LEFT_OUT.search(record.getMessage()) is None


def quiet_lightning() -> None:
    """Attach :class:`LeaveOut` to Lightning's handlers and ignore the summary's precision note (idempotent)."""
    for name in ("lightning.pytorch", "lightning.fabric"):
        for handler in logging.getLogger(name).handlers:
            if not any(isinstance(f, LeaveOut) for f in handler.filters):
                handler.addFilter(LeaveOut())
    warnings.filterwarnings("ignore", message=SUMMARY_PRECISION)


def one_line_warnings(command: str) -> None:
    """Python warnings as ``sceneadapt COMMAND: warning: MESSAGE``: the message alone, without the file,
    line and source line of the code that raised it (the message names what to look at)."""

    def formatwarning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                      line: str | None = None) -> str:
        return f"sceneadapt {command}: warning: {' '.join(str(message).split())}\n"

    warnings.formatwarning = formatwarning


def frozen_by_design(module: Any) -> int | None:
    """The number of submodules of ``module`` in eval mode when each lies in (or is) a frozen part: a
    submodule in eval mode that has parameters, none of them trainable; else None."""
    named = list(module.named_modules())
    frozen = [n for n, m in named if n and not m.training and any(True for _ in m.parameters())
              and not any(p.requires_grad for p in m.parameters())]
    in_eval = [n for n, m in named if not m.training]
    inside = all(any(n == f or n.startswith(f + ".") for f in frozen) for n in in_eval)
    return len(in_eval) if in_eval and inside else None


class FrozenPartsNote(Callback):
    """Leaves out Lightning's "modules in eval mode" warning when only frozen parts are in eval mode."""

    def on_fit_start(self, trainer: Any, pl_module: Any) -> None:
        count = frozen_by_design(pl_module)
        if count is not None:
            warnings.filterwarnings("ignore", message=rf"Found {count} module\(s\) in eval mode at the start of training")
