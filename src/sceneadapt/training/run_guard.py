"""What ``sceneadapt fit|validate|test|predict`` checks and holds back before a run starts.

- :class:`StartupLog` keeps Lightning's start-up lines (seed, accelerator, tips) and warnings until
  the run really starts, and drops them when the command fails first, so a bad recipe or file is
  the one line the user sees;
- :func:`check_run_config` checks the parsed recipe's values (steps, learning rates, batch sizes,
  the output folder) before anything is instantiated or written;
- :func:`check_ckpt_path` reads ``--ckpt_path`` without pickle, naming the file on any fault.
"""

from __future__ import annotations

import logging
import math
import warnings
from pathlib import Path
from typing import Any, Self

from lightning.pytorch.callbacks import Callback

from sceneadapt.errors import InputError

_LOGGERS = ("lightning.pytorch", "lightning.fabric")
_ACTIVE: list[StartupLog] = []


class _Hold(logging.Handler):
    def __init__(self, held: list):
        super().__init__()
        self.held = held

    def emit(self, record: logging.LogRecord) -> None:
        self.held.append(("log", record))


class StartupLog:
    """Context manager: Lightning's log records and Python warnings are held, replayed by
    :meth:`release` (called when the run starts, or on a clean exit) and dropped on an exception."""

    def __enter__(self) -> Self:
        self.held: list[tuple] = []
        self.saved = {}
        for name in _LOGGERS:
            lg = logging.getLogger(name)
            self.saved[name] = (lg.handlers[:], lg.propagate)
            lg.handlers, lg.propagate = [_Hold(self.held)], False
        self.showwarning = warnings.showwarning
        warnings.showwarning = lambda *a, **k: self.held.append(("warning", a, k))
        self.active = True
        _ACTIVE.append(self)
        return self

    def _restore(self) -> None:
        if not self.active:
            return
        self.active = False
        for name, (handlers, propagate) in self.saved.items():
            lg = logging.getLogger(name)
            lg.handlers, lg.propagate = handlers, propagate
        warnings.showwarning = self.showwarning
        if self in _ACTIVE:
            _ACTIVE.remove(self)

    def release(self) -> None:
        """Stop holding and replay what was held, in order."""
        if not self.active:
            return
        self._restore()
        for item in self.held:
            if item[0] == "log":
                logging.getLogger(item[1].name).handle(item[1])
            else:
                warnings.showwarning(*item[1], **item[2])
        self.held.clear()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.release()
        else:
            self._restore()


class ReleaseStartupLog(Callback):
    """Replays the held start-up lines once the run has passed set-up (data, model, optimiser, restore)."""

    def _release(self, *args: Any) -> None:
        for held in _ACTIVE:
            held.release()

    on_fit_start = on_validation_start = on_test_start = on_predict_start = on_sanity_check_start = _release


def _get(ns: Any, key: str) -> Any:
    for part in key.split("."):
        if ns is None:
            return None
        ns = ns.get(part) if hasattr(ns, "get") else getattr(ns, part, None)
    return ns


def _walk(ns: Any, prefix: str):
    """(dotted key, value) of every leaf under a jsonargparse Namespace / dict."""
    items = vars(ns).items() if hasattr(ns, "__dict__") and not isinstance(ns, dict) else (ns or {}).items()
    for k, v in items:
        key = f"{prefix}.{k}"
        if hasattr(v, "__dict__") and not isinstance(v, (str, int, float, bool)) or isinstance(v, dict):
            yield from _walk(v, key)
        else:
            yield key, v


def _number(key: str, value: Any) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def check_run_config(cfg: Any, subcommand: str) -> None:
    """The recipe's values, checked before anything is built or written (one line each)."""
    for key in ("max_steps", "max_epochs"):
        v = _number(key, _get(cfg, f"trainer.{key}"))
        if v is not None and (v < -1 or v != int(v)):
            raise InputError(f"trainer.{key}", f"must be -1 (no limit) or a whole number >= 0, got {v:g}")
    for key in ("accumulate_grad_batches", "devices", "num_nodes"):
        v = _number(key, _get(cfg, f"trainer.{key}"))
        if v is not None and v < 1 and not (key == "devices" and v == -1):
            raise InputError(f"trainer.{key}", f"must be >= 1, got {v:g}")
    for key in ("gradient_clip_val", "val_check_interval", "limit_train_batches", "limit_val_batches"):
        v = _number(key, _get(cfg, f"trainer.{key}"))
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise InputError(f"trainer.{key}", f"must be a finite number >= 0, got {v:g}")
    for section in ("model", "data"):
        for key, value in _walk(_get(cfg, section), section):
            leaf = key.rsplit(".", 1)[-1]
            v = _number(leaf, value)
            if v is None:
                continue
            if leaf == "lr" or leaf.endswith("_lr"):
                if not (math.isfinite(v) and v > 0):
                    raise InputError(key, f"learning rate must be a finite number > 0, got {v:g}")
            elif leaf == "batch_size" or leaf.endswith("_batch_size"):
                if v < 1 or v != int(v):
                    raise InputError(key, f"must be a whole number >= 1, got {v:g}")
            elif leaf in ("weight_decay", "dropout", "cond_mask_prob") and not (math.isfinite(v) and v >= 0):
                raise InputError(key, f"must be a finite number >= 0, got {v:g}")
    root = _get(cfg, "trainer.default_root_dir")
    if root is not None and subcommand == "fit":
        from sceneadapt.io import check_output_dir

        try:
            check_output_dir(Path(str(root)))
        except InputError as e:
            raise InputError("trainer.default_root_dir", str(e)) from None


RESERVED_CKPT = ("last", "best", "hpc")


def check_ckpt_path(ckpt_path: str | None) -> dict | None:
    """``--ckpt_path`` read without pickle (``None``/``last``/``best`` pass through as ``None``)."""
    if not ckpt_path or str(ckpt_path) in RESERVED_CKPT or str(ckpt_path).startswith("registry"):
        return None
    from sceneadapt.io import load_torch_file

    ckpt = load_torch_file(ckpt_path, mmap=True)
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        raise InputError(ckpt_path, "not a Lightning checkpoint (no state_dict)")
    return ckpt
