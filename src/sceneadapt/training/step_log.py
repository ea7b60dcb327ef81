"""Progress lines for a fit whose progress bar is off (``--trainer.enable_progress_bar=false``, as ``make demo``
runs it into a log): about ten lines a run, each the step, the last losses and the time left.

    sceneadapt fit: step 80/800 (10%) · train/loss 0.612 · val/loss 0.655 · 41 s, ~6.2 min left
"""

from __future__ import annotations

import sys
import time
from typing import Any

from lightning.pytorch import Callback

LOSSES = ("train/loss", "val/loss")


def duration(seconds: float) -> str:
    """``41 s``, ``6.2 min`` or ``1.3 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


class StepLog(Callback):
    """Every tenth of ``max_steps`` (and at the last step) one line on stderr, when there is no progress bar."""

    def __init__(self, lines: int = 10):
        self.lines = lines
        self.start: float | None = None
        self.every = 0
        self.first = 0  # the step the run started at (a resumed one: its checkpoint's)

    def on_train_start(self, trainer: Any, pl_module: Any) -> None:
        self.start = time.perf_counter()
        total = int(trainer.max_steps or 0)
        self.every = max(1, total // self.lines) if total > 0 and trainer.progress_bar_callback is None else 0
        self.first = trainer.global_step

    def on_train_batch_end(self, trainer: Any, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
        step, total = trainer.global_step, int(trainer.max_steps or 0)
        if not self.every or not trainer.is_global_zero or (step % self.every and step != total):
            return
        metrics = trainer.callback_metrics
        losses = " · ".join(f"{k} {float(metrics[k]):.3g}" for k in LOSSES if k in metrics)
        spent = time.perf_counter() - (self.start or time.perf_counter())
        done = max(step - self.first, 1)
        left = "" if step >= total else f", ~{duration(spent / done * (total - step))} left"
        line = f"sceneadapt fit: step {step}/{total} ({100 * step // total}%)"
        print(f"{line}{' · ' + losses if losses else ''} · {duration(spent)}{left}", file=sys.stderr, flush=True)
