"""Argument checks every subcommand shares: argument-parser faults as one line, negative numbers
as option values, finite numbers and a usable torch device (a leaf module, like ``errors``/``io``)."""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Sequence

from sceneadapt.errors import InputError

_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d)")


class OneLineArgumentParser(argparse.ArgumentParser):
    """argparse with its faults (unknown flag, missing or malformed value) as one InputError line
    instead of the usage text and ``SystemExit(2)``; ``--help`` still prints the help."""

    def error(self, message: str):  # type: ignore[override]
        raise InputError(None, f"{message} (see `{self.prog} --help`)")


def join_negative_values(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[str]:
    """``--start -1,0,0`` -> ``--start=-1,0,0`` for options that take one value.

    argparse reads a token that starts with ``-`` as an option unless it is a plain negative
    number, so a comma list such as ``-1.2,0.3,2.0`` would otherwise be refused.
    """
    takes_value = {s for a in parser._actions for s in a.option_strings if a.nargs is None and a.const is None
                   and not isinstance(a, (argparse._StoreTrueAction, argparse._StoreFalseAction))}
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok in takes_value and i + 1 < len(argv) and _NEGATIVE_VALUE.match(argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def check_finite(flag: str, value: float, *, positive: bool = False, nonnegative: bool = False) -> float:
    """``value`` if finite (and > 0 / >= 0 when asked); else one line naming ``flag``."""
    value = float(value)
    if not math.isfinite(value):
        raise InputError(flag, f"must be a finite number, got {value}")
    if positive and not value > 0:
        raise InputError(flag, f"must be > 0, got {value:g}")
    if nonnegative and value < 0:
        raise InputError(flag, f"must be >= 0, got {value:g}")
    return value


def check_device(device: str, flag: str = "--device") -> str:
    """A torch device string this machine has (``cpu``, ``cuda``, ``cuda:1``, ``mps``)."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise InputError(flag, f"unknown torch device {device!r} (use cpu, cuda or cuda:N)") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise InputError(flag, f"{device!r}: CUDA is not available on this machine (use --device cpu)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise InputError(flag, f"{device!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    elif dev.type == "mps" and not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
        raise InputError(flag, f"{device!r}: MPS is not available on this machine")
    elif dev.type not in ("cpu", "cuda", "mps"):
        raise InputError(flag, f"device type {dev.type!r} is not supported (use cpu or cuda)")
    return str(dev)
