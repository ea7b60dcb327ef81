"""Which float precision the denoiser runs in: ``auto`` (the default) asks the machine.

bf16 autocast only pays where the hardware multiplies bf16 natively: on x86 CPUs with AMX-BF16 or
AVX512-BF16, on Arm CPUs with the BF16 extension, and on CUDA GPUs that support bf16. Elsewhere
PyTorch emulates it, and a bf16 GEMM is orders of magnitude slower than fp32 (an AVX2-only CPU,
benchmarks/RESULTS.md), so:

- ``auto``: bf16 where it is native, fp32 otherwise (never emulated bf16);
- ``fp32``: always fp32;
- ``bf16``: bf16 where it is native; where it is known to be emulated (a CPU without a bf16 unit, a CUDA
  device without bf16) the request is refused as bad input naming the option, unless
  ``SCENEADAPT_ALLOW_EMULATED_BF16=1`` asks for emulated bf16 numerics anyway (then one warning line
  on stderr gives the bf16/fp32 matmul time ratio measured on a small GEMM at that moment).

CPU capability is read from torch's own CPU probe (``torch.cpu.get_capabilities``) and from the
``flags`` / ``Features`` lines of ``/proc/cpuinfo``; either one reporting a native bf16 unit counts.
:func:`resolve_precision` returns the autocast dtype for the samplers (``None`` = fp32) and
:func:`lightning_precision` the matching Lightning ``trainer.precision`` for training;
:func:`check_trainer_precision` refuses a bf16 ``trainer.precision`` where bf16 is emulated.

What a model was trained in and a sample set sampled in is recorded beside it (:func:`training_record` in
stage checkpoints and adapter files, :func:`sampling_record` in ``samples.json`` and ``results.json``), so
a number can be read with the arithmetic that made it; files without a record read "not recorded".
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from sceneadapt.errors import InputError

PRECISIONS = ("auto", "fp32", "bf16")
# cpuinfo / torch capability names of native bf16 multiply units (x86: AMX, AVX512-BF16; Arm: BF16)
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16", "bf16")
ALLOW_EMULATED = "SCENEADAPT_ALLOW_EMULATED_BF16"  # =1: honour bf16 where it is emulated (one warning line)
RECORD_KEY = "sceneadapt_precision"  # a stage checkpoint's entry: what it was trained in
_warned: set[str] = set()


@dataclass(frozen=True)
class Bf16Support:
    """Whether ``device`` multiplies bf16 natively, and in words why (or why not); ``probed``: whether
    the answer was asked of the hardware (False: a device type this module does not probe)."""

    native: bool
    reason: str
    probed: bool = True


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
        return Bf16Support(False, f"native bf16 on {device.type} devices is not probed", probed=False)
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
    same shared machine's rate moves within an hour (benchmarks/RESULTS.md)."""
    return 2 * n**3 / max(_best_matmul_seconds(torch.randn(n, n), reps), 1e-9) / 1e9


def machine_line() -> str:
    """``"AMD EPYC, 2 threads, fp32 GEMM 118 GFLOP/s"``: the CPU and its speed now, for a log line."""
    return f"{cpu_model_name()}, {torch.get_num_threads()} threads, fp32 GEMM {fp32_gemm_gflops():.0f} GFLOP/s"


def check_precision(precision: str, where: str = "--precision") -> str:
    if precision not in PRECISIONS:
        raise InputError(where, f"must be one of {' | '.join(PRECISIONS)}, got {precision!r}")
    return precision


def resolve_precision(precision: str, device: torch.device | str = "cpu", where: str = "--precision") -> torch.dtype | None:
    """The autocast dtype for sampling: ``torch.bfloat16``, or ``None`` for fp32 (module docstring).
    ``bf16`` where it is emulated raises :class:`InputError` naming ``where`` (the option asked)."""
    check_precision(precision, where)
    if precision == "fp32":
        return None
    support = bf16_support(device)
    if precision == "auto":
        return torch.bfloat16 if support.native else None
    if not support.native and support.probed:
        refuse_emulated(torch.device(device), support, where, f"{where} auto or fp32" if where.startswith("--")
                        else f"{where}: auto or fp32")
    return torch.bfloat16


def refuse_emulated(device: torch.device, support: Bf16Support, where: str, instead: str) -> None:
    """bf16 asked where it is emulated: an :class:`InputError` naming ``where`` and what to ask ``instead``,
    or, with ``SCENEADAPT_ALLOW_EMULATED_BF16=1``, one warning line (once per device type) and go on."""
    if os.environ.get(ALLOW_EMULATED, "") != "1":
        what = f"this CPU ({cpu_model_name()})" if device.type == "cpu" else f"this {device.type} device"
        raise InputError(where, f"bf16 is emulated on {what}: use {instead} (or set {ALLOW_EMULATED}=1 to run "
                                "emulated bf16 anyway, far slower than fp32)")
    if device.type in _warned:
        return
    _warned.add(device.type)
    measured = ""
    if device.type == "cpu":
        measured = f"; a bf16 matmul measured {measured_bf16_slowdown():.0f}x slower than fp32 just now"
    print(f"sceneadapt: warning: bf16 forced ({ALLOW_EMULATED}=1) but {support.reason}{measured}", file=sys.stderr)


def lightning_precision(precision: str, accelerator_device: torch.device | str = "cpu") -> str:
    """``trainer.precision`` for training: ``"bf16-mixed"`` or ``"32-true"`` by the same rule."""
    return "32-true" if resolve_precision(precision, accelerator_device, "precision") is None else "bf16-mixed"


def check_trainer_precision(lightning: str, device: torch.device | str, where: str = "--trainer.precision") -> None:
    """Refuse a bf16 Lightning precision (``bf16-mixed``, ``bf16-true``) where ``device`` emulates bf16, as
    :func:`resolve_precision` refuses ``bf16`` for sampling (same escape)."""
    if not str(lightning).startswith("bf16"):
        return
    support = bf16_support(device)
    if not support.native and support.probed:
        refuse_emulated(torch.device(device), support, where, f"{where} 32-true, or leave it out (the machine's choice)")


def precision_name(dtype: torch.dtype | None) -> str:
    """``"bf16"`` for a bf16 autocast dtype, ``"fp32"`` for none."""
    return "bf16" if dtype == torch.bfloat16 else "fp32"


def machine_record(device: torch.device | str = "cpu") -> dict[str, object]:
    """``{"device": "cpu", "machine": "AMD EPYC", "threads": 2, "bf16_native": True}``: where a run computes."""
    device = torch.device(device)
    name = cpu_model_name()
    if device.type == "cuda" and torch.cuda.is_available():
        name = torch.cuda.get_device_name(device)
    return {"device": device.type, "machine": name, "threads": torch.get_num_threads(),
            "bf16_native": bf16_support(device).native}


def training_record(trainer) -> dict[str, object] | None:
    """What a Lightning ``trainer`` trains in: its ``precision`` (``"bf16-mixed"``, ``"32-true"``) under
    ``"lightning"``, and :func:`machine_record` of its device; None without a trainer or for one that did
    not fit (a validate / predict run trains nothing)."""
    fn = getattr(getattr(trainer, "state", None), "fn", None)
    if trainer is None or getattr(fn, "value", fn) != "fit":
        return None
    return {"lightning": str(trainer.precision), **machine_record(trainer.strategy.root_device)}


def sampling_record(requested: str, dtype: torch.dtype | None, device: torch.device | str) -> dict[str, object]:
    """What a sample set was sampled in: ``"precision"`` (bf16 | fp32, resolved), ``"requested"`` (auto |
    fp32 | bf16) and :func:`machine_record` of the device."""
    return {"precision": precision_name(dtype), "requested": requested, **machine_record(device)}


def _on(record: dict) -> str:
    native = record.get("bf16_native")
    where = f"{record.get('machine') or record.get('device') or 'an unnamed machine'}"
    return where if native is None else f"{where} (bf16 {'native' if native else 'emulated'})"


def describe_training(record: dict | None) -> str:
    """``"bf16-mixed on AMD EPYC (bf16 native)"``; ``"not recorded"`` for a file written without a record."""
    if not isinstance(record, dict) or not record.get("lightning"):
        return "not recorded"
    return f"{record['lightning']} on {_on(record)}"


def describe_sampling(record: dict | None) -> str:
    """``"sampled in bf16 (auto) on AMD EPYC (bf16 native)"``; ``"precision not recorded"`` without one."""
    if not isinstance(record, dict) or not record.get("precision"):
        return "precision not recorded"
    return f"sampled in {record['precision']} ({record.get('requested', '?')}) on {_on(record)}"


def add_precision_argument(p: argparse.ArgumentParser) -> None:
    """``--precision auto|fp32|bf16`` for the sampling commands (generate, evaluate)."""
    p.add_argument("--precision", choices=PRECISIONS, default=None,
                   help="denoiser precision: auto (default) = bf16 only where the CPU (AMX / AVX512-BF16) "
                        "or GPU multiplies bf16 natively, else fp32; bf16 where it is emulated is refused "
                        f"(unless {ALLOW_EMULATED}=1)")
