"""A resume that equals the uninterrupted run: kill -9, ``--ckpt_path last``, same final weights.

Lightning restores weights, optimiser and loop counters, but not where an epoch's data stood nor
the random streams: a restarted epoch draws a new shuffle, and the noise/timestep draws differ.
:class:`ExactResume` closes both gaps on a single process:

- every train DataLoader is wrapped in a :class:`ResumableLoader` that records, per pass over
  the loader, the random state at the moment the pass began and how many of its batches the
  training steps have consumed (not merely prefetched); a resumed pass re-creates the iterator
  under that state (same permutation, same worker seeds), replays the consumed batches and
  drops them, so the next batch is the one the uninterrupted run trained on next;
- the random states at checkpoint time (torch CPU/CUDA, NumPy, Python) travel in the checkpoint
  and are restored before the first resumed step;
- a dataset with a ``reseed(seed)`` method (HumanML3D's random crops) gets a seed drawn at the
  start of each pass, so its own stream is replayed too.

Batch fetching must not draw from torch's global generator (ours do not); with persistent
workers the workers' streams cannot be replayed and the resume is Lightning's ordinary one.
"""

from __future__ import annotations

import random
from collections import deque
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.utilities import CombinedLoader
from torch.utils.data import DataLoader

RNG_KEY = "sceneadapt_rng"
LOG_VERSION_KEY = "sceneadapt_log_version"


def rng_states() -> dict[str, Any]:
    """The global random states (torch CPU/CUDA, NumPy, Python) as tensors, lists and numbers only,
    so that a checkpoint holding them loads with ``weights_only=True``."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    states = {"torch": torch.get_rng_state(),
              "numpy": [str(kind), torch.from_numpy(np.asarray(keys, dtype=np.int64)), int(pos), int(has_gauss), float(gauss)],
              "python": [version, list(internal), gauss_next]}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def set_rng_states(states: dict[str, Any]) -> None:
    """Inverse of :func:`rng_states`."""
    torch.set_rng_state(states["torch"])
    kind, keys, pos, has_gauss, gauss = states["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_next = states["python"]
    random.setstate((version, tuple(internal), gauss_next))
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


class ResumableLoader:
    """A train DataLoader that can say, and later restore, where its current pass stands."""

    def __init__(self, loader: DataLoader, owner: ExactResume):
        self.loader, self.owner = loader, owner
        self._pending: deque[tuple[int, int]] = deque()  # (pass id, index) of yielded, unconsumed batches
        self._passes: dict[int, dict] = {}  # pass id -> random state at its start
        self._pass, self._yielded = -1, 0
        self._resume: dict | None = None

    def __len__(self) -> int:
        return len(self.loader)

    def __getattr__(self, name: str) -> Any:  # sampler, dataset, batch_size... for Lightning's helpers
        if name == "loader":
            raise AttributeError(name)
        return getattr(self.loader, name)

    def consumed(self) -> None:
        """A training step used the oldest yielded batch."""
        if self._pending:
            self._pending.popleft()

    def state_dict(self) -> dict[str, Any]:
        if self._pending:
            pass_id, index = self._pending[0]
            return {"pass_rng": self._passes[pass_id], "skip": index}
        if self._pass >= 0 and self._yielded < len(self.loader):
            return {"pass_rng": self._passes[self._pass], "skip": self._yielded}
        return {"pass_rng": None, "skip": 0}  # the next pass starts at the checkpoint's random state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._resume = state

    def __iter__(self) -> Iterator:
        resume, self._resume = self._resume, None
        skip = 0
        if resume is not None:
            start = resume["pass_rng"] if resume["pass_rng"] is not None else self.owner.saved_rng
            if start is not None:
                set_rng_states(start)
            skip = int(resume["skip"])
        self._pass += 1
        self._passes = {k: v for k, v in self._passes.items() if any(p == k for p, _ in self._pending)}
        self._passes[self._pass] = rng_states()
        self._yielded = 0
        reseed = getattr(self.loader.dataset, "reseed", None)
        if callable(reseed):
            reseed(int(torch.randint(0, 2**62, ()).item()))
        it = iter(self.loader)
        # draw the iterator's seeds (base seed, sampler permutation) now, under this pass's state
        first = next(it, _END)
        for _ in range(skip):
            if first is _END:
                break
            first, self._yielded = next(it, _END), self._yielded + 1
        if resume is not None and self.owner.saved_rng is not None:
            set_rng_states(self.owner.saved_rng)
        return self._batches(first, it, self._pass)

    def _batches(self, first: Any, it: Iterator, pass_id: int) -> Iterator:
        batch = first
        while batch is not _END:
            self._pending.append((pass_id, self._yielded))
            self._yielded += 1
            yield batch
            batch = next(it, _END)


_END = object()


class ExactResume(Callback):
    """Makes ``--ckpt_path`` resume the interrupted run exactly (module docstring); single process only."""

    def __init__(self) -> None:
        self.loaders: list[ResumableLoader] = []
        self.saved_rng: dict | None = None

    def _wrap(self, loader: Any) -> Any:
        if isinstance(loader, DataLoader) and not getattr(loader, "persistent_workers", False):
            wrapped = ResumableLoader(loader, self)
            self.loaders.append(wrapped)
            return wrapped
        if isinstance(loader, CombinedLoader):
            its = loader.iterables
            wrapped = {k: self._wrap(v) for k, v in its.items()} if isinstance(its, dict) else (
                [self._wrap(v) for v in its] if isinstance(its, (list, tuple)) else self._wrap(its))
            return CombinedLoader(wrapped, loader._mode)
        return loader

    def setup(self, trainer, pl_module, stage: str) -> None:
        if stage != "fit" or trainer.world_size != 1:
            return
        owner = trainer.datamodule if trainer.datamodule is not None else pl_module
        original = owner.train_dataloader
        owner.train_dataloader = lambda: self._wrap(original())

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        for loader in self.loaders:
            loader.consumed()

    def on_save_checkpoint(self, trainer, pl_module, checkpoint: dict[str, Any]) -> None:
        checkpoint[RNG_KEY] = rng_states()
        if trainer.logger is not None and trainer.logger.version is not None:
            checkpoint[LOG_VERSION_KEY] = trainer.logger.version

    def on_load_checkpoint(self, trainer, pl_module, checkpoint: dict[str, Any]) -> None:
        self.saved_rng = checkpoint.get(RNG_KEY)

    def on_train_start(self, trainer, pl_module) -> None:
        if self.saved_rng is not None:
            set_rng_states(self.saved_rng)
