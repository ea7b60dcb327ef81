"""Which float precision the denoiser runs in: ``auto`` (the default) asks the machine.

bf16 autocast only pays where the hardware multiplies bf16 natively: on x86 CPUs with AMX-BF16 or
AVX512-BF16, on Arm CPUs with the BF16 extension, and on CUDA GPUs that support bf16. Elsewhere
PyTorch emulates it, and a bf16 GEMM is orders of magnitude slower than fp32 (measured on a 2-core
AVX2 AMD EPYC: 0.28 GFLOP/s against 125, benchmarks/RESULTS.md), so:

- ``auto``: bf16 where it is native, fp32 otherwise (never emulated bf16);
- ``fp32``: always fp32;
- ``bf16``: always bf16; where it is emulated, one warning line on stderr says so and gives the
  bf16/fp32 matmul time ratio measured on a small GEMM (~10 ms) at that moment.

CPU capability is read from torch's own CPU probe (``torch.cpu.get_capabilities``) and from the
``flags`` / ``Features`` lines of ``/proc/cpuinfo``; either one reporting a native bf16 unit counts.
:func:`resolve_precision` returns the autocast dtype for the samplers (``None`` = fp32) and
:func:`lightning_precision` the matching Lightning ``trainer.precision`` for training.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from sceneadapt.errors import InputError

PRECISIONS = ("auto", "fp32", "bf16")
# cpuinfo / torch capability names of native bf16 multiply units (x86: AMX, AVX512-BF16; Arm: BF16)
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16", "bf16")
_warned: set[str] = set()


@dataclass(frozen=True)
class Bf16Support:
    """Whether ``device`` multiplies bf16 natively, and in words why (or why not)."""

    native: bool
    reason: str


def cpu_model_name(cpuinfo: str | Path = "/proc/cpuinfo") -> str:
    """The CPU's model name (``/proc/cpuinfo``'s ``model name``, e.g. "AMD EPYC"; Arm's ``Model`` /
    ``Hardware``), else ``lscpu``'s ``Model name``, else ``platform.processor()`` or the architecture."""
    import platform
    import subprocess

    try:
        for line in Path(cpuinfo).read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip().lower() in ("model name", "model", "hardware") and value.strip() and not value.strip().isdigit():
                return value.strip()
    except OSError:
        pass
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True, check=False, timeout=5).stdout.splitlines():
            if line.startswith("Model name:") and line.split(":", 1)[1].strip():
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return platform.processor() or platform.machine()


def cpu_bf16_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> set[str]:
    """The native-bf16 feature names this CPU reports (a subset of :data:`NATIVE_BF16_FLAGS`)."""
    found: set[str] = set()
    caps = getattr(torch.cpu, "get_capabilities", None)
    if caps is not None:
        try:
            found |= {k for k, v in caps().items() if v is True and k in NATIVE_BF16_FLAGS}
        except Exception:  # a torch build without the probe on this platform
            pass
    try:
        text = Path(cpuinfo).read_text(errors="replace")
    except OSError:
        return found
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip().lower() in ("flags", "features"):
            found |= set(value.split()) & set(NATIVE_BF16_FLAGS)
    return found


def bf16_support(device: torch.device | str = "cpu") -> Bf16Support:
    """Native bf16 on ``device``: CUDA asks ``torch.cuda.is_bf16_supported``, CPUs their feature flags."""
    device = torch.device(device)
    if device.type == "cuda":
        ok = torch.cuda.is_available() and torch.cuda.is_bf16_supported(including_emulation=False)
        return Bf16Support(ok, "CUDA device with bf16 support" if ok else "this CUDA device has no native bf16")
    if device.type != "cpu":
        return Bf16Support(False, f"native bf16 on {device.type} devices is not probed")
    flags = cpu_bf16_flags()
    if flags:
        return Bf16Support(True, f"CPU reports {', '.join(sorted(flags))}")
    return Bf16Support(False, "this CPU reports no AMX-BF16 / AVX512-BF16 / BF16 unit, so bf16 is emulated")


def _best_matmul_seconds(x: torch.Tensor, reps: int) -> float:
    """Best wall time of ``x @ x`` over ``reps`` runs after one warm-up."""
    times = []
    for _ in range(reps + 1):
        t0 = time.perf_counter()
        x @ x
        times.append(time.perf_counter() - t0)
    return min(times[1:])


def measured_bf16_slowdown(n: int = 128, reps: int = 3) -> float:
    """bf16 / fp32 time of an ``n × n`` CPU matmul (best of ``reps``): the reason bf16 is refused."""
    a = torch.randn(n, n)
    return _best_matmul_seconds(a.bfloat16(), reps) / max(_best_matmul_seconds(a, reps), 1e-9)


def fp32_gemm_gflops(n: int = 1024, reps: int = 5) -> float:
    """This moment's fp32 GEMM rate on the CPU at torch's thread count, GFLOP/s (best of ``reps``
    ``n × n`` products, ~0.1 s). Times recorded beside it can be compared across runs by ratio: the
    same 2-core machine has measured 80–141 GFLOP/s within an hour (benchmarks/RESULTS.md)."""
    return 2 * n**3 / max(_best_matmul_seconds(torch.randn(n, n), reps), 1e-9) / 1e9


def machine_line() -> str:
    """``"AMD EPYC, 2 threads, fp32 GEMM 118 GFLOP/s"``: the CPU and its speed now, for a log line."""
    return f"{cpu_model_name()}, {torch.get_num_threads()} threads, fp32 GEMM {fp32_gemm_gflops():.0f} GFLOP/s"


def check_precision(precision: str, where: str = "--precision") -> str:
    if precision not in PRECISIONS:
        raise InputError(where, f"must be one of {' | '.join(PRECISIONS)}, got {precision!r}")
    return precision


def resolve_precision(precision: str, device: torch.device | str = "cpu", where: str = "--precision") -> torch.dtype | None:
    """The autocast dtype for sampling: ``torch.bfloat16``, or ``None`` for fp32 (module docstring)."""
    check_precision(precision, where)
    if precision == "fp32":
        return None
    support = bf16_support(device)
    if precision == "auto":
        return torch.bfloat16 if support.native else None
    if not support.native:
        _warn_emulated(torch.device(device), support)
    return torch.bfloat16


def _warn_emulated(device: torch.device, support: Bf16Support) -> None:
    if device.type in _warned:
        return
    _warned.add(device.type)
    measured = ""
    if device.type == "cpu":
        measured = f"; a bf16 matmul measured {measured_bf16_slowdown():.0f}x slower than fp32 just now"
    print(f"sceneadapt: warning: bf16 forced but {support.reason}{measured} (--precision auto picks fp32 here)",
          file=sys.stderr)


def lightning_precision(precision: str, accelerator_device: torch.device | str = "cpu") -> str:
    """``trainer.precision`` for training: ``"bf16-mixed"`` or ``"32-true"`` by the same rule."""
    return "32-true" if resolve_precision(precision, accelerator_device, "precision") is None else "bf16-mixed"


def add_precision_argument(p: argparse.ArgumentParser) -> None:
    """``--precision auto|fp32|bf16`` for the sampling commands (generate, evaluate)."""
    p.add_argument("--precision", choices=PRECISIONS, default=None,
                   help="denoiser precision: auto (default) = bf16 only where the CPU (AMX / AVX512-BF16) "
                        "or GPU multiplies bf16 natively, else fp32; bf16 forced where emulated warns once")
