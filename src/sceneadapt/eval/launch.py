"""Where an evaluation runs: one process, or several processes, devices and nodes through Lightning Fabric.

``sceneadapt evaluate --devices N --num-nodes M --strategy ddp`` builds a :class:`lightning.fabric.Fabric`
with those settings and lets Lightning do what it does for training: started as a plain command, it starts
the other ``N - 1`` processes of this node itself (re-running the same command line); under ``torchrun``,
``srun`` (SLURM), LSF or MPI it finds the processes the launcher made and their ranks in the environment.
CPU processes talk over gloo (``OMP_NUM_THREADS`` split among them, as Lightning does), GPUs over NCCL.

The evaluation itself only needs three collectives from it, all in :meth:`Ranks.phase`: every rank runs a
step, then all learn whether any failed, and rank 0 reports the first failure as one line. So a bad shard
record found by rank 1 stops every rank, and rank 0 says which file it was.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from datetime import timedelta
from typing import Any, Callable, TypeVar

import torch

from sceneadapt.checks import check_device
from sceneadapt.errors import InputError

STRATEGIES = ("auto", "ddp")
MESSAGE_BYTES = 512
# Ranks that finish their shards wait in one collective for the slowest (and for rank 0's report); gloo and
# NCCL would give up after their default 30 minutes.
COLLECTIVE_TIMEOUT = timedelta(hours=48)
T = TypeVar("T")


@dataclass(frozen=True)
class LaunchConfig:
    """``accelerator`` cpu | cuda (from ``--device``), ``devices`` processes (CPU) or GPUs per node, ``index``
    the one GPU of ``--device cuda:N`` (one device only), ``num_nodes``, ``strategy`` auto | ddp."""

    accelerator: str = "cpu"
    devices: int = 1
    index: int | None = None
    num_nodes: int = 1
    strategy: str = "auto"

    @classmethod
    def from_options(cls, device: str = "cpu", devices: int = 1, num_nodes: int = 1, strategy: str = "auto") -> "LaunchConfig":
        """The options of ``sceneadapt evaluate``, checked (one line naming the option on a fault)."""
        dev = torch.device(check_device(device))
        if devices < 1:
            raise InputError("--devices", f"must be >= 1, got {devices}")
        if num_nodes < 1:
            raise InputError("--num-nodes", f"must be >= 1, got {num_nodes}")
        if strategy not in STRATEGIES:
            raise InputError("--strategy", f"must be one of {' | '.join(STRATEGIES)}, got {strategy!r}")
        if dev.type not in ("cpu", "cuda"):
            raise InputError("--device", f"{device!r}: an evaluation runs on cpu or cuda")
        if dev.index is not None and devices > 1:
            raise InputError("--device", f"{device!r} names one GPU; with --devices {devices} give --device cuda")
        if dev.type == "cuda" and devices > torch.cuda.device_count():
            raise InputError("--devices", f"asks for {devices} CUDA devices; this machine has {torch.cuda.device_count()}")
        cores = os.cpu_count() or 1
        if dev.type == "cpu" and devices > cores:
            raise InputError("--devices", f"asks for {devices} CPU processes; this machine has {cores} cores (a CPU "
                                          "device is one process, and processes beyond the cores only slow each other)")
        launcher = external_launcher()
        if num_nodes > 1 and launcher is None:
            raise InputError("--num-nodes", f"{num_nodes} nodes need a launcher that starts a process per device on "
                                            "each node (srun under SLURM, torchrun --nnodes, or NODE_RANK and MASTER_ADDR "
                                            "set on each node); none was found (docs/scale.md)")
        world = launched_world_size()
        if launcher is not None and world is not None and world != devices * num_nodes:
            raise InputError("--devices", f"{launcher} started {world} processes, but --devices {devices} × "
                                          f"--num-nodes {num_nodes} = {devices * num_nodes}")
        return cls(dev.type, devices, dev.index, num_nodes, strategy)

    @property
    def world_size(self) -> int:
        return self.devices * self.num_nodes


def external_launcher() -> str | None:
    """What started this process and its peers, as Lightning detects it: ``torchrun``, ``SLURM``, ``LSF``,
    ``MPI``, ``NODE_RANK`` (the same command started on every node with ``NODE_RANK`` and ``MASTER_ADDR`` set,
    which Lightning's own child processes inherit too), or None (a plain command)."""
    from lightning.fabric.plugins.environments import LSFEnvironment, SLURMEnvironment, TorchElasticEnvironment

    if TorchElasticEnvironment.detect():
        return "torchrun"
    if SLURMEnvironment.detect():
        return "SLURM"
    if LSFEnvironment.detect():
        return "LSF"
    if "OMPI_COMM_WORLD_SIZE" in os.environ or "PMI_SIZE" in os.environ:
        return "MPI"
    if "NODE_RANK" in os.environ and "MASTER_ADDR" in os.environ:
        return "NODE_RANK"
    return None


def launched_world_size() -> int | None:
    """The number of processes the launcher says the run has, where it says so."""
    for key in ("WORLD_SIZE", "SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE", "PMI_SIZE"):
        value = os.environ.get(key, "")
        if value.isdigit():
            return int(value)
    return None


def spawned_by_lightning() -> bool:
    """A process Lightning's launcher started beside a plain command's rank 0 (which reports for the run)."""
    return "LOCAL_RANK" in os.environ and external_launcher() in (None, "NODE_RANK")


class PeerFailed(Exception):
    """Another rank failed a phase; rank 0 reports it, this rank leaves quietly (``code``: the run's exit code)."""

    def __init__(self, code: int):
        super().__init__(f"another rank failed (exit {code})")
        self.code = code


class Ranks:
    """This process's place in the run (rank, world size, device) and the one collective step it needs."""

    def __init__(self, cfg: LaunchConfig):
        from lightning.fabric import Fabric
        from lightning.fabric.strategies import DDPStrategy

        self.cfg = cfg
        devices: Any = [cfg.index] if cfg.index is not None else cfg.devices
        strategy: Any = "auto"
        if cfg.world_size > 1 or cfg.strategy == "ddp":
            strategy = DDPStrategy(process_group_backend="nccl" if cfg.accelerator == "cuda" else "gloo",
                                   timeout=COLLECTIVE_TIMEOUT)
        try:
            self.fabric = Fabric(accelerator=cfg.accelerator, devices=devices, num_nodes=cfg.num_nodes, strategy=strategy)
        except (ValueError, RuntimeError) as e:  # Lightning's own checks (MisconfigurationException is a ValueError)
            raise InputError("--devices", " ".join(str(e).split())[:300]) from None

    @property
    def rank(self) -> int:
        return self.fabric.global_rank

    @property
    def world_size(self) -> int:
        return self.fabric.world_size

    @property
    def device(self) -> torch.device:
        return self.fabric.device

    def launch(self) -> None:
        """Start (or join) the other processes; a no-op in one process."""
        if self.world_size > 1:
            # no start-up banner (one line on a fault); set here, as importing lightning.pytorch resets its logger
            for name in ("lightning.fabric", "lightning.pytorch", "lightning_utilities.core.rank_zero"):
                logging.getLogger(name).setLevel(logging.WARNING)
            self.fabric.launch()

    def phase(self, step: Callable[[], T]) -> T:
        """Run ``step`` on this rank, then learn whether any rank failed: the first failure is raised on rank 0
        (an :class:`InputError` from another rank as one line naming the rank), :class:`PeerFailed` elsewhere."""
        error: BaseException | None = None
        result = None
        try:
            result = step()
        except Exception as e:  # noqa: BLE001 - every failure must reach the other ranks, or they wait forever
            error = e
        if self.world_size == 1:
            if error is not None:
                raise error
            return result  # type: ignore[return-value]
        code = 0 if error is None else 2 if isinstance(error, InputError) else 1
        text = "" if error is None else (str(error) or type(error).__name__)
        message = torch.zeros(MESSAGE_BYTES, dtype=torch.uint8)
        raw = text.encode()[:MESSAGE_BYTES]
        message[: len(raw)] = torch.frombuffer(bytearray(raw), dtype=torch.uint8) if raw else message[:0]
        codes = self._gather(torch.tensor([code], dtype=torch.int64)).reshape(-1)
        texts = self._gather(message)
        failed = [k for k in range(self.world_size) if int(codes[k]) != 0]
        if not failed:
            return result  # type: ignore[return-value]
        worst = 2 if all(int(codes[k]) == 2 for k in failed) else 1
        if self.rank != 0:
            raise PeerFailed(worst)
        if error is not None:
            raise error
        k = failed[0]
        said = bytes(texts[k].tolist()).rstrip(b"\0").decode(errors="replace")
        if int(codes[k]) == 2:
            raise InputError(None, f"rank {k}: {said}")
        raise RuntimeError(f"rank {k} failed: {said}")

    def share(self, chosen: list[str], names: list[str]) -> set[str]:
        """Rank 0's ``chosen`` names (a subset of ``names``, which every rank lists alike) on every rank, as one
        flag per name through ``all_gather`` (tensors only: nothing is pickled between the processes)."""
        if self.world_size == 1:
            return set(chosen)
        picked = set(chosen)
        rows = self._gather(torch.tensor([n in picked for n in names], dtype=torch.uint8))
        return {n for n, f in zip(names, rows[0].tolist()) if f}

    def _gather(self, t: torch.Tensor) -> torch.Tensor:
        """``(world, *t.shape)`` on the CPU: every rank's ``t`` (same shape everywhere), through the process group
        on this rank's device (NCCL needs CUDA tensors)."""
        import torch.distributed as dist

        t = t.to(self.device)
        out = [torch.empty_like(t) for _ in range(self.world_size)]
        dist.all_gather(out, t)
        return torch.stack(out).cpu()
